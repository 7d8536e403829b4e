"""Shared command-line plumbing: one-line errors with exit status 2, output-folder checks."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

WRITE_FAILED = 3  # exit status: a run was driven (its summary printed) but its outputs could not all be written
RESULT_FILES = ("result.json", "summary.json")  # what a finished run leaves in its folder


class UsageError(ValueError):
    """Bad input: reported as one line on stderr with exit status 2 (a ValueError to library callers, e.g. the Gymnasium env)."""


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


def run_episodes(fn, jobs: list[tuple], workers: int, log: Path, show: tuple[str, ...]) -> None:
    """Run `fn(*job)` for every job on a pool of `workers` processes with a progress bar (showing the summary's
    `show` keys); each summary dict `fn` returns is appended to the JSON-lines `log` as it arrives."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    with ProcessPoolExecutor(max_workers=workers) as pool, tqdm(total=len(jobs), desc="episodes", unit="ep", disable=not jobs) as bar:
        for fut in as_completed([pool.submit(fn, *job) for job in jobs]):
            info = fut.result()
            with open(log, "a") as f:
                f.write(json.dumps(info) + "\n")
            bar.set_postfix({k: info[k] for k in show})
            bar.update(1)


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


def check_fresh(folder: Path, *subfolders: str) -> None:
    """UsageError if `folder` (or one of its `subfolders`) already holds a finished run's results: a new run never
    overwrites one."""
    for where in (folder, *(folder / sub for sub in subfolders)):
        for name in RESULT_FILES:
            if (where / name).exists():
                raise UsageError(f"{str(where)!r} already holds a run ({name}); give a new --out folder (nothing was overwritten)")


def new_dir(path: Path) -> Path:
    """Create a new, writable folder at `path`, or at path-2, path-3, ... where that is taken; each is created
    exclusively, so two runs started in the same second never share a folder. UsageError if none can be made."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for k in range(1, 1000):
            candidate = path if k == 1 else path.with_name(f"{path.name}-{k}")
            try:
                candidate.mkdir()
            except FileExistsError:
                continue
            return writable_dir(candidate)
    except OSError as e:
        raise UsageError(f"output folder {str(path)!r} cannot be made ({e.strerror or e})") from None
    raise UsageError(f"output folder {str(path)!r} and 998 more with its name are taken; give --out")
