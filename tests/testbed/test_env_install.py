"""The installed project (the README's set-up): the env is registered and the CPU pinned at interpreter start, so
a script may import gymnasium (and numpy) before anything of ours and still drive the same bits."""

import importlib.util
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("_ad2_testbed_startup") is None, reason="the project is not installed (pip install -r requirements.txt)"
)

DRIVE = """
import hashlib, numpy as np
import gymnasium as gym
from testbed.env import to_observation
from testbed.runspec import RunSpec
from sim.runner import AGENT_STREAM
env = gym.make("ad2testbed/TownDrive-v0", route="town1/smoke", traffic="dense")
obs, _ = env.reset(seed=0)
agent = RunSpec(agent="fuser").make_agent()
agent.reset(env.unwrapped.route, np.random.default_rng([0, AGENT_STREAM]))
h = hashlib.sha256()
for frame in range(60):
    c = agent.act(to_observation(obs, frame, frame * 0.05))
    action = np.array([c.steer, c.throttle, c.brake])
    h.update(action.tobytes())
    obs, *_ = env.step(action)
    h.update(obs["cameras"].tobytes())
print(h.hexdigest())
"""


def run(code: str, cwd) -> subprocess.CompletedProcess:
    """Python in a fresh process, outside the repository, warnings shown."""
    return subprocess.run([sys.executable, "-W", "always", "-c", code], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_gym_make_works_in_a_fresh_process_without_importing_testbed(tmp_path):
    code = (
        "import sys, gymnasium as gym\n"
        "env = gym.make('ad2testbed/TownDrive-v0', route='town1/smoke', traffic='none', width=64, height=48)\n"
        "obs, info = env.reset(seed=0)\n"
        "print(obs['cameras'].shape, 'testbed.env' in sys.modules)\n"
    )
    p = run(code, tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["(3,", "48,", "64,", "3)", "True"]


def test_numpy_first_loads_the_pinned_kernels(tmp_path):
    """numpy imported before testbed reads the pins all the same (on an AVX-512 CPU: no x86-64-v4 kernels)."""
    code = (
        "import numpy, os\n"
        "from numpy._core._multiarray_umath import __cpu_features__ as f\n"
        "import testbed\n"
        "print(os.environ.get('OPENBLAS_CORETYPE'), f.get('X86_V4'))\n"
    )
    p = run(code, tmp_path)
    assert p.returncode == 0, p.stderr
    from core.cpu import cpu_flags

    pinned = "avx2" in cpu_flags() and "fma" in cpu_flags()
    assert p.stdout.split()[0] == ("Haswell" if pinned else "None")
    assert p.stdout.split()[1] in ("False", "None")  # x86-64-v4 off, or a CPU (or numpy) without it
    assert "imported before the project" not in p.stderr


@pytest.mark.slow
def test_the_same_bits_whatever_the_import_order(tmp_path):
    """The learned agent driving the env: gymnasium first or testbed first, one hash."""
    first = run("import testbed\n" + DRIVE, tmp_path)
    second = run(DRIVE, tmp_path)  # DRIVE itself imports numpy and gymnasium before testbed
    assert first.returncode == 0 and second.returncode == 0, first.stderr + second.stderr
    assert first.stdout == second.stdout
    assert "imported before the project" not in second.stderr
