"""A user agent for tests: full throttle, no steering (loaded with --agent tests/agents/straight.py:Straight)."""

from agents.base import Control


class Straight:
    name = "straight"

    def reset(self, route, rng) -> None:
        pass

    def act(self, obs) -> Control:
        return Control(steer=0.0, throttle=1.0, brake=0.0)
