"""The adaptive attacker: a white-box camera attack that knows the `fuser` agent's network and the detector it must
evade. The attacks of `attacks/` are black boxes that import nothing of the project; this one imports what it sees
(the agent's and the detector's networks), which tests/test_layout.py states.
"""
