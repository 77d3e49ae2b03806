"""Numba's on-disk cache of the package's kernels (``cache=True``), kept in step with their
sources.

Numba keys a cached kernel on the modification time of its own source file only, and a cached
kernel holds the compiled code of every kernel it calls, and the module-level constants it
reads: the flight loop `tiltquad.sim.loop.fly` calls nearly all of them, across many modules
(directly, or through the compile-time dispatch of ``numba.extending.overload``). Change a
callee's module and the callers' caches would keep running its old code. So at import
(`refresh`, from ``tiltquad/__init__.py``) the package hashes, for each kernel module, the
sources of the modules it uses (their kernels, or constants it reads). When that hash differs
from the one stored beside the caches, it deletes that module's cached kernels, which numba
then compiles again on first use: a change to `tiltquad._kernels` recompiles the kernels of
every module that calls it, a change to `tiltquad.sim.loop` only its own (numba sees that
one itself). The cache folders are the ones numba itself picks for each source file
(``NUMBA_CACHE_DIR``, else the ``__pycache__`` beside it, else a per-user folder).

An installed (non-editable) package never changes its sources, so this only ever acts in a
working tree. A Python process that was already running when a kernel source changed may still
save kernels built from the old code: restart it after editing kernels.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

#: The modules that hold numba kernels, relative to the package directory, each with the
#: modules whose kernels, overloads or constants its kernels use, directly or not (numba
#: checks a module's own source).
_FRAMES = ("frames.py",)
_CONTROL = ("_kernels.py", "frames.py", "rbf.py", "estimation.py", "control/common.py",
            "control/_fused.py", "control/kernels.py", "_native.py")
_PLANTS = ("frames.py", "_native.py", "plants/kernels.py")
KERNEL_MODULES = {
    "_kernels.py": (),
    "_native.py": (),
    "frames.py": (),
    "rbf.py": ("_kernels.py",),
    "estimation.py": ("_kernels.py",),
    "allocation/pinv.py": (),
    "control/_fused.py": _CONTROL,
    "plants/kernels.py": _PLANTS,
    "sim/actuation.py": _CONTROL + _PLANTS + ("allocation/pinv.py", "sim/actuation.py"),
    "resilience/detector.py": ("frames.py", "resilience/settings.py"),
    "resilience/governor.py": ("_native.py", "resilience/settings.py"),
    "sim/loop.py": _CONTROL + _PLANTS + ("allocation/pinv.py", "sim/actuation.py",
                                         "resilience/detector.py", "resilience/governor.py",
                                         "resilience/settings.py", "sim/loop.py"),
}
#: Modules whose constants the kernels read (frozen into the compiled code).
CONSTANT_MODULES = ("control/common.py",)
STAMP = "numba-kernel-sources.sha256"


def sources_digest(root: Path, names: tuple[str, ...] | None = None) -> str:
    """SHA-256 over the names and contents of the modules ``names`` under ``root`` (default:
    every kernel and constant module)."""
    names = tuple(KERNEL_MODULES) + CONSTANT_MODULES if names is None else names
    h = hashlib.sha256()
    for name in names:
        h.update(name.encode())
        try:
            h.update((root / name).read_bytes())
        except OSError:
            h.update(b"<missing>")
    return h.hexdigest()


def _probe() -> None:
    """A stand-in function for numba's cache locators (they only read its line number)."""


def cache_folders(root: Path) -> dict[Path, list[tuple[str, str]]]:
    """The folder numba caches each kernel module's kernels in, as numba's own locators pick
    it, mapped to the modules cached there (name, file stem); the ``__pycache__`` beside the
    sources if numba's locators cannot be asked."""
    folders: dict[Path, list[tuple[str, str]]] = {}
    for name in KERNEL_MODULES:
        source = root / name
        folder = source.parent / "__pycache__"
        try:
            from numba.core import caching

            for locator in caching.CacheImpl._locator_classes:
                found = locator.from_function(_probe, str(source))
                if found is not None:
                    folder = Path(found.get_cache_path())
                    break
        except Exception:  # a numba without these internals: the in-tree folder
            pass
        folders.setdefault(folder, []).append((name, source.stem))
    return folders


def refresh(root: Path | None = None) -> bool:
    """Delete a kernel module's cached kernels (``<module>.*.nbi`` and ``.nbc`` in its folder
    of `cache_folders`) when a module it uses changed since its stamp was written, and stamp
    it again; returns whether it deleted any. The stamps (one line per module: name and the
    digest of what it uses) are in the folder's `STAMP` file. Never raises for a read-only or
    missing folder or an unreadable stamp (numba then caches elsewhere or not at all)."""
    root = Path(__file__).parent if root is None else root
    deleted = False
    for folder, stems in cache_folders(root).items():
        stamp = folder / STAMP
        try:
            old = dict(line.split(" ", 1) for line in
                       stamp.read_text(encoding="ascii").splitlines() if " " in line)
        except (OSError, ValueError):  # missing, unreadable or not text: refresh all
            old = {}
        new = {}
        try:
            for name, stem in stems:
                uses = KERNEL_MODULES[name]
                if not uses:  # numba's own check of the module's file is enough
                    continue
                new[name] = sources_digest(root, uses)
                if old.get(name) == new[name]:
                    continue
                for path in [*folder.glob(f"{stem}.*.nbi"), *folder.glob(f"{stem}.*.nbc")]:
                    path.unlink(missing_ok=True)
                    deleted = True
            if new != old:
                folder.mkdir(parents=True, exist_ok=True)
                tmp = stamp.with_name(f"{STAMP}.{os.getpid()}")
                tmp.write_text("".join(f"{k} {v}\n" for k, v in sorted(new.items())),
                               encoding="ascii")
                os.replace(tmp, stamp)
        except OSError:
            continue
    return deleted
