"""Camera attacks: the paper's Poltergeist (blur), SNAL (faint ghosts in an l-inf ball) and ESIA (coloured strips),
and camera tampering no detector is trained on (attacks.tamper: blackout, occlusion, freeze, replay, sticker, noise,
cast on the left camera when given by name, a phantom car on the centre one, the whole feed delayed by 2 s or 0.5 s)."""

from __future__ import annotations

PAPER_ATTACKS = ("poltergeist", "snal", "esia")
TAMPERING = ("blackout", "occlusion", "freeze", "replay", "sticker", "noise", "cast", "phantom", "delay2s", "delay500ms")
ATTACKS = ("none", *PAPER_ATTACKS, *TAMPERING)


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
    if name in TAMPERING:
        from attacks import tamper

        return tamper.TAMPERING[name]()
    raise ValueError(f"unknown attack {name!r}; valid: {', '.join(ATTACKS)}")
