"""Shared command-line plumbing: one-line errors with exit status 2, output-folder checks."""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path


class UsageError(Exception):
    """Bad input: reported as one line on stderr with exit status 2."""


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are a single line on stderr and exit status 2, and whose --help shows the defaults."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D102 - argparse hook
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)


def fail(prog: str, message: str) -> int:
    """Print one error line and return exit status 2."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def writable_dir(path: Path) -> Path:
    """Create `path` if needed and prove it is writable, else raise UsageError."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".probe")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise UsageError(f"output folder {str(path)!r} is not writable ({e.strerror or e})") from None
    return path
