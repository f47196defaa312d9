"""The face maps' disk cache keeps to its size limit (shading.map_cache.prune), least recently
used out first, and ``facerender cache`` lists, prunes and clears it.

Entries are real: the ICT face's texture set built at 64² (``min_resolution=64`` lets the
cache take maps that small), each seed another entry; the cache's root is a temporary folder
(``$FACERENDER_CACHE_DIR``)."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from shading import map_cache

TONE = (0.45, 0.3, 0.25)


@pytest.fixture(scope="module")
def head(ict_asset):
    from rig.rig import Rig

    return Rig.from_usd(str(ict_asset)).meshes[0]


@pytest.fixture(scope="module")
def layout(head):
    from shading.uv_layout import UVLayout

    return UVLayout.build(head, 64, faces="M_Face")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FACERENDER_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("FACERENDER_CACHE_MAX_GB", raising=False)
    return tmp_path


def _build(head, layout, seed):
    return map_cache.cached_face_maps(head, layout, seed, TONE, min_resolution=64)


def _age(entry, seconds):
    """Make an entry look last used ``seconds`` ago."""
    t = time.time() - seconds
    os.utime(entry.path / "meta.json", (t, t))


def test_the_least_recently_used_entries_go_first(head, layout, cache, monkeypatch):
    for seed in (1, 2, 3):
        _build(head, layout, seed)
    found = map_cache.entries()
    assert len(found) == 3
    size = max(e.size for e in found)
    by_seed = {json.loads((e.path / "meta.json").read_text())["seed"]: e for e in found}
    _age(by_seed[1], 300)
    _age(by_seed[2], 200)
    _age(by_seed[3], 100)
    _build(head, layout, 1)  # read again: now the most recently used
    assert [e.path for e in map_cache.entries()][-1] == by_seed[1].path
    # room for two and a half entries: the fourth entry's write removes the two least recently used
    monkeypatch.setenv("FACERENDER_CACHE_MAX_GB", str(2.5 * size / 1e9))
    fourth = _build(head, layout, 4)
    left = {json.loads((e.path / "meta.json").read_text())["seed"] for e in map_cache.entries()}
    assert left == {1, 4}
    np.testing.assert_array_equal(_build(head, layout, 4).albedo, fourth.albedo)  # still readable
    assert not list(cache.glob("*.tmp"))


def test_the_entry_just_written_stays_even_over_the_limit(head, layout, cache, monkeypatch):
    monkeypatch.setenv("FACERENDER_CACHE_MAX_GB", "1e-9")  # one byte
    _build(head, layout, 1)
    _build(head, layout, 2)
    (only,) = map_cache.entries()
    assert json.loads((only.path / "meta.json").read_text())["seed"] == 2


def test_a_dead_writers_folder_is_removed_and_a_live_ones_kept(head, layout, cache):
    dead, live = cache / "face_maps-64-abc.x1.tmp", cache / "face_maps-64-abc.x2.tmp"
    for d in (dead, live):
        d.mkdir()
        (d / "albedo.npy").write_bytes(b"partial")
    old = time.time() - 2 * map_cache.STALE_TMP_SECONDS
    os.utime(dead, (old, old))
    _build(head, layout, 1)
    assert not dead.exists() and live.exists()
    assert len(map_cache.entries()) == 1  # temporary folders are never entries


@pytest.mark.parametrize("value", ["abc", "-1", "nan", "inf"])
def test_a_bad_limit_is_an_error_naming_the_variable_before_any_work(head, layout, cache, monkeypatch, value):
    monkeypatch.setenv("FACERENDER_CACHE_MAX_GB", value)
    with pytest.raises(ValueError, match=r"FACERENDER_CACHE_MAX_GB='.*'"):
        _build(head, layout, 1)
    assert not list(cache.iterdir())


def test_zero_means_no_limit(monkeypatch):
    monkeypatch.setenv("FACERENDER_CACHE_MAX_GB", "0")
    assert map_cache.max_bytes() is None
    monkeypatch.setenv("FACERENDER_CACHE_MAX_GB", "2")
    assert map_cache.max_bytes() == 2_000_000_000


def test_the_cache_command_lists_prunes_and_clears(head, layout, cache, monkeypatch, capsys):
    from pipeline.cli import main

    for seed in (1, 2):
        _build(head, layout, seed)
    first, second = map_cache.entries()
    assert main(["cache", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [e["name"] for e in listed["entries"]] == [first.path.name, second.path.name]
    assert listed["limit_bytes"] == int(map_cache.DEFAULT_MAX_GB * 1e9)
    monkeypatch.setenv("FACERENDER_CACHE_MAX_GB", str(1.5 * second.size / 1e9))
    assert main(["cache", "prune"]) == 0
    out = capsys.readouterr().out
    assert "removed 1 entry" in out and second.path.name in out and first.path.name not in out
    assert [e.path for e in map_cache.entries()] == [second.path]
    assert main(["cache", "clear"]) == 0
    assert "0 entries" in capsys.readouterr().out and not list(cache.iterdir())
    monkeypatch.setenv("FACERENDER_CACHE_MAX_GB", "lots")
    assert main(["cache"]) == 2
    assert "FACERENDER_CACHE_MAX_GB='lots'" in capsys.readouterr().err


def test_resampled_texture_files_count_against_the_limit_too(head, layout, cache, monkeypatch):
    """A texture entry (shading.texture_cache) is an entry: listed, marked used when read,
    pruned least recently used first; a texture write prunes too."""
    from shading import texture_cache

    _build(head, layout, 1)
    (maps,) = map_cache.entries()
    img = np.zeros((64, 64, 4), np.float32)
    tex = cache / "texture-64-0123.npy"
    texture_cache.store(tex, img)
    assert {e.path for e in map_cache.entries()} == {maps.path, tex}
    _age(maps, 300)
    os.utime(tex, (time.time() - 200,) * 2)
    assert texture_cache.load(tex, 64) is not None  # a read: now the most recently used
    assert [e.path for e in map_cache.entries()] == [maps.path, tex]
    # room for the texture and a second one, not for the face maps: the next write removes them
    monkeypatch.setenv("FACERENDER_CACHE_MAX_GB", str(2.5 * tex.stat().st_size / 1e9))
    other = cache / "texture-64-4567.npy"
    texture_cache.store(other, img)
    assert {e.path for e in map_cache.entries()} == {tex, other}
