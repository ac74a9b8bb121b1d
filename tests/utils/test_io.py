"""pwkit.utils: atomic writes and the cache folder."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from pwkit.utils import (
    atomic_path,
    atomic_write,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    cache_dir,
)


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path):
    p = tmp_path / "sub" / "a.bin"
    atomic_write_bytes(p, b"one")
    atomic_write_bytes(p, b"two")
    assert p.read_bytes() == b"two"
    assert sorted(x.name for x in p.parent.iterdir()) == ["a.bin"]
    atomic_write_text(tmp_path / "t.txt", "hé\n")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "hé\n"
    atomic_write_json(tmp_path / "j.json", {"b": 1, "a": [1, 2]}, sort_keys=True)
    assert (tmp_path / "j.json").read_text() == json.dumps({"b": 1, "a": [1, 2]}, indent=2, sort_keys=True) + "\n"


def test_atomic_write_failure_keeps_old_content(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(p, "w") as f:
        f.write("half")
        raise RuntimeError("crash")
    assert p.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["a.txt"]
    with pytest.raises(ValueError, match="mode 'a'"), atomic_write(p, "a"):  # type: ignore[arg-type]
        pass


def test_atomic_path_keep_suffix_for_numpy(tmp_path):
    p = tmp_path / "x.npz"
    with atomic_path(p, keep_suffix=True) as tmp:
        assert tmp.suffix == ".npz" and tmp.parent == tmp_path and tmp.name.startswith(".x.npz.")
        np.savez(tmp, a=np.arange(3))
    assert np.load(p)["a"].tolist() == [0, 1, 2]
    assert [x.name for x in tmp_path.iterdir()] == ["x.npz"]
    mask = os.umask(0)
    os.umask(mask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~mask


def test_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("PWKIT_CACHE", str(tmp_path))
    assert cache_dir("sim", "meshes") == tmp_path / "sim" / "meshes"
    monkeypatch.delenv("PWKIT_CACHE")
    assert str(cache_dir()) == os.path.join(os.path.expanduser("~"), ".cache", "pwkit")
