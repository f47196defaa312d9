"""Cryptomatte ids and the ranking pixel filter (Psyop's Cryptomatte specification, v1.2).

A Cryptomatte "type" (``CryptoObject``, ``CryptoMaterial``) names every sample
by a string and stores, per pixel, the ids that cover it most and how much:

* **id** of a name: MurmurHash3_x86_32 of its UTF-8 bytes, seed 0
  (:func:`murmurhash3_32`), made a float32 by copying the 32 bits, except that
  an exponent of all zeros (zero, denormals) or all ones (inf, NaN) is moved
  into range: the spec's code flips the exponent's lowest bit, its text calls
  it clamping to [1, 254]; for the two bad exponents (0 and 255) the two agree
  (:func:`id_bits`). A sample that hits nothing has id 0 (and is ranked out).
* **coverage** of an id in a pixel: the summed filter weight of the pixel's
  samples with that id over the weight of all its samples (misses count in the
  total, so a pixel's coverages sum to its alpha). With facerender's box filter
  every sample weighs the same: coverage = that id's share of the samples.
* **ranks**: a pixel's ids sorted by coverage, largest first, two (id, coverage)
  pairs per RGBA layer: ``<type>00`` holds ranks 0 and 1 in R, G, B, A,
  ``<type>01`` ranks 2 and 3, ... (:data:`RANKS`, the spec's suggested six).
  Unused ranks are id 0, coverage 0.
* **header**: ``cryptomatte/<key>/name``, ``/hash``, ``/conversion``,
  ``/manifest`` (JSON ``{name: "8 hex digits of the id's float bits"}``), where
  the key is the first 7 hex digits of the type name's own hash (:func:`header`).

Not done: the spec's deprecated ``<type>`` preview layer (it may be skipped),
a sidecar manifest (``manif_file``), and transparency: a sample belongs to the
first surface its camera ray hits, as in facerender's other data layers.
Everything here is NumPy or plain Python; the scene handle renders the samples.
"""

from __future__ import annotations

import json

import numpy as np

HASH = "MurmurHash3_32"
CONVERSION = "uint32_to_float32"
# Ranks stored per pixel (the spec's suggested default: 3 layers of 2).
RANKS = 6
# The types facerender writes, as layer names (what a render var or --aovs asks for).
TYPES = ("CryptoObject", "CryptoMaterial")

_MASK = 0xFFFFFFFF


def _rotl(x: int, r: int) -> int:
    return ((x << r) | (x >> (32 - r))) & _MASK


def murmurhash3_32(data: bytes, seed: int = 0) -> int:
    """MurmurHash3_x86_32 of ``data`` (bytes; hash a name as ``name.encode("utf-8")``),
    as an unsigned int in [0, 2**32). Little-endian blocks, as the reference."""
    c1, c2 = 0xCC9E2D51, 0x1B873593
    h = seed & _MASK
    n_blocks = len(data) // 4
    for i in range(n_blocks):
        k = int.from_bytes(data[4 * i:4 * i + 4], "little")
        k = (_rotl((k * c1) & _MASK, 15) * c2) & _MASK
        h = _rotl(h ^ k, 13)
        h = (h * 5 + 0xE6546B64) & _MASK
    tail = data[4 * n_blocks:]
    if tail:
        k = int.from_bytes(tail, "little")
        h ^= (_rotl((k * c1) & _MASK, 15) * c2) & _MASK
    h ^= len(data)
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & _MASK
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & _MASK
    return h ^ (h >> 16)


def hash_to_float_bits(h: int) -> int:
    """The bits of the float32 id of hash ``h`` (``uint32_to_float32``): ``h`` itself
    unless its exponent is 0 or 255, which become 1 and 254 (never a zero,
    denormal, inf or NaN)."""
    exponent = (h >> 23) & 0xFF
    if exponent in (0, 255):
        h ^= 1 << 23
    return h


def id_bits(name: str) -> int:
    """The float32 bits (as an unsigned int) of ``name``'s Cryptomatte id."""
    return hash_to_float_bits(murmurhash3_32(name.encode("utf-8")))


def name_id(name: str) -> float:
    """``name``'s Cryptomatte id: the float32 value stored in the pixels."""
    return float(np.array(id_bits(name), np.uint32).view(np.float32))


def layer_key(typename: str) -> str:
    """The 7-hex-digit metadata key of a type (``CryptoObject`` -> ``d593dd7``)."""
    return f"{murmurhash3_32(typename.encode('utf-8')):08x}"[:7]


