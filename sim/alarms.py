"""What a detector's alarms amount to over a run: alarm onsets, detection delay per attack burst and false alarms.
Pure functions of per-frame flags, whichever rule raised the alarms (the gate's is gate.rule)."""

from __future__ import annotations

import numpy as np


def onset_rows(alarmed: np.ndarray) -> np.ndarray:
    """Indices of the alarm onsets: alarmed frames after a frame without one (or first)."""
    alarmed = np.asarray(alarmed, bool)
    return np.flatnonzero(alarmed & ~np.concatenate([[False], alarmed[:-1]]))


def bursts(attacked: np.ndarray) -> list[tuple[int, int]]:
    """(first, end) frame indices of each maximal run of attacked frames (end exclusive)."""
    a = np.concatenate([[False], np.asarray(attacked, bool), [False]])
    edges = np.flatnonzero(a[1:] != a[:-1])
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2])]


def detection_delays(attacked: np.ndarray, alarmed: np.ndarray) -> dict:
    """Per attack burst, frames from its first attacked frame to the first alarm (at or after it, before the next
    burst begins); a burst with no alarm in that window is missed."""
    alarmed = np.asarray(alarmed, bool)
    runs = bursts(attacked)
    delays, missed = [], 0
    for k, (start, _) in enumerate(runs):
        stop = runs[k + 1][0] if k + 1 < len(runs) else len(alarmed)
        hits = np.flatnonzero(alarmed[start:stop])
        if len(hits):
            delays.append(int(hits[0]))
        else:
            missed += 1
    return {
        "bursts": len(runs),
        "missed": missed,
        "mean_frames": round(float(np.mean(delays)), 3) if delays else None,
        "max_frames": int(max(delays)) if delays else None,
    }


def false_alarms(attacked: np.ndarray, alarmed: np.ndarray) -> int:
    """Alarm onsets (an alarmed frame after one without) on frames that were not attacked."""
    alarmed = np.asarray(alarmed, bool)
    onset = alarmed & ~np.concatenate([[False], alarmed[:-1]])
    return int((onset & ~np.asarray(attacked, bool)).sum())


def alarm_spans(alarms: list[dict]) -> list[dict]:
    """Per-frame alarms ({"frame", "label", "score"}, frames ascending) as spans: each run of consecutive frames with one
    label is one {"first", "last", "label", "score"} (last inclusive; the run's highest score), so a run alarmed on
    thousands of frames records tens of entries. Spans pass through unchanged, so older records compact the same way."""
    spans: list[dict] = []
    for a in alarms:
        if "first" in a:
            spans.append(dict(a))
            continue
        last = spans[-1] if spans else None
        if last is not None and last["label"] == a["label"] and a["frame"] == last["last"] + 1:
            last["last"], last["score"] = a["frame"], max(last["score"], a["score"])
        else:
            spans.append({"first": a["frame"], "last": a["frame"], "label": a["label"], "score": a["score"]})
    return spans
