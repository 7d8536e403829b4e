"""`safety` on the true object map: the network drives as shipped, but its safety controller acts on the density
label (`agents.collect.density_grid` of the world, what the head is trained to predict) instead of the head's map.

It measures the ceiling of InterFuser's safety rule: what a perfect density head would still run into. A research
probe, privileged like the expert, not an agent to compare with the others:
`python -m testbed.sweep --preset clean --agents agents.safety.oracle:SafetyOracle --routes ... --seeds 0,1,2`."""

from __future__ import annotations

import numpy as np

from agents.collect import density_grid
from agents.safety.agent import Safety
from sim.contracts import Control, Observation, WorldView


class SafetyOracle(Safety):
    """`safety` with its safety controller reading the true object map (a privileged research probe)."""

    name = "safety_oracle"
    privileged = True

    def predict(self, obs: Observation) -> dict[str, np.ndarray]:
        """The network's outputs with the density map replaced by the world's label: its occupancy 0 / 1 reads as a
        logit that the controller's sigmoid(x) > 0.5 takes for free / occupied, as it would sure logits."""
        out = super().predict(obs)
        out["density"] = density_grid(self.world).astype(np.float32)
        return out

    def act(self, obs: Observation, world: WorldView | None = None) -> Control:
        """safety's control for this frame, its safety rule fed the true objects of `world`."""
        self.world = world
        return super().act(obs)
