"""The examples run as a user runs them: a short PPO training writes its learning curve."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_ppo_example_trains_and_draws_its_curve(tmp_path):
    pytest.importorskip("stable_baselines3", reason="Stable-Baselines3 is the optional rl extra: pip install -e '.[rl]'")
    out = tmp_path / "ppo"
    p = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "train_ppo.py"), "--steps", "256", "--rollout", "128", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    curve = json.loads((out / "curve.json").read_text())["curve"]
    assert [c["steps"] for c in curve] == [128, 256]
    assert all(c["route_completion"] > 0 for c in curve)  # accel centred on 0: the untrained policy moves the car
    assert (out / "curve.png").stat().st_size > 5000 and (out / "ppo.zip").exists()


def test_ppo_example_refuses_a_rollout_longer_than_training():
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "train_ppo.py"), "--steps", "10", "--rollout", "128"], capture_output=True, text=True)
    assert p.returncode == 2 and "--steps must be at least --rollout" in p.stderr and "Traceback" not in p.stderr
