"""Atomic writes: a file is written to a per-process temporary file beside it, then renamed
over the old one, so a reader (or a resume after a kill) sees the old or the new file, never
half of one (a safety rule of run folders, :mod:`rt.deep.runs`).
"""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path


def temporary_path(path: Path) -> Path:
    """A temporary file beside ``path``, private to this process (two writers never share
    one)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_bytes_atomic(path: Path, data: bytes | memoryview, *, fsync: bool = False) -> Path:
    """Write ``data`` to a per-process temporary file beside ``path``, then ``os.replace``.

    A reader (or a resume after a kill) sees the old or the new file, never half of one.
    A failed write (full disk, ``ulimit -f``) removes the temporary file and raises
    ``OSError`` naming ``path`` and the size; the old file is left as it was.
    """
    path = Path(path)
    tmp = temporary_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        reason = {errno.ENOSPC: "no space left on the device",
                  errno.EFBIG: "file size limit exceeded",
                  errno.EDQUOT: "disk quota exceeded"}.get(e.errno, e.strerror or str(e))
        raise OSError(e.errno, f"could not write {path} ({len(data) / 1e6:.1f} MB): {reason}; "
                      f"the previous {path.name} (if any) is unchanged") from None
    os.replace(tmp, path)
    return path


def write_text_atomic(path: Path, text: str) -> Path:
    """:func:`write_bytes_atomic` of UTF-8 text."""
    return write_bytes_atomic(path, text.encode())


def remove_stale_temporaries(run_dir: Path) -> None:
    """Delete the temporary files (``.<name>.<pid>.tmp``) a killed writer left in
    ``run_dir``; call it with the run's :class:`rt.deep.runs.RunLock` held (then no writer is
    active)."""
    for stale in Path(run_dir).glob(".*.tmp"):
        with contextlib.suppress(OSError):
            stale.unlink()
