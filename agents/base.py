"""The agent-side contracts, re-exported from the harness (`testbed.contracts`) so user code can keep
`from agents.base import Agent, Control, Observation`."""

from __future__ import annotations

from testbed.contracts import COMMANDS, Agent, Control, Observation, Route, WorldView

__all__ = ["Agent", "COMMANDS", "Control", "Observation", "Route", "WorldView"]
