"""Atomic file writes: a stored model, dataset or recording index is never half-written or overwritten."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

# Read once at import: os.umask can only be read by setting it, which is not safe once threads run.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def write_atomic(path: Path, write: Callable[[Path], None], *, overwrite: bool = False) -> Path:
    """Write `path` through a temporary file in the same folder, then rename it into place.

    `write` receives the temporary path and fills it. With `overwrite=False` an existing file is never replaced
    (`FileExistsError`): the rename is done with `os.link`, which fails if the target exists, so two writers
    cannot race past the check either.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; a stored file gets the usual permissions
    try:
        write(tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # raises FileExistsError rather than replace
            tmp.unlink()
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_bytes_atomic(path: Path, data: bytes, *, overwrite: bool = False) -> Path:
    """Atomically store `data` at `path`."""
    return write_atomic(path, lambda tmp: tmp.write_bytes(data), overwrite=overwrite)
