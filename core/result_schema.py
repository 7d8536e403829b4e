"""The JSON Schemas (Draft 2020-12) of the files the project writes and reads back: a result.json (what every run
holds, what an attacked run and a run behind a detector's gate add), a sweep log's line and a study's manifest; and
`check`, which holds a value (one a stranger may have handed over) against one of them and says its first fault in
one line.

Numbers are finite here: NaN and infinity (which Python's json reads and writes) are no numbers, and true and false
are no integers, so a table never averages a NaN nor counts a boolean."""

from __future__ import annotations

import math
import re
import reprlib

from jsonschema import Draft202012Validator, ValidationError, validators

from core.cli import UsageError
from core.infractions import Infraction

STRING = {"type": "string"}
INTEGER = {"type": "integer"}
NUMBER = {"type": "number"}
BOOLEAN = {"type": "boolean"}
LIST = {"type": "array"}
OBJECT = {"type": "object"}  # any object: a metrics file, an evaluation's tables


def nullable(kind: str) -> dict:
    """A value of `kind`, or null."""
    return {"type": [kind, "null"]}


# A pattern matches the whole string: `(?!\n)$` keeps Python's `$` from matching before a final newline.
NAME = {"type": "string", "pattern": r"^[A-Za-z0-9][A-Za-z0-9_.-]*(?!\n)$", "description": "a name of letters, digits, '_', '.' and '-'"}
ROUTE = {"type": "string", "pattern": r"^[^/]+/.+(?!\n)$", "description": "a route (town/name)"}
MACHINE = {"cpu": {"type": ["object", "null"], "properties": {"model": nullable("string")}}, "python": nullable("string")}

RESULT = {  # every result.json: the keys every reader needs, and the kind of each key a reader takes wherever it is there
    "type": "object",
    "required": ["agent", "route", "seed", "status", "route_completion", "infraction_penalty", "driving_score", "infractions"],
    "properties": {
        "agent": STRING,
        "route": ROUTE,
        "seed": INTEGER,
        "traffic": STRING,
        "status": STRING,
        "frames": INTEGER,
        "attack": {
            "type": "object",
            "properties": {
                "name": STRING,
                "interval": nullable("integer"),
                "start": nullable("integer"),
                "params": {"type": "object", "properties": {"epsilon": nullable("number"), "severity": nullable("string")}},
                "mean_abs_perturbation": NUMBER,
            },
        },
        "driving_score": NUMBER,
        "route_completion": NUMBER,
        "infraction_penalty": NUMBER,
        "route_length_m": NUMBER,
        "lane_deviation": {"type": "object", "properties": {"mean_abs": NUMBER, "std_abs": NUMBER}},
        "infractions": {"type": "object", "properties": {k.value: LIST for k in Infraction}},
        "outside_route_lanes_pct": NUMBER,
        "route_deviation": BOOLEAN,
        "vehicle_blocked": BOOLEAN,
        "route_timeout": BOOLEAN,
        "spec": {
            "type": ["object", "null"],
            "properties": {"lighting": STRING, "exposure": NUMBER, "camera_noise": NUMBER, "challenge": NUMBER, "lidar_check": BOOLEAN},
        },
        "fallback": NAME,  # it becomes part of a table's file name
        "alarms": LIST,  # spans of alarmed frames (sim.alarms.alarm_spans; testbed.rerun checks each before it drives)
        "watch": {  # a run a detector watched without a gate: the gate's rule over its frames (reports.benign reads it)
            "type": "object",
            "required": ["rule", "onsets", "onsets_per_km"],
            "properties": {
                "rule": {
                    "type": "object",
                    "required": ["threshold", "confirm", "window"],
                    "properties": {"threshold": NUMBER, "confirm": INTEGER, "window": INTEGER},
                },
                "onsets": {"type": "array", "items": INTEGER},
                "onsets_per_km": nullable("number"),
            },
        },
        "learned_files": OBJECT,  # {file: sha256}: testbed.record checks each name and digest before a rerun reads one
        "provenance": {"type": "object", "properties": {"commit": nullable("string"), "date": nullable("string"), **MACHINE}},
        "wall_seconds": NUMBER,
    },
}
RERUNNABLE = {"allOf": [RESULT], "required": ["traffic", "frames", "learned_files"]}  # what testbed.rerun compares a rerun with
ATTACKED = {  # what an attacked run adds: the tables order and label it by these
    "required": ["attack"],
    "properties": {"attack": {"required": ["interval"], "properties": {"interval": INTEGER, "start": INTEGER}}},
}
GATED = {  # what a run behind a detector's gate adds: the with/without tables
    "required": ["detection_delay", "false_alarms_per_km", "fallback_frames", "ticks_per_second"],
    "properties": {
        "detection_delay": {
            "type": "object",
            "required": ["missed", "bursts"],
            "properties": {"mean_frames": nullable("number"), "missed": INTEGER, "bursts": INTEGER},
        },
        "false_alarms_per_km": NUMBER,
        "fallback_frames": NUMBER,
        "ticks_per_second": NUMBER,
        "attacked_frames_withheld": NUMBER,
        "attacked_frames_unflagged": NUMBER,
    },
}
NOT_NONE = {"not": {"const": "none"}}
ATTACKED_RUN = {"required": ["attack"], "properties": {"attack": {"required": ["name"], "properties": {"name": NOT_NONE}}}}
GATED_RUN = {"required": ["fallback"], "properties": {"fallback": NOT_NONE}}
PUBLISHED = {  # what reports.publish and the results page read of a run
    "allOf": [
        RESULT,
        {"if": ATTACKED_RUN, "then": ATTACKED},
        {"if": GATED_RUN, "then": GATED},
    ],
    "required": ["attack", "route_length_m", "lane_deviation", "outside_route_lanes_pct", "route_deviation", "vehicle_blocked", "route_timeout"],
    "properties": {
        "attack": {"required": ["name", "interval"]},
        "lane_deviation": {"required": ["mean_abs", "std_abs"]},
        "infractions": {"required": [k.value for k in Infraction]},
        "learned_files": {"additionalProperties": STRING},
    },
}
LOG_LINE = {"type": "object", "properties": {"command": STRING, "started": nullable("string"), "wall_seconds": NUMBER}}  # testbed.sweep's
STUDY_MANIFEST = {
    "type": "object",
    "required": ["runs", "planned_runs", "commands", "commits", "learned_files", "first_run", "last_run", "wall_seconds", "machines"],
    "properties": {
        "runs": INTEGER,
        "planned_runs": INTEGER,
        "commands": {"type": "array", "items": STRING},
        "commits": {"type": "array", "items": STRING},
        "learned_files": {"type": "object", "additionalProperties": STRING},
        "first_run": nullable("string"),
        "last_run": nullable("string"),
        "wall_seconds": nullable("number"),
        "run_seconds": nullable("number"),
        "machines": {"type": "array", "items": {"type": "object", "properties": MACHINE}},
    },
}


