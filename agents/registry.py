"""Agent registry and loader: registered names, `path/to/file.py:Class` or `package.module:Class`."""

from __future__ import annotations

from core.plugins import PluginLoadError, instantiate, load_plugin_class, plugin_name

REGISTERED = {
    "expert": "agents.expert:Expert",
    "fuser": "agents.fuser.agent:Fuser",
    "safety": "agents.safety.agent:Safety",
    "lidar": "agents.lidar:LidarDriver",
}


class AgentLoadError(PluginLoadError):
    """Raised with a one-line message when an agent spec cannot be loaded; agents raise it (or a subclass,
    such as the learned agents' WeightsError) from their constructor when their files are missing or bad."""


def load_agent(spec: str):
    """Instantiate the agent named by `spec` (a registered name or a `...:ClassName` reference)."""
    cls = load_plugin_class(spec, REGISTERED, "agent", error=AgentLoadError)
    agent = instantiate(cls, spec, "agent", AgentLoadError)
    for attr in ("reset", "act"):
        if not callable(getattr(agent, attr, None)):
            raise AgentLoadError(f"{spec!r} is not an Agent: it has no {attr}() method")
    name = plugin_name(agent, spec, cls.__name__, kind="agent", error=AgentLoadError)
    try:
        agent.name = name  # read once: the harness names runs and folders by it
    except AttributeError:  # a read-only property that gave a valid name
        pass
    return agent
