"""A two-configuration mini sweep writes the paper's tables and figure, and resumes without redoing runs."""
import json

import pytest


@pytest.mark.slow
def test_mini_sweep_tables_and_resume(cli, tmp_path):
    def sweep(out):
        return cli("testbed.sweep", "--preset", "mini", "--agents", "expert", "--route", "town1/smoke", "--traffic", "none", "--out", str(out))

    proc = sweep(tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "running 2" in proc.stdout
    table = (tmp_path / "table4_esia.md").read_text()
    assert "| Agent |" in table and table.count("\n") >= 4  # header, rule, the no-attack row and the ESIA row
    csv = (tmp_path / "table8_esia_criteria.csv").read_text().splitlines()
    assert csv[0].startswith("Agent,Config,Seed,Route Completion Test")
    assert (tmp_path / "figure4_lane_deviation.png").stat().st_size > 10_000
    r = json.loads((tmp_path / "expert_esia_high_d4_s0" / "result.json").read_text())
    assert r["attack"]["name"] == "esia" and r["attacked_frames"] > 0
    # break one run: the rerun redoes only that one
    (tmp_path / "expert_none_s0" / "result.json").unlink()
    proc = sweep(tmp_path)
    assert proc.returncode == 0 and "1 of 2 runs already finished" in proc.stdout and "running 1" in proc.stdout
