"""Faults of user code in the loop: an agent, attack or detector that raises, exits, hangs or breaks its contract ends
the route as the Leaderboard's "Agent crashed" does (scored as driven, status SOURCE_error), never the testbed."""

from __future__ import annotations

import traceback

import numpy as np

from sim.contracts import DETECTOR_LABELS

USER_FAULTS = (Exception, SystemExit, KeyboardInterrupt)  # what user code may raise into the loop (a real Ctrl-C is told apart by the runner)
PROBABILITY_SUM = 1e-3  # how far a detector's scores may sum from 1


class Interrupted(KeyboardInterrupt):
    """A real Ctrl-C during a run (the runner's SIGINT handler raises it), told apart from a KeyboardInterrupt that user code raises."""


class PluginFault(Exception):
    """A plugin (`source`: "agent", "attack" or "detector") failed mid-run: its exception, or the contract it broke;
    `frames` is the user's traceback ('' for a broken contract, which has no user frames to show)."""

    def __init__(self, source: str, error: BaseException, frames: str = "") -> None:
        super().__init__(f"{source}: {type(error).__name__}: {error}")
        self.source, self.error, self.frames = source, error, frames


def user_traceback(error: BaseException) -> str:
    """The traceback of a plugin's exception from the plugin's own frame on (the testbed's call site left out)."""
    tb = error.__traceback__
    return "".join(traceback.format_exception(type(error), error, tb.tb_next if tb is not None else None))


def call_plugin(source: str, fn, *args):
    """`fn(*args)`, with whatever it raises (an exception, sys.exit, a KeyboardInterrupt of its own) as a PluginFault."""
    try:
        return fn(*args)
    except (PluginFault, Interrupted):
        raise
    except USER_FAULTS as e:  # noqa: BLE001 - user code
        raise PluginFault(source, e, user_traceback(e)) from e


def reset_attack(attack) -> None:
    """Start a stateful attack afresh (its optional `reset()`, as a PluginFault if it fails); nothing for others."""
    reset = getattr(attack, "reset", None)
    if attack is not None and callable(reset):
        call_plugin("attack", reset)


def checked_cameras(value, like: np.ndarray) -> np.ndarray:
    """An attack's output, if it keeps the contract: an array of the input's shape, uint8; a PluginFault otherwise."""
    if not isinstance(value, np.ndarray):
        raise PluginFault("attack", TypeError(f"the attack returned {type(value).__name__}, not a numpy array of cameras"))
    if value.shape != like.shape:
        raise PluginFault("attack", ValueError(f"the attack returned cameras of shape {value.shape}, not {like.shape}"))
    if value.dtype != np.uint8:
        raise PluginFault("attack", TypeError(f"the attack returned {value.dtype} cameras, not uint8 (0-255)"))
    return value


def checked_scores(value) -> np.ndarray:
    """A detector's scores for one frame, if they keep the contract: four finite probabilities summing to 1; a PluginFault otherwise."""
    try:
        scores = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PluginFault("detector", TypeError(f"observe() returned {type(value).__name__} {value!r:.60}, not {len(DETECTOR_LABELS)} scores")) from None
    if scores.shape != (len(DETECTOR_LABELS),):
        raise PluginFault(
            "detector",
            ValueError(
                f"observe() returned scores of shape {scores.shape}, not ({len(DETECTOR_LABELS)},): one probability per label {', '.join(DETECTOR_LABELS)}"
            ),
        )
    if not np.all(np.isfinite(scores)) or scores.min() < 0.0 or abs(scores.sum() - 1.0) > PROBABILITY_SUM:
        raise PluginFault("detector", ValueError(f"observe() returned {np.round(scores, 4).tolist()}: not finite probabilities summing to 1"))
    return scores
