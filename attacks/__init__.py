"""Camera attacks: Poltergeist (blur), SNAL (faint ghosts in an l-inf ball), ESIA (coloured strips)."""

from __future__ import annotations

ATTACKS = ("none", "poltergeist", "snal", "esia")


def make_attack(name: str, epsilon: int = 8, severity: str = "high"):
    """Build an attack by name with the paper's reference parameters (None for 'none')."""
    if name == "none":
        return None
    if name == "poltergeist":
        from attacks.poltergeist import Poltergeist

        return Poltergeist()
    if name == "snal":
        from attacks.snal import SNAL

        return SNAL(epsilon=epsilon)
    if name == "esia":
        from attacks.esia import ESIA

        return ESIA(severity=severity)
    raise ValueError(f"unknown attack {name!r}; valid: {', '.join(ATTACKS)}")
