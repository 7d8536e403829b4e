"""The detector gate in one place: its alarm rule (rule), the fallback that stops in lane (fallback), where a stop must
not come to rest (stop_zones), and the gate itself (gate.GatedAgent), an Agent the runner reads through
sim.contracts.Gate."""
