"""PyBullet, imported without its build-time banner: it prints `pybullet build time: ...` on stderr at import,
which would stand before every one-line error of the command-line tools."""

from __future__ import annotations

import os
import sys


def _import_quietly():
    """Import pybullet with file descriptor 2 pointed at /dev/null for the duration (where stderr has one)."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # no real stderr (a captured stream): nothing to hide
        import pybullet

        return pybullet
    sys.stderr.flush()
    saved, devnull = os.dup(fd), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        import pybullet
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)
    return pybullet


pb = _import_quietly()
