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


def load_plugin_class(spec: str, registered: dict[str, str], kind: str, error: type[PluginLoadError] = PluginLoadError) -> type:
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
    except ModuleNotFoundError as e:
        raise error(f"cannot import {where!r} ({e}); {choices}") from None
    except SyntaxError as e:
        raise error(f"{kind} file {where!r} has a syntax error at line {e.lineno}: {e.msg}") from None
    cls = getattr(module, cls_name, None)
    if not isinstance(cls, type):
        raise error(f"{where!r} has no class {cls_name!r}; {choices}")
    return cls


def instantiate(cls: type, spec: str, kind: str, error: type[PluginLoadError] = PluginLoadError):
    """`cls()`; a fault of the plugin's own constructor becomes one line naming it and where it was raised."""
    try:
        return cls()
    except PluginLoadError:
        raise
    except Exception as e:  # noqa: BLE001 - user code
        tb = traceback.extract_tb(e.__traceback__)
        where = f" at {tb[-1].filename}:{tb[-1].lineno}" if tb else ""
        raise error(f"{kind} {spec!r} failed to start: {type(e).__name__}: {e}{where}") from None
