"""The sweep on Ray (`--backend ray`): the same run folders and results as the local backend."""

import json

import pytest

from testbed import sweep
from testbed.runner import without_wall_clock

ray = pytest.importorskip("ray", reason="the optional extra: pip install '.[ray]'")
ARGS = [
    "--preset",
    "mini",
    "--agents",
    "expert",
    "--route",
    "town1/smoke",
    "--traffic",
    "none",
    "--seeds",
    "1",
    "--width",
    "64",
    "--height",
    "48",
]  # cheap runs: the backends, not the traffic, are under test


def results(folder) -> dict:
    """Each run's result.json, minus the wall-clock keys, by run folder name."""
    out = {}
    for path in sorted(folder.glob("*/result.json")):
        r = json.loads(path.read_text())
        out[path.parent.name] = without_wall_clock(r)
    return out


@pytest.mark.slow
def test_ray_backend_gives_the_local_backends_results(tmp_path, monkeypatch):
    monkeypatch.setenv("RAY_worker_niceness", "0")  # Ray's default, 15, starves the runs beside any other work
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        assert sweep.main([*ARGS, "--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    finally:
        ray.shutdown()
    assert sweep.main([*ARGS, "--out", str(tmp_path / "local")]) == 0
    a, b = results(tmp_path / "ray"), results(tmp_path / "local")
    assert len(a) == 2 and a == b
    for name in ("table4_esia.md", "table8_esia_criteria.csv"):
        assert (tmp_path / "ray" / name).read_text() == (tmp_path / "local" / name).read_text()


def test_address_needs_the_ray_backend(capsys):
    assert sweep.main([*ARGS, "--address", "127.0.0.1:6379"]) == 2
    assert "--address is for --backend ray" in capsys.readouterr().err
