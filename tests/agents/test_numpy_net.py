"""The learned agents drive on a numpy copy of their network (torch's MKL and oneDNN kernels differ by CPU vendor)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from agents.fuser.numpy_net import NumpyFuserNet
from agents.registry import load_agent

PROBE = """
import hashlib, json, os, sys
import testbed
if sys.argv[1] == "other":  # another MKL branch and no oneDNN: what another CPU vendor gets from torch
    os.environ["MKL_CBWR"] = "COMPATIBLE"
import numpy as np, torch
from agents.registry import load_agent
torch.backends.mkldnn.enabled = sys.argv[1] != "other"
h = lambda out: hashlib.sha256(b"".join(np.asarray(out[k]).tobytes() for k in sorted(out))).hexdigest()
agent = load_agent("safety")
rng = np.random.default_rng(0)
x = [rng.random((1, 3, 3, 48, 80), dtype=np.float32) - 0.5, rng.random((1, 2, 64, 64), dtype=np.float32), rng.random((1, 8), dtype=np.float32)]
with torch.no_grad():
    t = {k: v.numpy() for k, v in agent.net(*map(torch.from_numpy, x)).items()}
print(json.dumps({"numpy": h(agent.infer(*x)), "torch": h(t)}))
"""


def _inputs(rng: np.random.Generator, b: int) -> list[np.ndarray]:
    return [rng.random((b, 3, 3, 48, 80), dtype=np.float32) - 0.5, rng.random((b, 2, 64, 64), dtype=np.float32), rng.random((b, 8), dtype=np.float32) * 4 - 2]


@pytest.mark.parametrize("name", ["fuser", "safety"])
def test_numpy_forward_matches_torch(name):
    """The copy computes what the trained torch network does, to float rounding, for every output head."""
    agent = load_agent(name)
    x = _inputs(np.random.default_rng(1), 2)
    with torch.no_grad():
        ref = {k: v.numpy() for k, v in agent.net(*map(torch.from_numpy, x)).items()}
    out = NumpyFuserNet(agent.net)(*x)
    assert set(out) == set(ref)
    for k in ref:
        assert out[k].dtype == np.float32 and out[k].shape == ref[k].shape
        np.testing.assert_allclose(out[k], ref[k], rtol=1e-4, atol=1e-4 * float(np.abs(ref[k]).max()), err_msg=k)


def test_numpy_forward_does_not_depend_on_torchs_kernels():
    """Switching torch to another MKL branch without oneDNN changes torch's outputs but not the numpy copy's."""
    runs = [
        json.loads(subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True, cwd=os.getcwd()).stdout)
        for mode in ("pinned", "other")
    ]
    assert runs[0]["torch"] != runs[1]["torch"], "the probe did not change torch's kernels: it shows nothing"
    assert runs[0]["numpy"] == runs[1]["numpy"]
