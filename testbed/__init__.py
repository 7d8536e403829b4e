"""The harness: contracts, simulation, criteria, scoring and the CLIs. Importing it registers the Gymnasium
environment `ad2testbed/TownDrive-v0` (testbed.env.TownDrive)."""

import testbed.cpu  # noqa: F401  (first: it pins the CPU code paths before numpy or torch load)

import gymnasium  # isort: skip

gymnasium.register(id="ad2testbed/TownDrive-v0", entry_point="testbed.env:TownDrive")
