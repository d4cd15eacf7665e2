"""Preprocessing cache entries are verified on load: a truncated, empty, bit-flipped, altered or unchecked
entry is reported, removed and recomputed; SMEM_CACHE_MAX evicts the least recently used; smem cache list|clear."""
import json
import os
import time

import numpy as np
import pytest

from smem_core.cli import main
from smem_core.simulation import preprocess

DEFAULT_GRID = [4, 4]


def scene(grid=DEFAULT_GRID):
    return {
        "geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.1], "degree": 2},
        "quadrature": {"type": "raycast", "grid": grid, "points_per_interval": 4},
        "materials": [{"type": "linear", "youngs_modulus": 1e5}],
    }


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("SMEM_CACHE_MAX", raising=False)


def _entry(tmp_path):
    files = sorted((tmp_path / "cache" / "preprocess").glob("*.npz"))
    assert len(files) == 1, files
    return files[0]


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _empty(p):
    p.write_bytes(b"")


def _flip(p):
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x10
    p.write_bytes(bytes(data))


def _alter(p):
    # a well-formed file whose arrays were changed: only a checksum can tell
    with np.load(p, allow_pickle=False) as d:
        arrays = {k: d[k] for k in d.files}
    arrays["volumes"] = arrays["volumes"] * 2.0
    with open(p, "wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize("damage", [_truncate, _empty, _flip, _alter], ids=["truncated", "empty", "bit-flip", "altered"])
def test_a_damaged_entry_is_reported_removed_and_recomputed(tmp_path, damage):
    fresh = preprocess(scene(), cache=False).disc
    first = preprocess(scene())
    assert not first.cached
    path = _entry(tmp_path)
    damage(path)
    logs = []
    again = preprocess(scene(), log=logs.append)
    assert not again.cached  # not used: recomputed
    assert any(m.startswith("warning: preprocessing: cache entry") and "removed, recomputed" in m for m in logs), logs
    np.testing.assert_array_equal(again.disc.volumes, fresh.volumes)
    third = preprocess(scene())  # the recomputed entry replaced the damaged one and is valid
    assert third.cached and np.array_equal(third.disc.volumes, fresh.volumes)


def test_an_entry_without_its_checksum_is_not_trusted(tmp_path):
    preprocess(scene())
    path = _entry(tmp_path)
    path.with_suffix(".json").unlink()
    with pytest.warns(UserWarning, match="has no checksum file"):
        assert not preprocess(scene()).cached


def test_the_size_limit_evicts_the_least_recently_used_entry(tmp_path, monkeypatch):
    preprocess(scene([3, 3]))
    size = sum(p.stat().st_size for p in (tmp_path / "cache" / "preprocess").iterdir())
    # room for two entries of about this size
    monkeypatch.setenv("SMEM_CACHE_MAX", str(int(2.6 * size)))
    time.sleep(0.02)
    preprocess(scene([4, 3]))
    time.sleep(0.02)
    assert preprocess(scene([3, 3])).cached  # used again: now the most recent
    time.sleep(0.02)
    pre = preprocess(scene([3, 4]))  # a third entry: [4, 3], the least recently used, goes
    assert "evicted" in pre.note
    assert preprocess(scene([3, 3])).cached and preprocess(scene([3, 4])).cached
    assert not preprocess(scene([4, 3])).cached
    monkeypatch.setenv("SMEM_CACHE_MAX", "0")  # keep nothing
    assert not preprocess(scene([5, 5])).cached and not preprocess(scene([5, 5])).cached


def test_smem_cache_list_and_clear(tmp_path, capsys, monkeypatch):
    preprocess(scene([3, 3]))
    preprocess(scene([4, 4]))
    assert main(["cache", "list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert len(listed["entries"]) == 2 and listed["max_bytes"] == 4 * 1024 ** 3
    assert listed["bytes"] == sum(p.stat().st_size for p in (tmp_path / "cache" / "preprocess").iterdir())
    assert main(["cache", "clear"]) == 0
    assert "removed 2 entries" in capsys.readouterr().out
    assert not os.listdir(tmp_path / "cache" / "preprocess")
    monkeypatch.setenv("SMEM_CACHE_MAX", "lots")
    assert main(["cache", "list"]) == 2
    assert "SMEM_CACHE_MAX='lots'" in capsys.readouterr().err
