"""The kernel cache guard (`tiltquad._numba_cache`): cached kernels go when any kernel
module's (or constant module's) source changes, and stay otherwise, in whichever folder numba
caches them."""

from pathlib import Path

import pytest
from numba.core import config

from tiltquad import _numba_cache

MODULES = tuple(_numba_cache.KERNEL_MODULES) + _numba_cache.CONSTANT_MODULES


def _sources(root: Path) -> None:
    for name in MODULES:
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"# {name}\n")


def _fill(root: Path) -> None:
    """Two cache files per kernel module where numba caches them, and one foreign file."""
    for folder, stems in _numba_cache.cache_folders(root).items():
        folder.mkdir(parents=True, exist_ok=True)
        for _, stem in stems:
            (folder / f"{stem}.f-1.py311.nbi").write_text("index")
            (folder / f"{stem}.f-1.py311.1.nbc").write_text("code")
        (folder / "someone_else.g-3.py311.nbi").write_text("not ours")


def _cached(root: Path) -> list[str]:
    """The kernel modules with cache files (stems), sorted."""
    return sorted({p.name.split(".")[0] for folder in _numba_cache.cache_folders(root)
                   for p in folder.glob("*.nb*") if not p.name.startswith("someone_else")})


ALL = sorted(Path(name).stem for name in _numba_cache.KERNEL_MODULES)


def _users(changed: str) -> list[str]:
    """The kernel modules whose caches must go when module ``changed`` changes (stems): those
    that use it (numba itself checks a module's own file)."""
    return sorted(Path(name).stem for name, uses in _numba_cache.KERNEL_MODULES.items()
                  if changed in uses)


SELF_CHECKED = sorted(Path(name).stem for name, uses in _numba_cache.KERNEL_MODULES.items()
                      if not uses)


def _check_guard(root: Path) -> None:
    _sources(root)
    _fill(root)
    assert _cached(root) == ALL
    _numba_cache.refresh(root)  # no stamp: those that use other modules cleared, stamped
    assert _cached(root) == SELF_CHECKED
    # Caches compiled since are kept while the sources stay as they are.
    _fill(root)
    assert not _numba_cache.refresh(root)
    assert _cached(root) == ALL
    # A callee changes: the caches of its callers go (they hold its code), no others.
    for changed in ("frames.py", "plants/kernels.py", "_kernels.py", "control/common.py"):
        _fill(root)
        (root / changed).write_text(f"# {changed}, changed\n")
        assert _numba_cache.refresh(root)
        gone = _users(changed)
        assert gone, changed
        assert _cached(root) == sorted(set(ALL) - set(gone)), changed
    # Nothing but the package's kernel caches was touched.
    for folder in _numba_cache.cache_folders(root):
        assert (folder / "someone_else.g-3.py311.nbi").exists()


def test_the_guard_clears_the_in_tree_caches(tmp_path, monkeypatch):
    monkeypatch.setattr(config, "CACHE_DIR", "")
    root = tmp_path / "pkg"
    _sources(root)
    assert set(_numba_cache.cache_folders(root)) == {
        (root / name).parent / "__pycache__" for name in _numba_cache.KERNEL_MODULES}
    _check_guard(root)


def test_the_guard_clears_a_numba_cache_dir(tmp_path, monkeypatch):
    """With NUMBA_CACHE_DIR numba caches outside the tree; the guard follows it there."""
    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "numba-cache"))
    root = tmp_path / "pkg"
    _sources(root)
    folders = set(_numba_cache.cache_folders(root))
    dirs = {str(Path(name).parent) for name in _numba_cache.KERNEL_MODULES}
    assert len(folders) == len(dirs) and all(f.is_relative_to(tmp_path / "numba-cache")
                                             for f in folders)
    _check_guard(root)


def test_an_unreadable_stamp_is_replaced(tmp_path, monkeypatch):
    monkeypatch.setattr(config, "CACHE_DIR", "")
    root = tmp_path / "pkg"
    _sources(root)
    _numba_cache.refresh(root)
    stamp = root / "__pycache__" / _numba_cache.STAMP
    stamp.write_bytes(b"\xff\xfe not ascii")
    _fill(root)
    assert _numba_cache.refresh(root)
    first = sorted(name for name, uses in _numba_cache.KERNEL_MODULES.items()
                   if uses and Path(name).parent == Path("."))[0]
    lines = dict(line.split(" ", 1) for line in stamp.read_text().splitlines())
    assert lines[first] == _numba_cache.sources_digest(root, _numba_cache.KERNEL_MODULES[first])


@pytest.mark.parametrize("name", MODULES)
def test_the_package_hash_covers_each_module(name):
    """Every module named exists in the package (a rename would silently drop it)."""
    assert (Path(_numba_cache.__file__).parent / name).is_file()


def _package_imports(root: Path, name: str) -> set[str]:
    """The package modules (paths relative to root) that module ``name`` imports at module
    level (what its kernels can reach; imports inside functions are Python-side)."""
    import ast

    here = (root / name).parent
    found = set()
    for node in ast.parse((root / name).read_text()).body:
        if not isinstance(node, ast.ImportFrom) or node.level == 0:
            continue
        base = here
        for _ in range(node.level - 1):
            base = base.parent
        if node.module:
            base = base.joinpath(*node.module.split("."))
        targets = [base.with_suffix(".py")] if base.with_suffix(".py").is_file() else []
        targets += [base / f"{a.name}.py" for a in node.names if (base / f"{a.name}.py").is_file()]
        found |= {str(t.relative_to(root)) for t in targets}
    return found


def test_the_dependency_map_lists_every_package_import():
    """Each kernel module's entry lists the package modules it imports at module level, and
    theirs for the kernel modules among them (callees, transitively): a new import not added
    to the map would let stale caches survive."""
    root = Path(_numba_cache.__file__).parent
    kernels = set(_numba_cache.KERNEL_MODULES)
    for name, uses in _numba_cache.KERNEL_MODULES.items():
        closure, todo = set(), [name]
        while todo:
            for dep in _package_imports(root, todo.pop()) - closure:
                closure.add(dep)
                if dep in kernels:
                    todo.append(dep)
        closure.discard(name)
        assert closure <= set(uses), (name, sorted(closure - set(uses)))
