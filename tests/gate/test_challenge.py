"""The camera challenge: the gains the camera and the gate share, the check that a live feed passes and a delayed or
frozen one fails, and the frame with its gain divided out (the gate's use of it: tests/gate/test_gate.py)."""

import numpy as np
import pytest

from gate.challenge import ChallengeCheck, undo_gain
from sim.challenge import LEVELS, ExposureChallenge


def scene(n: int, seed: int = 0) -> list[np.ndarray]:
    """n frames of a scene drifting a pixel a frame past the cameras, (3, 24, 40, 3) float32 grey levels: smooth
    shading with fine texture, whose mean brightness changes by a fraction of a per cent from frame to frame."""
    rng = np.random.default_rng(seed)
    columns = np.arange(40 + n, dtype=np.float32)
    shading = 110 + 40 * np.sin(columns / 23.0)[None, None, :, None] + rng.uniform(-15, 15, (3, 24, 40 + n, 3))
    return [shading[:, :, t : t + 40].astype(np.float32) for t in range(n)]


def challenged(frames: list[np.ndarray], challenge: ExposureChallenge) -> list[np.ndarray]:
    """The frames as the challenged camera delivers them: each frame's gain applied, rounded to uint8."""
    return [np.clip(np.rint(f * np.float32(challenge.gain(t))), 0, 255).astype(np.uint8) for t, f in enumerate(frames)]


def test_the_gains_come_from_the_seed_and_never_repeat_a_level():
    a, b, c = ExposureChallenge(3, 0.04), ExposureChallenge(3, 0.04), ExposureChallenge(4, 0.04)
    gains = [a.gain(t) for t in range(200)]
    assert gains == [b.gain(t) for t in range(200)] and gains != [c.gain(t) for t in range(200)]
    assert all(g != h for g, h in zip(gains, gains[1:]))  # every frame moves against the one before
    assert {round((g - 1) / 0.04, 6) for g in gains} == {round(v, 6) for v in LEVELS}
    assert a.gain(17) == gains[17]  # asked again, the same
    with pytest.raises(ValueError, match="swing"):
        ExposureChallenge(0, 0.5)


def test_a_live_feed_passes_and_a_delayed_or_frozen_one_fails():
    challenge = ExposureChallenge(1, 0.04)
    live = challenged(scene(120), challenge)
    feeds = {"live": live, "delayed": live[:1] * 10 + live[:-10], "frozen": [live[0]] * len(live)}
    flagged = {}
    for name, feed in feeds.items():
        check = ChallengeCheck(challenge)
        flagged[name] = [check.observe(t, f) for t, f in enumerate(feed)]
    assert not any(flagged["live"])
    assert np.mean(flagged["delayed"][20:]) >= 0.9 and np.mean(flagged["frozen"][20:]) >= 0.9


def test_undoing_the_gain_gives_back_the_frame_within_a_grey_level():
    challenge = ExposureChallenge(2, 0.1)
    frames = scene(5)
    for t, (f, c) in enumerate(zip(frames, challenged(frames, challenge))):
        assert np.abs(undo_gain(c, challenge.gain(t)).astype(int) - np.rint(f)).max() <= 1


@pytest.mark.parametrize(
    "options, message",
    [
        ({"challenge": 0.04}, "needs a --fallback"),
        ({"challenge": 0.01, "detector": "ad2", "fallback": "brake"}, "below 0.02"),
        ({"challenge": 0.2, "detector": "ad2", "fallback": "brake"}, "0 \\(off\\) to 0.1"),
        ({"challenge": 0.04, "detector": "ad2", "fallback": "brake", "blank_cameras": True}, "blank frame"),
    ],
)
def test_a_challenge_the_cameras_could_not_answer_is_refused(options, message):
    from core.cli import UsageError
    from testbed.runspec import RunSpec

    with pytest.raises(UsageError, match=message):
        RunSpec(**options).check()


def test_a_challenged_run_has_its_own_folder_name():
    from testbed.runspec import RunSpec
    from testbed.sweep import run_name

    plain = RunSpec(agent="fuser", detector="ad2", fallback="lidar", attack="delay2s")
    assert run_name(plain) != run_name(RunSpec(**{**vars(plain), "challenge": 0.04}))
    assert run_name(RunSpec(**{**vars(plain), "challenge": 0.04})).endswith("_challenge0.04_s0")


@pytest.mark.slow
def test_in_closed_loop_the_cameras_answer_the_gates_challenge_and_a_frozen_one_does_not():
    """The simulation's cameras and the gate use the same gains frame by frame: unattacked, no frame fails; a camera
    frozen from frame 30 fails the challenge within 10 frames."""
    from sim.runner import run_route
    from testbed.runspec import RunSpec

    runs = {}
    for attack in ("none", "freeze"):
        spec = RunSpec(agent="expert", route="town1/smoke", traffic="light", detector="ad2", fallback="brake", challenge=0.04, attack=attack, attack_start=30)
        runs[attack] = run_route(spec.make_agent(), spec.routes()[0], 0, config=spec.sim_config(), progress=False, max_frames=60).result
    assert not any(a["label"] == "challenge" for a in runs["none"]["alarms"])
    first = min(a["first"] for a in runs["freeze"]["alarms"] if a["label"] == "challenge")
    assert 30 <= first <= 40, runs["freeze"]["alarms"]
