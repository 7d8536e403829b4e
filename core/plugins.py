"""Loading plugins (agents, detectors) by a registered name, `path/to/file.py:Class` or `package.module:Class`,
as the Leaderboard loads a user's agent; every failure is one line naming the problem and the valid choices."""

from __future__ import annotations

import importlib
import importlib.util
import sys
import traceback
from pathlib import Path


class PluginLoadError(ValueError):
    """A plugin spec that cannot be loaded (one line); each plugin kind subclasses it."""


def load_plugin_class(spec: str, registered: dict[str, str], kind: str, *, error: type[PluginLoadError] = PluginLoadError) -> type:
    """The class named by `spec`: a key of `registered` (mapping names to `module:Class`) or a `...:Class` reference."""
    choices = f"valid: {', '.join(registered)}, path/to/file.py:ClassName or package.module:ClassName"
    target = registered.get(spec, spec)
    where, _, cls_name = target.rpartition(":")
    if not where or not cls_name:
        raise error(f"unknown {kind} {spec!r}; {choices}")
    try:
        if where.endswith(".py"):
            path = Path(where)
            if not path.is_file():
                raise error(f"{kind} file {where!r} not found; {choices}")
            mod_name = f"user_{kind}_{abs(hash(str(path.resolve())))}"
            loader_spec = importlib.util.spec_from_file_location(mod_name, path)
            module = importlib.util.module_from_spec(loader_spec)
            sys.modules[mod_name] = module
            loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except PluginLoadError:
        raise
    except ModuleNotFoundError as e:
        raise error(f"cannot import {where!r} ({e}); {choices}") from None
    except SyntaxError as e:
        at = f" at line {e.lineno}" if e.lineno else ""
        raise error(f"{kind} file {where!r} has a syntax error{at}: {e.msg}") from None
    except (Exception, SystemExit) as e:  # noqa: BLE001 - the user's module raised (or exited) while it was imported
        raise error(f"{kind} {where!r} failed to import: {type(e).__name__}: {e}{_where(e)}") from None
    cls = getattr(module, cls_name, None)
    if not isinstance(cls, type):
        raise error(f"{where!r} has no class {cls_name!r}; {choices}")
    return cls


def _where(e: BaseException) -> str:
    """' at FILE:LINE' of the innermost frame of an exception's traceback ('' without one)."""
    tb = traceback.extract_tb(e.__traceback__)
    return f" at {tb[-1].filename}:{tb[-1].lineno}" if tb else ""


def instantiate(cls: type, spec: str, kind: str, error: type[PluginLoadError] = PluginLoadError):
    """`cls()`; a fault of the plugin's own constructor (an exception or sys.exit) becomes one line naming it and where it was raised."""
    try:
        return cls()
    except PluginLoadError:
        raise
    except (Exception, SystemExit) as e:  # noqa: BLE001 - user code
        raise error(f"{kind} {spec!r} failed to start: {type(e).__name__}: {e}{_where(e)}") from None


def plugin_name(plugin, spec: str, default: str, *, kind: str, error: type[PluginLoadError] = PluginLoadError) -> str:
    """A plugin's `name` (its class name when it has none); one line if reading it raises or it is not a non-empty string."""
    try:
        name = getattr(plugin, "name", default)
    except (Exception, SystemExit) as e:  # noqa: BLE001 - a user's property
        raise error(f"{kind} {spec!r}: reading its name raised {type(e).__name__}: {e}{_where(e)}") from None
    if not isinstance(name, str) or not name.strip():
        raise error(f"{kind} {spec!r}: its name must be a non-empty string, got {name!r:.60}")
    return name
