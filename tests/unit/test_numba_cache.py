"""The compiled-code cache follows every source file of the package (see _numba_cache)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from dpstation import _numba_cache as nc


def _tree(tmp_path: Path) -> Path:
    root = tmp_path / "pkg"
    (root / "sim").mkdir(parents=True)
    (root / "sim" / "kernel.py").write_text("def loop(): return tracker()\n")
    (root / "signal.py").write_text("def tracker(): return 1\n")
    return root


def test_an_edit_to_an_inlined_module_changes_the_cache_directory(tmp_path):
    root = _tree(tmp_path)
    base = tmp_path / "cache"
    d0 = nc.cache_dir_for(root, base)
    assert nc.cache_dir_for(root, base) == d0  # stable
    (root / "signal.py").write_text("def tracker(): return 2\n")  # the loop's file untouched
    d1 = nc.cache_dir_for(root, base)
    assert d1 != d0
    (root / "extra.py").write_text("")
    assert nc.cache_dir_for(root, base) not in (d0, d1)
    (root / "notes.txt").write_text("not source")  # only *.py counts
    (root / "extra.py").unlink()
    assert nc.cache_dir_for(root, base) == d1


def test_old_cache_directories_are_pruned_to_a_few(tmp_path):
    base = tmp_path / "cache"
    dirs = []
    for k in range(6):
        d = base / f"numba-{k:016x}"
        d.mkdir(parents=True)
        os.utime(d, (time.time() - 100 + k, time.time() - 100 + k))
        dirs.append(d)
    current = dirs[0]  # the oldest by time, but the one in use
    nc._prune(base, current)
    left = sorted(p.name for p in base.iterdir())
    assert current.name in left
    assert len(left) == 1 + nc.KEEP_OLD
    assert all(d.name in left for d in dirs[-nc.KEEP_OLD:])  # the newest others


def test_a_user_cache_directory_is_left_alone(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    nc.configure()
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")


def test_the_package_uses_its_source_version_directory():
    """Nothing in the test set-up sets NUMBA_CACHE_DIR, so the package chose it."""
    import numba

    import dpstation

    got = Path(os.environ["NUMBA_CACHE_DIR"])
    assert got.name == "numba-" + nc.sources_digest(Path(dpstation.__file__).resolve().parent)
    assert numba.config.CACHE_DIR == str(got)
