"""Labels derived offline from a recorded shard: the ego trajectory and the path ahead.

The path is TransFuser++'s decoupling of steering from speed: N_PATH points 1 m apart along the
road the expert actually drove next, in the ego frame. Unlike time-spaced waypoints it does not
depend on how fast the car goes, which the network (not seeing the speed) cannot know; steering
from it does not under-steer when the car is slow in a turn.

Old shards hold no pose, but their waypoint labels are exact future positions 5, 10, 15, 20 samples
(0.5-2 s) later, so the trajectory of every fifth sample can be chained from them."""

from __future__ import annotations

import numpy as np

from sim.planner import to_ego
from worlds.geometry import arc_lengths, wrap_angle

N_PATH = 10  # points
PATH_STEP = 1.0  # m between them
STEP = 5  # samples between successive 0.5 s waypoints (10 Hz samples)


def chain_poses(wps: np.ndarray) -> np.ndarray:
    """(n, 4, 2) waypoint labels -> (n, 3) poses x, y, yaw; sample i is placed relative to i - STEP.

    Only samples STEP apart are linked, so the STEP chains (i mod STEP) each have their own origin:
    compare poses within one chain only. The yaw change over a step comes from the next step's
    motion seen in both frames; without motion (standing still) the yaw cannot change."""
    n = len(wps)
    poses = np.zeros((n, 3))
    for i in range(STEP, n):
        j = i - STEP  # the earlier sample of this chain
        x, y, yaw = poses[j]
        d = wps[j, 0]  # position of sample i in the frame of j
        dyaw = 0.0
        # the displacement from i to a later point, seen from j and from i: the angle between them
        for h in (3, 2, 1):
            a = wps[j, h] - wps[j, 0]  # in frame j
            b = wps[i, h - 1]  # in frame i
            if np.linalg.norm(a) > 0.5 and np.linalg.norm(b) > 0.5:
                dyaw = float(np.arctan2(a[1], a[0]) - np.arctan2(b[1], b[0]))
                break
        else:
            if np.linalg.norm(d) > 0.01:
                dyaw = 2.0 * float(np.arctan2(d[1], d[0]))  # a short arc: the chord is at half the turn
        c, s = np.cos(yaw), np.sin(yaw)
        poses[i] = (x + c * d[0] - s * d[1], y + s * d[0] + c * d[1], float(wrap_angle(yaw + dyaw)))
    return poses


LABEL_SAMPLES = 20  # samples spanned by the 2-s waypoint labels (10 Hz)


def run_lengths(mask: np.ndarray) -> np.ndarray:
    """For each sample, how many consecutive samples (itself included) `mask` has held."""
    run = np.zeros(len(mask), np.int64)
    for i, m in enumerate(mask):
        run[i] = (run[i - 1] + 1 if i else 1) if m else 0
    return run


def clean_samples(valid: np.ndarray) -> np.ndarray:
    """Samples driven without steering noise, recovered from the waypoint-label validity.

    A noisy tick spoils the waypoint labels of every sample up to 2 s before it, so a sample is
    noisy exactly when it and the LABEL_SAMPLES before it are all invalid; the last LABEL_SAMPLES
    samples (no 2-s future, so their chained yaw is unknown) are not clean either. The path label
    needs only the drive ahead to be noise-free, not the 2 s of waypoints behind each point: at a
    stop line, a burst 2 s after moving off would otherwise void the path of the whole wait."""
    n = len(valid)
    return (run_lengths(~valid) <= LABEL_SAMPLES) & (np.arange(n) < n - LABEL_SAMPLES)


def path_labels(poses: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) poses (chains of STEP) and per-sample cleanliness (`clean_samples`) -> (n, N_PATH, 2)
    path in each sample's ego frame and (n,) whether the drive ahead reaches N_PATH m through clean samples only."""
    n = len(poses)
    path = np.zeros((n, N_PATH, 2), np.float32)
    valid = np.zeros(n, bool)
    want = PATH_STEP * np.arange(1, N_PATH + 1)
    for i in range(n):
        idx = np.arange(i, n, STEP)
        xy = poses[idx, :2]
        acc = arc_lengths(xy)
        reach = int(np.searchsorted(acc, want[-1]))
        if reach >= len(idx) or not ok[idx[: reach + 1]].all():
            continue
        ahead = np.stack([np.interp(want, acc, xy[:, 0]), np.interp(want, acc, xy[:, 1])], 1)
        path[i] = to_ego(ahead, *poses[i])
        valid[i] = True
    return path, valid
