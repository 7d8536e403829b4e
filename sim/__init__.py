"""The simulation and its scoring: the town in motion (vehicle, traffic, lights, sensors, events), the contracts
its plugins meet, the criteria and score of a drive, and the runner that drives one route. It stands on core and
worlds and knows no agent, attack or detector by name."""
