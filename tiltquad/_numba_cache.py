"""Numba's on-disk cache of the package's kernels (``cache=True``), kept in step with their
sources.

Numba keys a cached kernel on the modification time of its own source file only, and a cached
kernel holds the compiled code of every kernel it calls: `tiltquad._flight.fly_chunk` calls
nearly all of them, across five modules. Change a callee's module and the callers' caches
would keep running its old code. So at import (`refresh`, from ``tiltquad/__init__.py``) the
package hashes the sources of all its kernel modules together; when the hash differs from the
one stored beside the caches, it deletes the package's cached kernels, which numba then
compiles again on first use. An installed (non-editable) package never changes its sources,
so this only ever acts in a working tree.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

#: The modules that hold numba kernels, relative to the package directory.
KERNEL_MODULES = ("_kernels.py", "_plant_kernels.py", "_record.py", "_flight.py",
                  "control/_fused.py")
STAMP = "numba-kernel-sources.sha256"


def sources_digest(root: Path) -> str:
    """SHA-256 over the names and contents of the kernel modules under ``root``."""
    h = hashlib.sha256()
    for name in KERNEL_MODULES:
        h.update(name.encode())
        try:
            h.update((root / name).read_bytes())
        except OSError:
            h.update(b"<missing>")
    return h.hexdigest()


def refresh(root: Path | None = None) -> bool:
    """Delete the cached kernels (``*.nbi``, ``*.nbc`` in the package's ``__pycache__``
    folders) if the kernel sources changed since the stamp was written, and write the new
    stamp; returns whether it deleted. Never raises for a read-only or missing folder (numba
    then caches elsewhere or not at all)."""
    root = Path(__file__).parent if root is None else root
    digest = sources_digest(root)
    stamp = root / "__pycache__" / STAMP
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    folders = {(root / name).parent / "__pycache__" for name in KERNEL_MODULES}
    try:
        for folder in folders:
            for path in [*folder.glob("*.nbi"), *folder.glob("*.nbc")]:
                path.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_name(f"{STAMP}.{os.getpid()}")
        tmp.write_text(digest)
        os.replace(tmp, stamp)
    except OSError:
        return False
    return True
