"""Cryptomatte ids and the ranking filter (pipeline.scene.cryptomatte), against the
specification's published values, an independent NumPy formulation of MurmurHash3
and a plain-Python ranking loop; and a rendered two-object shot decoded back from
its EXR (names, coverage, layer names, header)."""

from __future__ import annotations

import json
import struct
from collections import Counter

import numpy as np
import pytest

from pipeline.output import image_io
from pipeline.render.frame_loop import RenderOptions, render_shot
from pipeline.scene import cryptomatte
from pipeline.scene.handle import CRYPTO_SPP
from shot_builders import product_shot, tiny_shot

# MurmurHash3_x86_32 vectors: the Cryptomatte specification's worked examples (v1.2:
# name, unsigned hash, float id), and the widely used SMHasher-derived checks
# (bytes, seed, hash) that exercise seeds, empty input and 1-3 byte tails.
SPEC_NAMES = [("torus", 4053562365, -1.54943624832e+30),
              ("равнина", 2518896926, -1.31926312124e-25)]  # UTF-8 bytes, not code points
# The manifest in the specification's metadata example: {name: hex of the float id's bits}.
SPEC_MANIFEST = {"bunny": "13851a76", "default": "42c9679f", "bunny_porcelain_mat": "b24b26d4"}
SEEDED = [(b"", 0, 0), (b"", 1, 0x514E28B7), (b"", 0xFFFFFFFF, 0x81F16F39), (b"\0\0\0\0", 0, 0x2362F9DE),
          (b"a", 0x9747B28C, 0x7FA09EA6), (b"abc", 0x9747B28C, 0xC84A62DD), (b"abcd", 0x9747B28C, 0xF0478627),
          (b"aaaa", 0x9747B28C, 0x5A97808A), (b"Hello, world!", 0x9747B28C, 0x24884CBA),
          (b"The quick brown fox jumps over the lazy dog", 0x9747B28C, 0x2FA826CD)]


def _murmur_numpy(data: bytes, seed: int = 0) -> int:
    """MurmurHash3_x86_32 again, independently: NumPy uint32 arithmetic (wrapping), the
    data zero-padded to whole blocks and the last, partial block mixed without the
    h-rotation, as the reference's tail does."""
    u = np.uint32
    c1, c2 = u(0xCC9E2D51), u(0x1B873593)

    def rotl(x, r):
        return u((x << u(r)) | (x >> u(32 - r)))

    with np.errstate(over="ignore"):
        padded = data + b"\0" * (-len(data) % 4)
        blocks = np.frombuffer(padded, dtype="<u4")
        h = u(seed)
        full = len(data) // 4
        for i, k in enumerate(blocks):
            k = rotl(u(k) * c1, 15) * c2
            h = h ^ k
            if i < full:
                h = rotl(h, 13) * u(5) + u(0xE6546B64)
        h = h ^ u(len(data))
        for shift, mult in ((16, 0x85EBCA6B), (13, 0xC2B2AE35)):
            h = (h ^ (h >> u(shift))) * u(mult)
        return int(h ^ (h >> u(16)))


@pytest.mark.parametrize("name,unsigned,value", SPEC_NAMES)
def test_the_specifications_examples(name, unsigned, value):
    assert cryptomatte.murmurhash3_32(name.encode("utf-8")) == unsigned
    assert cryptomatte.name_id(name) == pytest.approx(value, rel=1e-9)
    # the signed reading the spec also lists is the same bits
    assert struct.unpack("<i", struct.pack("<I", unsigned))[0] == unsigned - 2**32


def test_the_specifications_manifest_example():
    assert cryptomatte.manifest(SPEC_MANIFEST) == SPEC_MANIFEST


@pytest.mark.parametrize("data,seed,expected", SEEDED)
def test_known_hashes_and_the_independent_formulation(data, seed, expected):
    assert cryptomatte.murmurhash3_32(data, seed) == expected
    assert _murmur_numpy(data, seed) == expected


