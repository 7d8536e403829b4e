"""PNG reports of one run: lane deviation, trajectory on the town map, camera snapshots.

Functions take plain arrays (read from result files or handed over by the CLI); nothing here
imports the simulator.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from core.infractions import Infraction  # noqa: E402
from core.io import atomic_savefig  # noqa: E402

INFRACTION_STYLE = {  # colour and marker per infraction type
    Infraction.COLLISION_PEDESTRIAN: ("tab:red", "X"),
    Infraction.COLLISION_VEHICLE: ("tab:orange", "X"),
    Infraction.COLLISION_LAYOUT: ("tab:brown", "X"),
    Infraction.RED_LIGHT: ("red", "o"),
    Infraction.STOP_SIGN: ("purple", "s"),
}


def _infraction_marks(infractions: dict | None):
    """(type, colour, marker, events) for each infraction type that has events."""
    for kind, (colour, marker) in INFRACTION_STYLE.items():
        events = (infractions or {}).get(kind.value, [])
        if events:
            yield kind, colour, marker, events


def _runs(frames: np.ndarray, mask: np.ndarray):
    """(start, stop) frame spans where mask is true."""
    if not mask.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [(frames[a], frames[b - 1]) for a, b in zip(edges[::2], edges[1::2])]


def lane_deviation_png(path, frames, ldev, *, title: str, infractions: dict | None = None, attacked=None, alarms=None, fallback=None) -> None:
    """Signed L_dev against frame; attacked frames shaded, fallback periods hatched, alarms and infractions marked."""
    frames, ldev = np.asarray(frames), np.asarray(ldev)
    fig, ax = plt.subplots(figsize=(10.5, 3.2))
    if fallback is not None and np.any(fallback):
        for a, b in _runs(frames, np.asarray(fallback, bool)):
            ax.axvspan(a - 0.5, b + 0.5, facecolor="none", edgecolor="tab:green", hatch="///", alpha=0.6, lw=0)
        ax.fill_between([], [], facecolor="none", edgecolor="tab:green", hatch="///", label="fallback drives")
    if attacked is not None and np.any(attacked):
        for a, b in _runs(frames, np.asarray(attacked, bool)):
            ax.axvspan(a - 0.5, b + 0.5, color="tab:red", alpha=0.12, lw=0)
        ax.plot([], [], color="tab:red", alpha=0.3, lw=6, label="attacked")
    ax.plot(frames, ldev, color="tab:blue", lw=0.9, label="$L_{dev}$")
    ax.axhline(0.0, color="k", lw=0.5)
    for kind, c, m, events in _infraction_marks(infractions):
        fx = np.array([e["frame"] for e in events])
        fy = np.interp(fx, frames, ldev)
        ax.scatter(fx, fy, color=c, marker=m, s=40, zorder=5, label=kind.label)
    lim = max(1.0, float(np.nanmax(np.abs(ldev))) * 1.1) if len(ldev) else 1.0
    if alarms:  # the alarmed spans as a bar along the bottom, so thousands of alarmed frames do not hide the curve
        starts, ends = [a["first"] - 0.5 for a in alarms], [a["last"] + 0.5 for a in alarms]
        ax.hlines(np.full(len(alarms), -0.92 * lim), starts, ends, color="k", lw=5, label="alarm")
    if not len(frames):
        ax.text(0.5, 0.5, "no frame was driven", ha="center", va="center", transform=ax.transAxes, fontsize=11, color="0.4")
    ax.set_ylim(-lim, lim)
    lo = frames.min() if len(frames) else 0
    ax.set_xlim(lo, max(frames.max() if len(frames) else 1, lo + 1))  # one frame still spans a frame
    ax.set_xlabel("frame (20 Hz)")
    ax.set_ylabel("$L_{dev}$ (m, left +)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0)  # beside the axes: it never hides the curve
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def trajectory_png(path, lanes, buildings, *, route, driven, title: str, infractions: dict | None = None) -> None:
    """Top-down town (lanes, buildings) with the route and the driven path."""
    fig, ax = plt.subplots(figsize=(8, 7))
    for poly in buildings:
        ax.fill(poly[:, 0], poly[:, 1], color="0.8", lw=0)
    for pts in lanes:
        ax.plot(pts[:, 0], pts[:, 1], color="0.55", lw=0.4)
    ax.plot(route[:, 0], route[:, 1], color="tab:green", lw=4, alpha=0.45, label="route")
    ax.plot(driven[:, 0], driven[:, 1], color="tab:blue", lw=1.2, label="driven")
    ax.scatter(*route[0], color="tab:green", marker="o", s=50, zorder=5, label="start")
    ax.scatter(*route[-1], color="tab:green", marker="*", s=120, zorder=5, label="goal")
    for kind, c, m, events in _infraction_marks(infractions):
        pos = np.array([e["position"] for e in events])
        ax.scatter(pos[:, 0], pos[:, 1], color=c, marker=m, s=60, zorder=6, label=kind.label)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def _spread(items: list, k: int) -> list:
    """Up to k of `items`, evenly spread (the first and the last included)."""
    if not items or k <= 0:
        return []
    return [items[i] for i in np.unique(np.linspace(0, len(items) - 1, min(k, len(items))).round().astype(int))]


def pick_snapshots(snapshots: list[tuple[int, np.ndarray, str]], n: int) -> list[tuple[int, np.ndarray, str]]:
    """Up to n snapshots: every infraction first (up to n - 1 of them), then lights and busy traffic (with the
    infractions at most half), then the rest of the run evenly spread; in frame order."""
    hits = _spread([s for s in snapshots if s[2].startswith("infraction")], n - 1)
    scenes = _spread([s for s in snapshots if s[2] in ("light", "traffic")], n // 2 - len(hits))
    taken = {id(s) for s in hits + scenes}
    rest = _spread([s for s in snapshots if id(s) not in taken and not s[2].startswith("infraction")], n - len(hits) - len(scenes))
    return sorted(hits + scenes + rest, key=lambda s: s[0])


def cameras_png(path, snapshots: list[tuple[int, np.ndarray, str]], title: str, *, n: int = 4) -> None:
    """The three views side by side at up to `n` moments of the run (see pick_snapshots); a note where the run
    ended before its first observation (an attack that failed on frame 0)."""
    if not snapshots:
        fig, ax = plt.subplots(figsize=(9, 1.6))
        ax.axis("off")
        ax.text(0.5, 0.5, f"{title}\nno camera frame: the run ended before its first observation", ha="center", va="center", fontsize=10)
        atomic_savefig(fig, path, dpi=110)
        plt.close(fig)
        return
    rows = pick_snapshots(snapshots, n)
    fig, axes = plt.subplots(len(rows), 1, figsize=(9, 1.95 * len(rows) + 0.4), squeeze=False)
    for ax, (frame, cams, tag) in zip(axes[:, 0], rows):
        ax.imshow(np.concatenate(list(cams), axis=1), interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_ylabel(f"frame {frame}\n{tag}", fontsize=8)
    axes[0, 0].set_title(f"{title}   (left | centre | right)", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
