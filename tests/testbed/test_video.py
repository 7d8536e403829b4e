"""`--video`: town1/smoke recorded to run.mp4, read back; recording changes nothing in the run."""

import json
from functools import partial

import numpy as np
import pytest

from reports.video import VideoError, check_encoder, read_frames
from sim.runner import run_route, without_wall_clock
from testbed import route as route_cli

ATTACK_START = 200
FRAMES = 320  # the drive is cut here: 120 attacked frames, the border's switch at ATTACK_START well inside


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The expert on town1/smoke under ESIA from frame ATTACK_START, run once with --video and once without, each
    cut after FRAMES frames (the route CLI's drive, ended as `testbed.bench` ends one)."""
    folders = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(route_cli, "run_route", partial(run_route, max_frames=FRAMES))
        for video in (True, False):
            out = tmp_path_factory.mktemp("video" if video else "plain")
            argv = ["--agent", "expert", "--route", "town1/smoke", "--traffic", "none", "--attack", "esia", "--attack-start", str(ATTACK_START)]
            argv += ["--width", "96", "--height", "64", "--out", str(out), "--no-progress"] + (["--video", "--video-every", "2"] if video else [])
            assert route_cli.main(argv) == 0
            folders[video] = out
    return folders


@pytest.mark.slow
def test_video_has_one_frame_per_recorded_tick(recorded):
    result = json.loads((recorded[True] / "result.json").read_text())
    assert result["status"] == "cut" and result["frames"] == FRAMES
    count, frames = read_frames(recorded[True] / "run.mp4", every=5)
    assert count == (result["frames"] - 1) // 2 + 1  # observations 0 .. frames-1, every 2nd
    h, w, _ = frames[0].shape
    assert (w, h) == (3 * 96 * 3 + 192, 192 + 44)  # the cameras (96 x 64) scaled to 192 px high, a 192 px top-down view, the strip

    def border(img):  # the cameras' top edge: red (BGR) on attacked frames
        b, g, r = img[2, 10:900].mean(axis=0)
        return r > 150 and b < 110 and g < 110

    assert not border(frames[ATTACK_START // 10 - 1]) and border(frames[ATTACK_START // 10 + 1])  # video frames 95 and 105
    assert not (recorded[False] / "run.mp4").exists()


@pytest.mark.slow
def test_recording_changes_nothing_in_the_run(recorded):
    a, b = (json.loads((recorded[v] / "result.json").read_text()) for v in (True, False))
    assert without_wall_clock(a) == without_wall_clock(b)
    with np.load(recorded[True] / "trace.npz") as x, np.load(recorded[False] / "trace.npz") as y:
        assert x.files == y.files and all(np.array_equal(x[k], y[k]) for k in x.files)


def test_bad_video_arguments_fail_before_the_run(tmp_path, capsys):
    with pytest.raises(VideoError):
        check_encoder(tmp_path / "missing")
    assert route_cli.main(["--route", "town1/smoke", "--video", "--video-every", "0", "--out", str(tmp_path / "r")]) == 2
    assert "--video-every must be >= 1" in capsys.readouterr().err
    assert not (tmp_path / "r" / "result.json").exists()
