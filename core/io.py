"""Atomic file writes, used by every package: write to a temporary file in the same folder, then rename,
so a reader (or a resumed job) sees either the old file or the whole new one, never half of it."""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_path(path, suffix: str = ".tmp") -> Iterator[str]:
    """Yield a temporary path beside `path` to write to; on success it replaces `path`, on error it is removed.

    `suffix` is the temporary file's ending, for writers that choose the format by name (".png", ".npz")."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp (or a writer that replaces the file) makes 0600; finished files get the usual mode
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path, text: str) -> None:
    """Write text atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def atomic_write_json(path, data) -> None:
    """JSON with an indented layout, written atomically."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


_LEAF = re.compile(r"([{\[])\n\s+([^{}\[\]]*?)\n\s*([}\]])")  # an object or list that holds no other


def leaves_on_one_line(data) -> str:
    """Indented JSON with each innermost object or list on one line: a long run's per-frame lists (its alarms)
    read a line an entry, in about 70 % of the bytes of a fully indented layout. The same data when parsed."""
    return _LEAF.sub(lambda m: m[1] + re.sub(r"\n\s+", " ", m[2]) + m[3], json.dumps(data, indent=2)) + "\n"


def atomic_savefig(fig, path, **kwargs) -> None:
    """Save a matplotlib figure as PNG atomically."""
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, format="png", **kwargs)


def atomic_save_npz(path, **arrays) -> None:
    """Compressed numpy archive, written atomically."""
    import numpy as np

    with atomic_path(path, ".npz") as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)


def file_sha256(path: Path | str) -> str:
    """sha256 of a file's bytes, hex, read in blocks (weights and textures are megabytes)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
