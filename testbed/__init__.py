"""The entry points: route, sweep, bench, rerun, gallery, the run spec and the Gymnasium env. Importing it registers the Gymnasium
environment `ad2testbed/TownDrive-v0` (testbed.env.TownDrive) as soon as gymnasium is loaded; once the project is
installed, that happens at interpreter start without this import (testbed/startup.py)."""

import core.cpu  # noqa: F401  (first: it pins the CPU code paths before numpy or torch load)
from testbed.startup import register_env

register_env()
