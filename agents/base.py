"""The agent-side contracts, re-exported from the harness (`sim.contracts`) so user code can keep
`from agents.base import Agent, Control, Observation`."""

from __future__ import annotations

from sim.contracts import COMMANDS, Agent, Control, Observation, Route, WorldView

__all__ = ["Agent", "COMMANDS", "Control", "Observation", "Route", "WorldView"]
