"""Atomic output files: write to a temporary file in the target's folder, flush it to disk, then
rename it onto the target, so an interrupted or failed run never leaves a half-written file in
place of an existing one (the old file stays until the new one is complete). Every file the
package writes (metrics JSON, figures, .rrd logs) goes through `atomic_path`.

Also the checks the command line makes before any work starts: `check_writable` (a file can be
created in the output's folder) and `check_folder` (an output folder exists or can be made)."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def _can_create_in(folder: Path) -> bool:
    """Whether a file can be created in ``folder``: tried, with a temporary file deleted at
    once (``os.access`` says yes to root on a read-only file system or under /sys)."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        fd, probe = tempfile.mkstemp(prefix=".tiltquad-probe.", dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


def check_writable(path: str | os.PathLike[str], what: str) -> Path:
    """Raise ValueError naming ``what`` unless ``path``'s folder exists and a file can be
    created in it and ``path`` is not a folder. Returns the path. Called before any work
    starts."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise ValueError(f"{what} {str(p)!r} is a folder, not a file")
    if not folder.is_dir():
        if folder.exists() or any(a.exists() and not a.is_dir() for a in folder.parents):
            raise ValueError(f"{what} {str(p)!r}: {str(folder)!r} is not a folder")
        raise ValueError(f"{what} {str(p)!r}: folder {str(folder)!r} does not exist")
    if not _can_create_in(folder):
        raise ValueError(f"{what} {str(p)!r}: folder {str(folder)!r} is not writable")
    return p


def check_folder(path: str | os.PathLike[str], what: str) -> Path:
    """Raise ValueError naming ``what`` unless ``path`` is a folder or can be created (its
    nearest existing ancestor is a writable folder). Creates nothing. Returns the path."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{what} {str(p)!r} is a file, not a folder")
    ancestor = p
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ValueError(f"{what} {str(p)!r}: {str(ancestor)!r} is not a folder")
    if not _can_create_in(ancestor):
        raise ValueError(f"{what} {str(p)!r}: folder {str(ancestor)!r} is not writable")
    return p


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``, on error
    delete it and leave ``path`` as it was."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=suffix or p.suffix,
                               dir=p.parent if str(p.parent) else ".")
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        os.chmod(tmp, p.stat().st_mode & 0o777 if p.exists() else 0o666 & ~_umask())
        _fsync(tmp)  # the data on disk before the rename: a crash leaves old or new, whole
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _fsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2) + "\n")


def save_with(path: str | os.PathLike[str], writer: Callable[[Path], None]) -> None:
    """Call ``writer(tmp_path)`` and move the result onto ``path`` atomically."""
    with atomic_path(path) as tmp:
        writer(tmp)
