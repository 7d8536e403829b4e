"""The import rules of the layout (docs/design.md), read from the source with `ast` (nothing may import tests)."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("worlds", "testbed", "agents", "gate", "attacks", "detectors", "reports", "adaptive")
TESTBED_CLIS = ("route", "bench", "sweep", "gallery", "runspec", "env", "rerun")  # the harness's entry points load plugins
# offline: they drive the simulator and the attacks
DETECTOR_DRIVERS = ("dataset", "samples", "train", "evaluate", "alarm_rule", "open_set", "false_alarms", "rig_fit")

# package -> the project modules it may import (a package name allows all of it, a dotted name that module only);
# reports take testbed.cli for errors as one line and testbed.result_schema for the schemas of what they read; the gate
# wraps an agent and reads the route plan, and only the harness's entry points build it (the runner reads it through
# testbed.contracts.Gate)
ALLOWED = {
    "worlds": {"worlds", "reports.io"},
    "attacks": {"attacks"},
    "reports": {"reports", "testbed.infractions", "testbed.contracts", "testbed.record", "testbed.result_schema", "testbed.cpu", "testbed.cli"},
    "detectors": {"detectors", "testbed.contracts", "testbed.plugins", "testbed.weights", "testbed.numpy_nn"},
    "testbed": {"testbed", "worlds", "reports"},
    "agents": {"agents", "testbed", "worlds", "reports.io", "attacks.snal"},
    "gate": {"gate", "agents", "testbed", "worlds"},
    "adaptive": {"adaptive", "agents", "gate", "detectors", "attacks", "testbed", "reports"},  # white box: it sees the agent and the detector
}


def project_imports(path: Path) -> set[str]:
    """The project modules a file imports, anywhere in it (top level or inside functions)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return {n for n in names if n.split(".")[0] in (*PACKAGES, "tests")}


def allowed(module: str, rules: set[str]) -> bool:
    return any(module == r or module.startswith(r + ".") for r in rules)


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_follow_the_layout(package):
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        rules = ALLOWED[package]
        if package == "testbed" and path.stem in TESTBED_CLIS:
            rules = rules | {"agents", "gate", "attacks", "detectors", "adaptive"}
        if package == "detectors" and path.stem in DETECTOR_DRIVERS:
            rules = rules | {"testbed", "worlds", "agents", "gate", "attacks", "reports"}
        if package == "detectors" and path.stem == "baselines":  # CoP / CoRP take the fuser's camera encoder as their CNN
            rules = rules | {"agents.fuser", "agents.inputs"}
        bad += [f"{path.relative_to(REPO)} imports {m}" for m in sorted(project_imports(path)) if not allowed(m, rules)]
    assert not bad, "\n".join(bad)