def test_random_inputs_agree_with_the_independent_formulation():
    rng = np.random.default_rng(3)
    for n in list(range(0, 13)) + [31, 64, 257]:
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        seed = int(rng.integers(0, 2**32))
        assert cryptomatte.murmurhash3_32(data, seed) == _murmur_numpy(data, seed), (n, seed)


def test_float_conversion_keeps_the_bits_but_never_gives_zero_denormal_inf_or_nan():
    # exponent 0 -> 1 and 255 -> 254 (sign and mantissa kept); everything else unchanged
    assert cryptomatte.hash_to_float_bits(0x00000000) == 0x00800000
    assert cryptomatte.hash_to_float_bits(0x807FFFFF) == 0x80FFFFFF
    assert cryptomatte.hash_to_float_bits(0x7F800000) == 0x7F000000  # +inf -> largest exponent
    assert cryptomatte.hash_to_float_bits(0xFFC00001) == 0xFF400001  # a NaN
    assert cryptomatte.hash_to_float_bits(0x3F800000) == 0x3F800000
    rng = np.random.default_rng(0)
    hashes = [int(h) for h in rng.integers(0, 2**32, 20000)] + [0, 2**32 - 1, 0x7F800000, 0x00000001]
    values = np.array([cryptomatte.hash_to_float_bits(h) for h in hashes], np.uint32).view(np.float32)
    assert np.all(np.isfinite(values)) and np.all(np.abs(values) >= np.finfo(np.float32).tiny)


def test_layer_key_names_and_header():
    assert cryptomatte.layer_key("CryptoObject") == f"{cryptomatte.murmurhash3_32(b'CryptoObject'):08x}"[:7]
    assert cryptomatte.layer_names("CryptoObject") == ("CryptoObject00", "CryptoObject01", "CryptoObject02")
    head = cryptomatte.header("CryptoMaterial", ["/Looks/Skin", "/Looks/Eye", "/Looks/Skin"])
    key = cryptomatte.layer_key("CryptoMaterial")
    assert set(head) == {f"cryptomatte/{key}/{f}" for f in ("name", "hash", "conversion", "manifest")}
    assert head[f"cryptomatte/{key}/hash"] == "MurmurHash3_32"
    assert head[f"cryptomatte/{key}/conversion"] == "uint32_to_float32"
    manifest = json.loads(head[f"cryptomatte/{key}/manifest"])
    assert manifest == {n: f"{cryptomatte.id_bits(n):08x}" for n in ("/Looks/Skin", "/Looks/Eye")}
    # the manifest's hex decodes to the float the pixels hold, as the spec's reader does
    for name, hex_id in manifest.items():
        assert struct.unpack(">f", bytes.fromhex(hex_id))[0] == np.float32(cryptomatte.name_id(name))


def _rank_reference(samples: list[int], ranks: int) -> list[tuple[int, float]]:
    """One pixel: (id bits, coverage) by coverage, largest first, ties by smaller id; misses out."""
    counts = Counter(s for s in samples if s != 0)
    ordered = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))[:ranks]
    return ordered + [(0, 0.0)] * (ranks - len(ordered))


@pytest.mark.parametrize("samples,ranks", [(16, 6), (4, 6), (7, 2), (1, 6)])
def test_ranking_matches_a_plain_loop(samples, ranks):
    rng = np.random.default_rng(samples * 10 + ranks)
    names = [cryptomatte.id_bits(f"/obj{i}") for i in range(9)]
    pool = np.array([0] + names, np.uint32)
    ids = pool[rng.integers(0, len(pool), (5, 7, samples))]
    ids[0, 0] = 0  # a pixel of misses only
    ids[0, 1] = pool[3]  # one id, full coverage
    got_ids, got_cov = cryptomatte.rank(ids, ranks)
    assert got_ids.shape == got_cov.shape == (5, 7, ranks) and got_ids.dtype == got_cov.dtype == np.float32
    bits = got_ids.view(np.uint32)
    for y in range(5):
        for x in range(7):
            want = _rank_reference([int(v) for v in ids[y, x]], ranks)
            got = [(int(b), float(c)) for b, c in zip(bits[y, x], got_cov[y, x])]
            assert got == [(b, pytest.approx(n / samples)) for b, n in want], (y, x)
    hit_share = (ids != 0).mean(axis=2)
    full = (np.array([[len(set(ids[y, x]) - {0}) for x in range(7)] for y in range(5)]) <= ranks)
    np.testing.assert_allclose(got_cov.sum(axis=2)[full], hit_share[full], atol=1e-6)
    assert np.all(np.diff(got_cov, axis=2) <= 0), "ranks are by coverage, largest first"