def _is_number(checker, value) -> bool:
    """A finite int or float (no bool, NaN, infinity, nor an integer beyond a float's range)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _is_integer(checker, value) -> bool:
    """An int, not a bool nor a float that happens to be whole."""
    return isinstance(value, int) and not isinstance(value, bool)


Validator = validators.extend(
    Draft202012Validator,
    type_checker=Draft202012Validator.TYPE_CHECKER.redefine_many({"number": _is_number, "integer": _is_integer}),
)
KINDS = {  # a JSON Schema type, in words
    "string": "a string",
    "integer": "an integer",
    "number": "a finite number",
    "boolean": "true or false",
    "null": "null",
    "object": "an object",
    "array": "a list",
}
KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # a key written bare in a path; others are quoted
SHORT = reprlib.Repr()  # a value in a message: short, whatever its length or depth
SHORT.maxstring, SHORT.maxother, SHORT.maxlong, SHORT.maxlevel = 80, 80, 40, 3


def key_order(schema: dict, order: dict[str, int] | None = None) -> dict[str, int]:
    """Each key a schema names, numbered in the order it first names them (the schemas it combines first): a value's
    faults are reported in this order, the first key a reader of the schema would look at first."""
    order = {} if order is None else order
    for sub in schema.get("allOf", ()):
        key_order(sub, order)
    for name in [*schema.get("properties", {}), *schema.get("required", ())]:
        order.setdefault(name, len(order))
    for sub in [*schema.get("properties", {}).values(), *(schema[k] for k in ("items", "additionalProperties", "then") if isinstance(schema.get(k), dict))]:
        key_order(sub, order)
    return order


def missing(fault: ValidationError, order: dict[str, int]) -> list[str]:
    """The keys a `required` fault finds missing, in the schema's order."""
    return sorted((k for k in fault.validator_value if k not in fault.instance), key=lambda k: (order.get(k, len(order)), k))


def rank(fault: ValidationError, order: dict[str, int]) -> tuple:
    """Where a fault lies, to sort faults by: its key path (a missing key's included), each key by the schema's order."""
    path = [*fault.absolute_path, *(missing(fault, order)[:1] if fault.validator == "required" else [])]
    return tuple((-1, p) if isinstance(p, int) else (order.get(p, len(order)), p) for p in path)


def path_text(path) -> str:
    """A JSON path as a reader writes it: attack.interval, commands[0], learned_files['agents/x.npz']."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        elif KEY.fullmatch(part):
            out += f".{part}" if out else part
        else:
            out += f"[{SHORT.repr(part)}]"
    return out


def say(fault: ValidationError, faults: list[ValidationError], order: dict[str, int]) -> str:
    """One fault in words: the key and what is wrong with it (where keys are missing, every key missing there)."""
    at = list(fault.absolute_path)
    if fault.validator == "required":
        names = {k: None for f in faults if f.validator == "required" and list(f.absolute_path) == at for k in missing(f, order)}
        names = sorted(names, key=lambda k: (order.get(k, len(order)), k))
        return f"{', '.join(path_text([*at, k]) for k in names)} {'is' if len(names) == 1 else 'are'} missing"
    where = path_text(at) or "it"
    if fault.validator == "type":
        kinds = [fault.validator_value] if isinstance(fault.validator_value, str) else fault.validator_value
        return f"{where} is {SHORT.repr(fault.instance)}, not {' or '.join(KINDS[k] for k in kinds)}"
    if "description" in fault.schema:  # a pattern, in words
        return f"{where} is {SHORT.repr(fault.instance)}, not {fault.schema['description']}"
    return f"{where}: {fault.message:.120}"


def check(value, schema: dict, where: str, error: type[Exception] = UsageError) -> None:
    """Raise `error` unless `value` (parsed JSON) conforms to `schema`, with one line: `where` (the file) and the
    first fault in the schema's key order (every key missing there, where keys are missing)."""
    try:
        faults = list(Validator(schema).iter_errors(value))
        if not faults:
            return
        order = key_order(schema)
        message = say(min(faults, key=lambda f: rank(f, order)), faults, order)
    except RecursionError:
        message = "it is nested too deep to be read"
    raise error(f"{where}: {message}")
