"""The kernel cache guard (`tiltquad._numba_cache`): cached kernels go when any kernel
module's source changes, and stay otherwise."""

from tiltquad import _numba_cache


def _tree(tmp_path):
    for name in _numba_cache.KERNEL_MODULES:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"# {name}\n")
        cache = path.parent / "__pycache__"
        cache.mkdir(exist_ok=True)
        stem = path.stem
        (cache / f"{stem}.f-1.py311.nbi").write_text("index")
        (cache / f"{stem}.f-1.py311.1.nbc").write_text("code")
        (cache / f"{stem}.cpython-311.pyc").write_text("bytecode")
    return tmp_path


def _cached(root):
    return sorted(p.name for p in root.rglob("*") if p.suffix in (".nbi", ".nbc"))


def test_a_changed_kernel_source_clears_every_cached_kernel(tmp_path):
    root = _tree(tmp_path)
    assert _numba_cache.refresh(root)  # no stamp yet: cleared, stamp written
    assert _cached(root) == []
    assert (root / "__pycache__" / _numba_cache.STAMP).read_text() == (
        _numba_cache.sources_digest(root))
    # Caches compiled since are kept while the sources stay as they are.
    root = _tree(tmp_path)
    before = _cached(root)
    assert len(before) == 2 * len(_numba_cache.KERNEL_MODULES)
    assert not _numba_cache.refresh(root)
    assert _cached(root) == before
    # One callee changes: the caches of all modules go (callers hold the callee's code).
    (root / "_record.py").write_text("# _record.py, changed\n")
    assert _numba_cache.refresh(root)
    assert _cached(root) == []
    assert len(list(root.rglob("*.pyc"))) == len(_numba_cache.KERNEL_MODULES)
