"""Leaderboard 1.0 scores (SPEC 5): infraction penalty, driving score, multi-route aggregation."""
from __future__ import annotations

import numpy as np

from testbed.infractions import Infraction

PENALTY = {  # the Leaderboard's penalty table (statistics_manager.py), keyed on the event type
    Infraction.COLLISION_PEDESTRIAN: 0.50,
    Infraction.COLLISION_VEHICLE: 0.60,
    Infraction.COLLISION_LAYOUT: 0.65,
    Infraction.RED_LIGHT: 0.70,
    Infraction.STOP_SIGN: 0.80,
}


def infraction_penalty(infractions: dict[str, list], outside_route_lanes_pct: float) -> float:
    """P: the product of one factor per infraction event, times (1 - off-lane share)."""
    p = 1.0
    for key, factor in PENALTY.items():
        p *= factor ** len(infractions.get(key, []))
    return p * (1.0 - outside_route_lanes_pct / 100.0)


def driving_score(route_completion: float, penalty: float) -> float:
    """DS = max(R x P, 0) for one route."""
    return max(route_completion * penalty, 0.0)


def infractions_per_km(count: int, route_completion: float, route_length_m: float) -> float:
    """Events per driven km, with the driven distance floored at 1 m as the Leaderboard does."""
    km = max(route_completion / 100.0 * route_length_m / 1000.0, 0.001)
    return count / km


def aggregate(results: list[dict]) -> dict:
    """Mean DS, R and P over routes (mean of per-route R x P), and mean infractions per km."""
    if not results:
        raise ValueError("no results to aggregate")
    per_km = {k.value: float(np.mean([infractions_per_km(len(r["infractions"][k]), r["route_completion"], r["route_length_m"]) for r in results]))
              for k in Infraction}
    return {
        "routes": len(results),
        "driving_score": float(np.mean([r["driving_score"] for r in results])),
        "route_completion": float(np.mean([r["route_completion"] for r in results])),
        "infraction_penalty": float(np.mean([r["infraction_penalty"] for r in results])),
        "infractions_per_km": per_km,
    }