def test_rank_layers_pack_two_ranks_per_rgba_layer_and_matte_decodes_them():
    a, b = cryptomatte.id_bits("/a"), cryptomatte.id_bits("/b")
    ids = np.array([[[a, a, a, b], [0, 0, b, b]]], np.uint32)  # (1, 2, 4)
    layers = cryptomatte.rank_layers("CryptoObject", ids)
    assert list(layers) == ["CryptoObject00", "CryptoObject01", "CryptoObject02"]
    first = layers["CryptoObject00"][0, 0]
    assert first.view(np.uint32)[0] == a and first[1] == 0.75 and first.view(np.uint32)[2] == b and first[3] == 0.25
    assert np.all(layers["CryptoObject01"] == 0) and np.all(layers["CryptoObject02"] == 0)
    np.testing.assert_array_equal(cryptomatte.matte(layers, "CryptoObject", "/a"), [[0.75, 0.0]])
    np.testing.assert_array_equal(cryptomatte.matte(layers, "CryptoObject", ["/a", "/b"]), [[1.0, 0.5]])
    with pytest.raises(ValueError, match=r"\(H, W, S\)"):
        cryptomatte.rank(ids[0])


# --- rendered: two quads, two materials ------------------------------------------------------

@pytest.fixture(scope="module")
def two_quads(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("crypto")
    shot = tiny_shot(tmp / "two.usda", second_quad=True, frames=(1, 1))
    aovs = ("Z", "distance", "objectId", "CryptoObject", "CryptoMaterial")
    with pytest.warns(UserWarning, match="not a UsdPreviewSurface"):  # the test materials have no shader
        (r,) = render_shot(shot, tmp / "out", RenderOptions(progress=False, preview=False, aovs=aovs))
    return image_io.read_exr_layers(r.path)


def test_rendered_cryptomatte_layers_and_header_are_as_the_spec_says(two_quads):
    rgba, layers, spec = two_quads
    names = tuple(spec.channelnames)
    formats = dict(zip(names, (str(f) for f in spec.channelformats)))
    for typename in ("CryptoObject", "CryptoMaterial"):
        for i in range(3):
            for c in "RGBA":
                assert formats[f"{typename}{i:02d}.{c}"] == "float"
        key = cryptomatte.layer_key(typename)
        assert spec.getattribute(f"cryptomatte/{key}/name") == typename
        assert spec.getattribute(f"cryptomatte/{key}/hash") == "MurmurHash3_32"
        assert spec.getattribute(f"cryptomatte/{key}/conversion") == "uint32_to_float32"
    object_manifest = json.loads(spec.getattribute(f"cryptomatte/{cryptomatte.layer_key('CryptoObject')}/manifest"))
    material_manifest = json.loads(spec.getattribute(
        f"cryptomatte/{cryptomatte.layer_key('CryptoMaterial')}/manifest"))
    assert set(object_manifest) == {"/Char/Quad", "/Char/Front"}  # USD prim paths, as objectId's names
    assert set(material_manifest) == {"/Looks/Back", "/Looks/Front"}
    # every id in the pixels is a manifest entry (decoded from its hex, as a reader does)
    known = {struct.unpack(">f", bytes.fromhex(h))[0] for h in object_manifest.values()}
    ids = np.concatenate([layers[f"CryptoObject{i:02d}"][..., [0, 2]] for i in range(3)], axis=2)
    assert set(np.unique(ids)) - {0.0} == known


def test_rendered_coverage_decodes_to_the_right_objects_and_sums_to_alpha(two_quads):
    rgba, layers, _ = two_quads
    alpha = rgba[..., 3].astype(np.float32)
    front = cryptomatte.matte(layers, "CryptoObject", "/Char/Front")
    back = cryptomatte.matte(layers, "CryptoObject", "/Char/Quad")
    assert (front > 0).sum() > 20 and (back > 0).sum() > 20
    # coverage comes in steps of one sample: the tiny shot's 4 spp are all taken (<= CRYPTO_SPP)
    assert 4 <= CRYPTO_SPP and np.all(np.isin(front * 4, np.arange(5)))
    # The id pass draws its samples as the beauty does (one seed, the same sampler, the same
    # order), so at spp <= CRYPTO_SPP its coverage is the beauty's alpha exactly: 1 where a
    # pixel is covered, its alpha where partly; 0 where empty.
    np.testing.assert_allclose(front + back, alpha, atol=1e-3)  # alpha is half
    for typename in ("CryptoObject", "CryptoMaterial"):
        total = cryptomatte.matte(layers, typename, ["/Char/Front", "/Char/Quad", "/Looks/Front", "/Looks/Back"])
        np.testing.assert_allclose(total, alpha, atol=1e-3)
    covered = alpha == 1
    assert covered.sum() > 40 and np.all(front[covered] + back[covered] == 1)
    # the front quad is nearer: where both cover a pixel fully, ranks say the nearer one
    # holds it (it hides the other); the materials follow their objects
    np.testing.assert_array_equal(cryptomatte.matte(layers, "CryptoMaterial", "/Looks/Front"), front)
    np.testing.assert_array_equal(cryptomatte.matte(layers, "CryptoMaterial", "/Looks/Back"), back)
    assert np.all(layers["Z"][..., 0][front == 1] == pytest.approx(11.0, abs=1e-4))
    assert np.all(layers["Z"][..., 0][back == 1] == pytest.approx(12.0, abs=1e-4))


def test_rendered_depth_is_planar_and_distance_is_along_the_ray(two_quads):
    rgba, layers, spec = two_quads
    z, dist = layers["Z"][..., 0], layers["distance"][..., 0]
    hit = (z > 0)
    assert hit.sum() > 40 and np.all((dist > 0) == hit)
    # a plane facing the camera has one Z (12 for the back quad, 11 for the front one) ...
    assert set(np.round(np.unique(z[hit]), 3)) <= {11.0, 12.0}
    # ... and the ray is longer than the axis distance off the image centre, by 1/cos of its angle
    assert np.all(dist[hit] >= z[hit] - 1e-4) and np.any(dist[hit] > z[hit] + 0.05)
    h, w = z.shape
    ys, xs = np.nonzero(hit)
    tan_half = 18.0 / 50.0  # the tiny shot's horizontal aperture / 2 over its focal length
    px = ((xs + 0.5) / w * 2 - 1) * tan_half
    py = ((ys + 0.5) / h * 2 - 1) * tan_half * h / w
    ratio = dist[hit] / z[hit]
    # the data pass samples inside the pixel: the pixel centre's ray is within half a pixel's angle
    np.testing.assert_allclose(ratio, np.sqrt(1 + px**2 + py**2), atol=0.02)
    assert tuple(spec.channelnames)[spec.z_channel] == "Z"


def test_render_vars_ask_for_cryptomatte_and_distance(tmp_path):
    from pipeline.shot.reader import read_shot

    path = product_shot(tmp_path / "vars.usda", "vars.####.exr",
                        ("color", "CryptoMaterial", "distance", "CryptoObject"))
    assert read_shot(path).aovs == ("CryptoMaterial", "distance", "CryptoObject")
