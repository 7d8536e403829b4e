"""Driving agents. Importing the package pins the CPU code paths first (testbed.cpu), as the harness does."""

import testbed.cpu  # noqa: F401
