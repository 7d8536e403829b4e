"""The NPC driver model: IDM car-following (HighwayEnv / MetaDrive style) and the junction connector conflicts.

Pure numpy, with no PyBullet in its import chain, so the privileged expert can use it without a scene.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from worlds.town import Town

A_MAX = 1.5  # m/s², maximum acceleration
B_COMF = 3.0  # m/s², comfortable deceleration
T_GAP = 1.5  # s, desired time headway
S0 = 2.0  # m, jam distance (standstill gap to a leader)
V0_FLOOR = 0.1  # m/s, smallest desired speed (keeps v / v0 finite)
GAP_FLOOR = 0.05  # m, smallest gap (keeps s* / gap finite)
A_LAT = 2.0  # m/s², lateral acceleration allowed in curves
CONFLICT_DISTANCE = 2.6  # m, connectors closer than this somewhere conflict


def idm(v: float, v0: float, gap: float, v_lead: float, s0: float = S0) -> float:
    """IDM acceleration toward v0 behind a leader `gap` metres ahead moving at v_lead."""
    free = 1.0 - (v / max(v0, V0_FLOOR)) ** 4
    if gap == np.inf:
        return A_MAX * free
    s_star = s0 + max(0.0, v * T_GAP + v * (v - v_lead) / (2 * np.sqrt(A_MAX * B_COMF)))
    return A_MAX * (free - (s_star / max(gap, GAP_FLOOR)) ** 2)


_CONFLICTS: dict[tuple[str, int], dict[int, set[int]]] = {}


def junction_conflicts(town: Town) -> dict[int, set[int]]:
    """For each junction connector, the other connectors of its junction that pass within
    CONFLICT_DISTANCE of it (crossing, merging, or diverging from the same lane). Cached per town."""
    key = (town.name, town.seed)
    if key not in _CONFLICTS:
        out: dict[int, set[int]] = {}
        for j in town.junctions:
            conns = [c.id for c in town.lanes if c.junction == j.id]
            for a in conns:
                out[a] = set()
            for i, a in enumerate(conns):
                pa = town.lanes[a].points[::2]
                for b in conns[i + 1 :]:
                    pb_ = town.lanes[b].points[::2]
                    if np.min(np.linalg.norm(pa[:, None, :] - pb_[None, :, :], axis=2)) < CONFLICT_DISTANCE:
                        out[a].add(b)
                        out[b].add(a)
        _CONFLICTS[key] = out
    return _CONFLICTS[key]
