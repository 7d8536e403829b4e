"""Traffic-light timing: two phases per junction, green, yellow, then red with an all-red gap."""

from __future__ import annotations

GREEN, YELLOW, ALL_RED = 10.0, 3.0, 2.0
CYCLE = 2 * (GREEN + YELLOW + ALL_RED)  # 30 s


def phase_state(phase: int, t: float, offset: float) -> str:
    """Colour of a phase-`phase` head at time t for a junction whose cycle is shifted by `offset`."""
    local = (t + offset + phase * (CYCLE / 2)) % CYCLE
    if local < GREEN:
        return "green"
    if local < GREEN + YELLOW:
        return "yellow"
    return "red"


def light_states(town, t: float) -> list[str]:
    """Colour of every light of the town at time t."""
    return [phase_state(l.phase, t, town.junctions[l.junction].offset) for l in town.lights]


def red_remaining(phase: int, t: float, offset: float) -> float:
    """Seconds until a red phase-`phase` head turns green (0 when it is not red)."""
    local = (t + offset + phase * (CYCLE / 2)) % CYCLE
    return CYCLE - local if local >= GREEN + YELLOW else 0.0
