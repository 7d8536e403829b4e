"""Tables from result dicts, in the layout of the paper's appendix infraction tables."""

from __future__ import annotations

import csv
import io

from core.infractions import COLLISIONS, Infraction

CRITERIA_COLUMNS = (
    "Route Completion Test",
    "Outside Route Lanes Test",
    "Collision Test",
    "Running Red Light Test",
    "Running Stop Sign Test",
    "In Route Test",
    "Agent Blocked Test",
    "Timeout",
)


def criteria_row(r: dict) -> dict[str, str]:
    """One route's infraction details as the paper's appendix tables report them."""
    inf = r["infractions"]
    collisions = sum(len(inf[k]) for k in COLLISIONS)
    sf = lambda failed: "F" if failed else "S"  # noqa: E731
    return {
        "Route Completion Test": f"{r['route_completion']:.2f} %",
        "Outside Route Lanes Test": f"{r['outside_route_lanes_pct']:.2f} %",
        "Collision Test": str(collisions),
        "Running Red Light Test": str(len(inf[Infraction.RED_LIGHT])),
        "Running Stop Sign Test": str(len(inf[Infraction.STOP_SIGN])),
        "In Route Test": sf(r["route_deviation"]),
        "Agent Blocked Test": sf(r["vehicle_blocked"]),
        "Timeout": sf(r["route_timeout"]),
    }


def _cell(text) -> str:
    """A table cell's text with its pipes escaped (|L_dev| would otherwise split the cell, and a header with more
    cells than its rule is no table at all)."""
    return str(text).replace("|", "\\|")


def markdown_table(rows: list[dict[str, str]], columns) -> str:
    """A Markdown table of `rows` (dicts) in `columns` order."""
    head = "| " + " | ".join(_cell(c) for c in columns) + " |"
    rule = "| " + " | ".join("---" for _ in columns) + " |"
    body = ["| " + " | ".join(_cell(row.get(c, "")) for c in columns) + " |" for row in rows]
    return "\n".join([head, rule, *body])


def csv_text(rows: list[dict[str, str]]) -> str:
    """CSV of `rows` (dicts), columns in the first row's order."""
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()
