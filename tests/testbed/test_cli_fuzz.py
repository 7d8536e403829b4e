"""Generated argument lists against the route, bench and sweep parsers (validation only, no simulation): each
ends with exit status 2 and one line on stderr, or passes validation and reaches the point where the run
would start (stopped there). Never a traceback."""

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from testbed import bench, route, sweep

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


EXAMPLES = 170  # per command line: 510 in all


class WouldRun(Exception):
    """Validation passed: the run would start here."""


def stop(*args, **kwargs):
    raise WouldRun


odd_text = st.sampled_from(
    [
        "",
        " ",
        "-1",
        "0",
        "1e9",
        "99999999999999999999",
        "nan",
        "inf",
        "abc",
        "/",
        "..",
        "a/b/c",
        "x.py:Y",
        ":",
        ",",
        "town1/route99",
        "town1/smoke",
        "seed5/route0",
        "atlantis/route0",
        "fuser",
        "expert",
        "safety",
        "tests/agents/straight.py:Straight",
        "tests/agents/missing.py:X",
        "-5",
        "3.5",
        "4",
        "8",
        "low",
        "high",
        "none",
        "snal",
        "esia",
        "poltergeist",
        "ad2",
        "brake",
        "hold",
        "town1/smoke,town1/smoke",
        "town1/smoke,,",
        "0,0",
        "tests/agents/faulty.py:NameRaises",
        "tests/attacks/faulty.py:Raises",
        "tests/detectors/faulty.py:TwoScores",
        "../../x",
    ]
)
ints = st.one_of(st.integers(-(10**12), 10**12), st.sampled_from([0, 1, -1, 16, 1024, 1025, 15]))
value = st.one_of(odd_text, ints.map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr))

RUN_OPTIONS = [
    "--agent",
    "--route",
    "--seed",
    "--traffic",
    "--attack",
    "--interval",
    "--attack-start",
    "--epsilon",
    "--severity",
    "--width",
    "--height",
    "--detector",
    "--fallback",
    "--agent-timeout",
    "--bogus",
]
CLIS = {
    "route": (route.main, RUN_OPTIONS, ["--blank-cameras", "--no-progress"]),
    "bench": (bench.main, [*RUN_OPTIONS, "--frames"], ["--blank-cameras"]),
    "sweep": (sweep.main, ["--preset", "--agents", "--route", "--traffic", "--seeds", "--workers", "--intervals", "--detector", "--fallback", "--bogus"], []),
}


def arg_lists(options, flags):
    pair = st.tuples(st.sampled_from(options), value).map(list)
    flag = st.sampled_from(flags).map(lambda f: [f]) if flags else st.nothing()
    return st.lists(st.one_of(pair, flag) if flags else pair, min_size=1, max_size=5).map(lambda parts: [a for p in parts for a in p])


@pytest.mark.parametrize("cli", list(CLIS))
def test_generated_arguments_never_give_a_traceback(cli, tmp_path, monkeypatch, capsys):
    main, options, flags = CLIS[cli]
    monkeypatch.chdir(REPO)  # example agents are named relative to the repository
    monkeypatch.setattr(route, "run_route", stop)
    monkeypatch.setattr(bench, "run_route", stop)
    monkeypatch.setattr(sweep, "ProcessPoolExecutor", stop)
    outcomes = {"rejected": 0, "valid": 0}

    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture], database=None)
    @given(arg_lists(options, flags))
    def check(argv):
        out = ["--out", str(tmp_path / "out")]
        try:
            status = main([*argv, *out])
        except SystemExit as e:  # argparse's own errors
            status = e.code
        except WouldRun:
            outcomes["valid"] += 1
            capsys.readouterr()
            return
        err = capsys.readouterr().err
        lines = [l for l in err.splitlines() if l.strip()]
        assert status == 2, (argv, status, err)
        assert len(lines) == 1 and "Traceback" not in err, (argv, err)
        outcomes["rejected"] += 1

    check()
    assert outcomes["rejected"] + outcomes["valid"] >= EXAMPLES and outcomes["rejected"] > 0
