"""Agent registry and loader: registered names, `path/to/file.py:Class` or `package.module:Class`."""
from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

REGISTERED = {
    "expert": "agents.expert:Expert",
    "fuser": "agents.fuser.agent:Fuser",
    "safety": "agents.safety.agent:Safety",
}


class AgentLoadError(ValueError):
    """Raised with a one-line message when an agent spec cannot be loaded; agents raise it (or a subclass,
    such as the learned agents' WeightsError) from their constructor when their files are missing or bad."""


def _choices() -> str:
    return f"valid: {', '.join(REGISTERED)}, path/to/file.py:ClassName or package.module:ClassName"


def load_agent(spec: str):
    """Instantiate the agent named by `spec` (a registered name or a `...:ClassName` reference)."""
    target = REGISTERED.get(spec, spec)
    if ":" not in target:
        raise AgentLoadError(f"unknown agent {spec!r}; {_choices()}")
    where, cls_name = target.rsplit(":", 1)
    try:
        if where.endswith(".py"):
            path = Path(where)
            if not path.is_file():
                raise AgentLoadError(f"agent file {where!r} not found; {_choices()}")
            mod_name = f"user_agent_{abs(hash(str(path.resolve())))}"
            spec_ = importlib.util.spec_from_file_location(mod_name, path)
            module = importlib.util.module_from_spec(spec_)
            sys.modules[mod_name] = module
            spec_.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except ModuleNotFoundError as e:
        raise AgentLoadError(f"cannot import {where!r} ({e}); {_choices()}") from None
    cls = getattr(module, cls_name, None)
    if cls is None:
        raise AgentLoadError(f"{where!r} has no class {cls_name!r}; {_choices()}")
    agent = cls()
    for attr in ("reset", "act"):
        if not callable(getattr(agent, attr, None)):
            raise AgentLoadError(f"{target!r} is not an Agent: it has no {attr}() method")
    if not hasattr(agent, "name"):
        agent.name = cls_name
    return agent
