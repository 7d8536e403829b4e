"""The import rules of the layout (docs/design.md), read from the source with `ast` (nothing may import tests)."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# the floors, lowest first (docs/design.md): a package imports its own modules and those of the floors below it,
# never a package beside it or above it; the players' floor is ordered too (each may import the ones before it)
FLOORS = (
    ("core",),  # the ground: contracts of files and command lines, and plumbing
    ("worlds", "reports"),  # the town; reports from result dicts and arrays
    ("sim",),  # the simulation and its scoring
    ("attacks",),  # the players: attacks, agents, the gate, detectors, the white-box attacker
    ("agents",),
    ("gate",),
    ("detectors",),
    ("adaptive",),
    ("testbed",),  # the entry points
)
PACKAGES = tuple(p for floor in FLOORS for p in floor)
ALLOWED = {p: {p, *(q for lower in FLOORS[:k] for q in lower)} for k, floor in enumerate(FLOORS) for p in floor}


def project_imports(path: Path) -> set[str]:
    """The project modules a file imports, anywhere in it (top level or inside functions)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return {n for n in names if n.split(".")[0] in (*PACKAGES, "tests")}


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_follow_the_floors(package):
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        bad += [f"{path.relative_to(REPO)} imports {m}" for m in sorted(project_imports(path)) if m.split(".")[0] not in ALLOWED[package]]
    assert not bad, "\n".join(bad)


def test_every_package_has_a_floor():
    """A new package is placed on a floor before its imports are checked."""
    found = {p.parent.name for p in REPO.glob("*/__init__.py")}
    assert found == set(PACKAGES), f"packages without a floor: {sorted(found - set(PACKAGES))}; floors without a package: {sorted(set(PACKAGES) - found)}"
