"""The schemas of what the project writes and reads back (core.result_schema): valid Draft 2020-12, finite numbers
only, and a fault told in one line naming the key, the first in the schema's order."""

import json

import pytest
from jsonschema import Draft202012Validator

from core import result_schema
from core.cli import UsageError
from core.provenance import REPO
from core.result_schema import PUBLISHED, RERUNNABLE, STUDY_MANIFEST, check

GATED = json.loads((REPO / "results/gated/runs/fuser-ad2-hold_snal_eps8_d1_from1500_s0/result.json").read_text())


def fault(value, schema) -> str:
    """The one line `check` refuses `value` with."""
    with pytest.raises(UsageError) as e:
        check(value, schema, "x.json")
    assert "\n" not in str(e.value)
    return str(e.value)


@pytest.mark.parametrize("name", ["RESULT", "RERUNNABLE", "ATTACKED", "GATED", "PUBLISHED", "LOG_LINE", "STUDY_MANIFEST"])
def test_every_schema_is_a_valid_draft_2020_12_schema(name):
    Draft202012Validator.check_schema(getattr(result_schema, name))


def test_a_published_gated_run_passes_both_readers():
    check(GATED, PUBLISHED, "x.json")
    check(GATED, RERUNNABLE, "x.json")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), 10**400, True, "1"])
def test_a_number_is_finite_and_no_bool(value):
    assert fault({**GATED, "driving_score": value}, RERUNNABLE).startswith("x.json: driving_score is ")


@pytest.mark.parametrize("value", [True, 1.0, None])
def test_an_integer_is_no_bool_nor_a_whole_float(value):
    said = fault({**GATED, "seed": value}, PUBLISHED)
    assert said.startswith("x.json: seed is ") and said.endswith(", not an integer")


@pytest.mark.parametrize("name", ["hold\n", "../x", "", "-x", "a b"])
def test_a_fallback_that_would_not_make_a_file_name_is_refused(name):
    assert "fallback is " in fault({**GATED, "fallback": name}, PUBLISHED)


def test_an_attacked_and_a_gated_run_need_what_they_add():
    assert fault({**GATED, "attack": {**GATED["attack"], "interval": None}}, PUBLISHED) == "x.json: attack.interval is None, not an integer"
    assert fault({k: v for k, v in GATED.items() if k != "ticks_per_second"}, PUBLISHED) == "x.json: ticks_per_second is missing"
    check({**GATED, "attack": {"name": "none", "interval": None}, "fallback": "none"}, PUBLISHED, "x.json")  # neither: nor needed


def test_the_first_fault_in_the_schemas_order_is_told_with_every_key_missing_there():
    assert fault({"runs": 2, "planned_runs": "2"}, STUDY_MANIFEST) == "x.json: planned_runs is '2', not an integer"
    assert fault({"planned_runs": 2}, STUDY_MANIFEST).startswith("x.json: runs, commands, commits, learned_files, first_run, ")
    assert fault({**GATED, "learned_files": {"odd\nname": 5}}, PUBLISHED) == "x.json: learned_files['odd\\nname'] is 5, not a string"


def test_a_long_or_deep_value_is_told_short():
    deep: list = []
    for _ in range(500):
        deep = [deep]
    assert fault({**GATED, "agent": deep}, PUBLISHED) == "x.json: agent is [[[[...]]]], not a string"
    assert len(fault({**GATED, "route": "x" * 10_000}, PUBLISHED)) < 200
    assert fault([1], PUBLISHED) == "x.json: it is [1], not an object"
