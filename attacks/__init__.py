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


def attack_params(attack) -> dict:
    """The parameters recorded in result.json."""
    if attack is None:
        return {}
    return {k: v for k, v in vars(attack).items() if not k.startswith("_") and k not in ("bank", "n", "name")}
