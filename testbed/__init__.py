"""The harness: contracts, simulation, criteria, scoring and the CLIs. Importing it registers the Gymnasium
environment `ad2testbed/TownDrive-v0` (testbed.env.TownDrive)."""
import gymnasium

gymnasium.register(id="ad2testbed/TownDrive-v0", entry_point="testbed.env:TownDrive")