def layer_names(typename: str, ranks: int = RANKS) -> tuple[str, ...]:
    """The RGBA layers of a type: ``CryptoObject00``, ``CryptoObject01``, ... (two ranks each)."""
    return tuple(f"{typename}{i:02d}" for i in range((ranks + 1) // 2))


def manifest(names) -> dict[str, str]:
    """{name: 8 hex digits of its id's float bits}, the spec's manifest."""
    return {n: f"{id_bits(n):08x}" for n in sorted(set(names))}


def header(typename: str, names) -> dict[str, str]:
    """The EXR header attributes of one type: name, hash, conversion and the manifest
    (JSON) of ``names`` (every name the type can hold, seen in this frame or not)."""
    prefix = f"cryptomatte/{layer_key(typename)}/"
    return {prefix + "name": typename, prefix + "hash": HASH, prefix + "conversion": CONVERSION,
            prefix + "manifest": json.dumps(manifest(names), separators=(",", ":"), sort_keys=True)}


# Pixels ranked at a time: bounds the (pixels, samples) work arrays.
_CHUNK = 1 << 16


def rank(sample_ids: np.ndarray, ranks: int = RANKS) -> tuple[np.ndarray, np.ndarray]:
    """The ranking filter with a box kernel.

    sample_ids: (H, W, S) uint32, the id bits of each of a pixel's S samples
        (equal weights), 0 where a sample hit nothing.
    Returns (ids (H, W, ranks) float32, coverage (H, W, ranks) float32): the
    pixel's ids by coverage, largest first (ties: the smaller id bits first),
    coverage = share of the S samples; unused ranks 0, 0. Ids beyond ``ranks``
    are dropped, so coverages sum to the hit share only when no more than
    ``ranks`` ids meet in a pixel.
    """
    sample_ids = np.asarray(sample_ids, dtype=np.uint32)
    if sample_ids.ndim != 3 or sample_ids.shape[2] < 1:
        raise ValueError(f"cryptomatte: sample ids must be (H, W, S) with S >= 1, got {sample_ids.shape}")
    h, w, s = sample_ids.shape
    flat = sample_ids.reshape(-1, s)
    out_bits = np.zeros((h * w, ranks), np.uint32)
    out_count = np.zeros((h * w, ranks), np.int32)
    pos = np.arange(s, dtype=np.int32)
    keep = min(ranks, s)
    for start in range(0, len(flat), _CHUNK):
        ids = np.sort(flat[start:start + _CHUNK], axis=1)
        first = np.ones(ids.shape, bool)
        first[:, 1:] = ids[:, 1:] != ids[:, :-1]
        # A run of equal ids starts at `first`; its length is the next start minus its own.
        next_start = np.full(ids.shape, s, np.int32)
        next_start[:, :-1] = np.where(first[:, 1:], pos[1:], s)
        next_start = np.minimum.accumulate(next_start[:, ::-1], axis=1)[:, ::-1]
        count = np.where(first & (ids != 0), next_start - pos, 0).astype(np.int32)
        order = np.argsort(-count, axis=1, kind="stable")[:, :keep]  # stable: ties keep the sorted id order
        out_bits[start:start + len(ids), :keep] = np.take_along_axis(ids, order, axis=1)
        out_count[start:start + len(ids), :keep] = np.take_along_axis(count, order, axis=1)
    out_bits[out_count == 0] = 0
    coverage = (out_count / np.float32(s)).astype(np.float32)
    return out_bits.view(np.float32).reshape(h, w, ranks), coverage.reshape(h, w, ranks)


def rank_layers(typename: str, sample_ids: np.ndarray, ranks: int = RANKS) -> dict[str, np.ndarray]:
    """{``<type>00``: (H, W, 4) float32 (id, coverage, id, coverage), ...} of :func:`rank`."""
    ids, coverage = rank(sample_ids, ranks)
    pairs = np.stack([ids, coverage], axis=-1).reshape(ids.shape[0], ids.shape[1], -1)  # id0 cov0 id1 cov1 ...
    if pairs.shape[2] % 4:
        pairs = np.concatenate([pairs, np.zeros(pairs.shape[:2] + (2,), np.float32)], axis=-1)
    return {name: np.ascontiguousarray(pairs[..., 4 * i:4 * i + 4])
            for i, name in enumerate(layer_names(typename, ranks))}


def matte(layers: dict[str, np.ndarray], typename: str, names) -> np.ndarray:
    """Decode: the (H, W) float32 matte of ``names`` (a name or several) from a type's
    rank layers ({``<type>NN``: (H, W, 4)}, as :func:`pipeline.output.image_io.read_exr_layers`
    gives them): the summed coverage of every rank whose id is one of theirs."""
    if isinstance(names, str):
        names = [names]
    wanted = np.array([id_bits(n) for n in names], np.uint32)
    stacked = [layers[n] for n in sorted(k for k in layers if k[:len(typename)] == typename
                                         and k[len(typename):].isdigit())]
    if not stacked:
        raise ValueError(f"cryptomatte: no {typename}NN layers among {', '.join(layers) or 'none'}")
    out = np.zeros(stacked[0].shape[:2], np.float32)
    for layer in stacked:
        for c in (0, 2):
            bits = np.ascontiguousarray(layer[..., c], dtype=np.float32).view(np.uint32)
            out += np.where(np.isin(bits, wanted), layer[..., c + 1], 0.0).astype(np.float32)
    return out


__all__ = ["murmurhash3_32", "hash_to_float_bits", "id_bits", "name_id", "layer_key", "layer_names", "manifest",
           "header", "rank", "rank_layers", "matte", "HASH", "CONVERSION", "RANKS", "TYPES"]
