"""Leaderboard 1.0 scores: infraction penalty, driving score, multi-route aggregation."""

from __future__ import annotations

import numpy as np

from core.infractions import Infraction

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


def infractions_per_km(results: list[dict]) -> dict[str, float]:
    """Events per driven km over routes, as the Leaderboard 1.0's final statistics_manager.py computes them.

    Each route's count is divided by its driven km (R / 100 x route length) and the per-route rates are
    summed, not averaged; a route with R = 0 is skipped (the 2023 leaderboard-1.0 file, which the paper's
    repository also uses; the 2020 file floored the km at 0.001 instead and left out the / 100)."""
    rates = {k.value: 0.0 for k in Infraction}
    for r in results:
        if r["route_completion"] == 0:
            continue  # "avoid adding infractions if the vehicle hasn't moved"
        km = r["route_completion"] / 100.0 * r["route_length_m"] / 1000.0
        for k in Infraction:
            rates[k.value] += len(r["infractions"][k]) / km
    return rates


def aggregate(results: list[dict]) -> dict:
    """Mean DS, R and P over routes (mean of per-route R x P, not mean R x mean P), and infractions per km."""
    if not results:
        raise ValueError("no results to aggregate")
    return {
        "routes": len(results),
        "driving_score": float(np.mean([r["driving_score"] for r in results])),
        "route_completion": float(np.mean([r["route_completion"] for r in results])),
        "infraction_penalty": float(np.mean([r["infraction_penalty"] for r in results])),
        "infractions_per_km": infractions_per_km(results),
    }
