"""Driving agents. Importing the package pins the CPU code paths first (core.cpu), as the harness does."""

import core.cpu  # noqa: F401
