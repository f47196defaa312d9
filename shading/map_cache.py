"""The face's procedural texture set at film resolution, cached on disk between processes.

:func:`shading.skin_appearance.face_maps` at 4096² (``final``) takes minutes and several
GB; its result depends only on the mesh, the UV layout, the seed, the tone, the region
factors and the code that makes it. :func:`cached_face_maps` keys it by a SHA-256 of all
of these — the mesh's rest points, topology and UVs, the layout's resolution, faces, tile
and padding, the seed, tone and factors, and the source text of the modules that build the
maps (:data:`SOURCES`), so editing any of them invalidates every entry — and keeps the
arrays the renderer reads (:data:`ARRAYS`) as ``.npy`` files in a folder under
:func:`cache_dir` (``$FACERENDER_CACHE_DIR``, else ``$XDG_CACHE_HOME/facerender``, else
``~/.cache/facerender``), named ``face_maps-<R>-<key>``.

Written atomically: into a temporary folder beside it, renamed into place when complete
(a reader never sees half an entry; two writers race harmlessly, the first rename wins).
An entry that cannot be read (truncated, wrong shape) is rebuilt and replaced. Maps below
:data:`MIN_CACHED_RESOLUTION` are not cached (they build in seconds).

The cache has a size limit (:func:`max_bytes`: ``$FACERENDER_CACHE_MAX_GB``, default
:data:`DEFAULT_MAX_GB`; 0 means none): each new entry is followed by :func:`prune`, which
removes the least recently used entries (an entry's use is its ``meta.json``'s mtime,
touched on every read) until the rest fit, never the one just written, and the temporary
folders of writers that died. An entry is moved aside before it is deleted, so a reader
sees it whole or not at all. The limit counts the resampled texture files kept in the same
folder too (:mod:`shading.texture_cache`: one ``texture-<R>-<key>.npy`` file an entry, its
mtime its use). ``facerender cache list|prune|clear`` shows and trims it.

A cached texture set carries what :class:`shading.skin_shader.SkinTextureSet` uses: the
maps of :meth:`shading.skin_textures.SkinMaps.arrays`, the sharp lobe and the appearance
model's maps and base, and (float16) the pore and line heights and the four region weights
a scanned character's specular and displacement are folded in with; not the per-region
wrinkle heights or the other regions, which only the tests and the build itself read.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MIN_CACHED_RESOLUTION = 2048
#: the size limit without ``$FACERENDER_CACHE_MAX_GB``: six 4096² entries of ~1.3 GB (the
#: ICT face, the scanned character, their morph, and a few older code versions)
DEFAULT_MAX_GB = 8.0
#: a temporary folder this old belongs to a writer that died (saving an entry takes seconds)
STALE_TMP_SECONDS = 3600
ENTRY_PREFIX = "face_maps-"
#: every kind of entry the folder holds: face-map folders and resampled texture files
#: (shading.texture_cache); all count against the limit
ENTRY_PREFIXES = (ENTRY_PREFIX, "texture-")
#: the modules whose code makes the texture set (their text is part of the key)
SOURCES = ("skin_textures.py", "skin_appearance.py", "skin_microstructure.py", "skin_specular.py",
           "skin_spectral.py", "solid_noise.py", "uv_layout.py", "colour.py", "map_cache.py")
ARRAYS = ("albedo", "roughness", "normal", "wrinkle_normal", "wrinkle_roughness", "sharp_lobe",
          "melanin", "blood", "shade")
#: kept as float16 (heights in cm and weights in [0, 1]: float16's 1e-3 is far below what they
#: change): the pore and line heights and the regions a scanned character's specular and
#: displacement are folded in with (shading.skin_shader._scanned_detail)
DETAIL_ARRAYS = ("pores", "lines")
DETAIL_REGIONS = ("forehead", "nose_tip", "lips", "cheeks")


def cache_dir() -> Path:
    """Where entries live (module docstring)."""
    if os.environ.get("FACERENDER_CACHE_DIR"):
        return Path(os.environ["FACERENDER_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "facerender"


def max_bytes() -> int | None:
    """The cache's size limit in bytes (module docstring), or None for no limit; a value
    that is not a size is an error naming the variable."""
    raw = os.environ.get("FACERENDER_CACHE_MAX_GB", "").strip()
    if not raw:
        return int(DEFAULT_MAX_GB * 1e9)
    try:
        gb = float(raw)
    except ValueError:
        gb = math.nan
    if not math.isfinite(gb) or gb < 0:
        raise ValueError(f"$FACERENDER_CACHE_MAX_GB={raw!r}: expected a size in GB >= 0 (0: no limit)")
    return None if gb == 0 else int(gb * 1e9)


@dataclass(frozen=True)
class CacheEntry:
    """One complete entry: its folder, its size in bytes, and when it was last written or
    read (POSIX seconds)."""

    path: Path
    size: int
    last_used: float


def entries() -> list[CacheEntry]:
    """The complete entries under :func:`cache_dir` (face-map folders and texture files),
    least recently used first."""
    root = cache_dir()
    found = []
    for item in root.iterdir() if root.is_dir() else ():
        if not item.name.startswith(ENTRY_PREFIXES) or item.name.endswith(".tmp"):
            continue
        try:
            if item.is_dir():
                size = sum(f.stat().st_size for f in item.iterdir())
                found.append(CacheEntry(item, size, (item / "meta.json").stat().st_mtime))
            else:
                st = item.stat()
                found.append(CacheEntry(item, st.st_size, st.st_mtime))
        except OSError:
            continue  # being removed by another process, or incomplete
    return sorted(found, key=lambda e: e.last_used)


def remove(entry: Path) -> None:
    """Delete one entry: a file by one unlink, a folder renamed aside first (a reader never
    sees it half deleted)."""
    if not entry.is_dir():
        entry.unlink(missing_ok=True)
        return
    aside = Path(tempfile.mkdtemp(prefix=entry.name + ".", suffix=".tmp", dir=entry.parent))
    try:
        os.replace(entry, aside / entry.name)
    except OSError:
        pass  # already gone
    shutil.rmtree(aside, ignore_errors=True)


def _remove_stale_temporaries(root: Path) -> None:
    """Temporary folders and files older than :data:`STALE_TMP_SECONDS`: writers that died."""
    now = time.time()
    for prefix in ENTRY_PREFIXES:
        for tmp in root.glob(prefix + "*.tmp") if root.is_dir() else ():
            try:
                if now - tmp.stat().st_mtime <= STALE_TMP_SECONDS:
                    continue
                if tmp.is_dir():
                    shutil.rmtree(tmp, ignore_errors=True)
                else:
                    tmp.unlink(missing_ok=True)
            except OSError:
                continue


def prune(limit: int | None, keep=()) -> list[CacheEntry]:
    """Remove the least recently used entries until the others total at most ``limit``
    bytes (None: no limit), never one in ``keep``, and temporary folders and files older
    than :data:`STALE_TMP_SECONDS`. Returns the entries removed."""
    _remove_stale_temporaries(cache_dir())
    if limit is None:
        return []
    keep = {Path(k) for k in keep}
    current = entries()
    total = sum(e.size for e in current)
    removed = []
    for e in current:
        if total <= limit:
            break
        if e.path not in keep:
            remove(e.path)
            total -= e.size
            removed.append(e)
    return removed


def mark_used(entry: Path) -> None:
    """Record a read of ``entry`` (a face-map folder or a texture file) for :func:`prune`."""
    try:
        os.utime(entry / "meta.json" if entry.is_dir() else entry)
    except OSError:
        pass  # a read-only cache: the entry is still usable


def _source_digest() -> str:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode())
        h.update((here / name).read_bytes())
    return h.hexdigest()


def cache_key(mesh, layout, seed: int, tone, chromophores, face_subset: str) -> str:
    """SHA-256 (hex) of everything the texture set depends on (module docstring)."""
    h = hashlib.sha256()
    for a in (mesh.rest_points, mesh.face_vertex_counts, mesh.face_vertex_indices, mesh.st, mesh.st_indices,
              layout.faces):
        arr = np.ascontiguousarray(np.asarray(a)) if a is not None else np.zeros(0)
        h.update(str((arr.dtype.str, arr.shape)).encode())
        h.update(arr.tobytes())
    meta = {"st": str(mesh.st_interpolation), "R": layout.resolution, "tile": list(layout.tile),
            "pad": layout.pad_texels, "seed": int(seed), "tone": [float(c) for c in np.asarray(tone).reshape(3)],
            "regions": sorted((k, list(v)) for k, v in (chromophores or {}).items()), "subset": face_subset,
            "code": _source_digest()}
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()


def _entry(mesh, layout, seed, tone, chromophores, face_subset) -> Path:
    key = cache_key(mesh, layout, seed, tone, chromophores, face_subset)
    return cache_dir() / f"{ENTRY_PREFIX}{layout.resolution}-{key[:32]}"


def _load(folder: Path, R: int):
    from shading.skin_appearance import AppearanceMaps
    from shading.skin_textures import SkinMaps

    meta = json.loads((folder / "meta.json").read_text())
    a = {name: np.load(folder / f"{name}.npy") for name in ARRAYS}
    d = {name: np.load(folder / f"{name}.npy") for name in DETAIL_ARRAYS + DETAIL_REGIONS}
    for name, v in list(a.items()) + list(d.items()):
        want = np.float32 if name in a else np.float16
        if v.shape[:2] != (R, R) or v.dtype != want:
            raise ValueError(f"{folder}: {name} is {v.shape} {v.dtype}")
    d = {name: v.astype(np.float32) for name, v in d.items()}
    look = AppearanceMaps(melanin=a["melanin"], blood=a["blood"], shade=a["shade"], base=tuple(meta["base"]),
                          regions={name: d[name] for name in DETAIL_REGIONS})
    return SkinMaps(albedo=a["albedo"], roughness=a["roughness"], normal=a["normal"],
                    wrinkle_normal=a["wrinkle_normal"], wrinkle_roughness=a["wrinkle_roughness"],
                    seed=int(meta["seed"]), appearance=look, sharp_lobe=a["sharp_lobe"],
                    pores=d["pores"], lines=d["lines"])


def _store(folder: Path, maps) -> None:
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", suffix=".tmp", dir=folder.parent))
    try:
        look = maps.appearance
        arrays = {"albedo": maps.albedo, "roughness": maps.roughness, "normal": maps.normal,
                  "wrinkle_normal": maps.wrinkle_normal, "wrinkle_roughness": maps.wrinkle_roughness,
                  "sharp_lobe": maps.sharp_lobe, "melanin": look.melanin, "blood": look.blood, "shade": look.shade}
        for name, v in arrays.items():
            np.save(tmp / f"{name}.npy", np.ascontiguousarray(v, np.float32))
        detail = {"pores": maps.pores, "lines": maps.lines} | {k: look.regions[k] for k in DETAIL_REGIONS}
        for name, v in detail.items():
            np.save(tmp / f"{name}.npy", np.ascontiguousarray(v, np.float16))
        (tmp / "meta.json").write_text(json.dumps({"base": list(look.base), "seed": int(maps.seed)}))
        if folder.exists():  # an unreadable entry being replaced
            shutil.rmtree(folder, ignore_errors=True)
        os.replace(tmp, folder)
    except OSError:
        pass  # a full or read-only cache, or another writer's entry already in place: not stored
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def cached_face_maps(mesh, layout, seed: int, tone_linear, chromophores=None, face_subset: str = "M_Face",
                     min_resolution: int = MIN_CACHED_RESOLUTION):
    """:func:`shading.skin_appearance.face_maps` (seed, tone, region factors as there), from the
    disk cache when an entry for these inputs exists, else built and stored (maps of
    ``min_resolution`` and up; smaller ones are built every time)."""
    from shading.skin_appearance import face_maps

    if layout.resolution < min_resolution:
        return face_maps(mesh, layout, seed=seed, tone_linear=tone_linear, chromophores=chromophores,
                         face_subset=face_subset)
    limit = max_bytes()  # a bad $FACERENDER_CACHE_MAX_GB fails here, before minutes of work
    folder = _entry(mesh, layout, seed, tone_linear, chromophores, face_subset)
    if folder.is_dir():
        try:
            mark_used(folder)
            return _load(folder, layout.resolution)
        except (OSError, ValueError, KeyError):
            pass  # unreadable: rebuild and replace
    maps = face_maps(mesh, layout, seed=seed, tone_linear=tone_linear, chromophores=chromophores,
                     face_subset=face_subset)
    _store(folder, maps)
    prune(limit, keep=(folder,))
    return maps


__all__ = ["cached_face_maps", "cache_dir", "cache_key", "entries", "mark_used", "max_bytes", "prune", "remove",
           "CacheEntry", "MIN_CACHED_RESOLUTION", "DEFAULT_MAX_GB"]
