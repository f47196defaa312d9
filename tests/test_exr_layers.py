"""The layered EXR contract (pipeline.output.image_io.write_exr_layers / read_exr_layers)
and the git commit recorded in its header (pipeline.output.version_info)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from pipeline.output import image_io
from pipeline.output.image_io import ImageWriteError, image_is_complete, read_exr_layers, write_exr_layers
from pipeline.output.version_info import git_commit
from pipeline.scene import cryptomatte

REPO = Path(__file__).resolve().parents[1]
H, W = 24, 32  # small, and more than one ZIP block (16 scanlines) so truncation cuts a block

OBJECT_NAMES = {1: "/Face/Head", 2: "/Face/EyeL", 3: "/Face/EyeR"}
MATERIAL_NAMES = {1: "skin", 2: "eye"}

# Channel -> format on disk, as the contract says (module docstring of image_io).
EXPECTED_FORMATS = {
    "R": "half", "G": "half", "B": "half", "A": "half",
    "albedo.R": "half", "albedo.G": "half", "albedo.B": "half",
    "N.X": "half", "N.Y": "half", "N.Z": "half",
    "Z": "float", "P.X": "float", "P.Y": "float", "P.Z": "float", "uv.U": "float", "uv.V": "float",
    "objectId": "float", "materialId": "float", "blush": "half", "wrinkle": "half",
    "distance": "float", **{f"noisy.{c}": "half" for c in "RGBA"},
    **{f"{t}{i:02d}.{c}": "float" for t in ("CryptoObject", "CryptoMaterial") for i in range(3) for c in "RGBA"},
}
CRYPTO_NAMES = {"CryptoObject": list(OBJECT_NAMES.values()), "CryptoMaterial": list(MATERIAL_NAMES.values())}


def _half(a):
    """Values that half stores exactly, so a round trip can be compared bit for bit."""
    return np.asarray(a, dtype=np.float16).astype(np.float32)


def _frame(seed=0):
    rng = np.random.default_rng(seed)
    beauty = _half(np.concatenate([rng.random((H, W, 3)) * 4, rng.random((H, W, 1))], axis=2))
    n = rng.normal(size=(H, W, 3))
    layers = {
        "albedo": _half(rng.random((H, W, 3))),
        "N": _half(n / np.linalg.norm(n, axis=2, keepdims=True)),
        "Z": (rng.random((H, W)) * 500).astype(np.float32),  # (H, W) form of a one-channel layer
        "P": (rng.normal(size=(H, W, 3)) * 30).astype(np.float32),
        "uv": rng.random((H, W, 2)).astype(np.float32),
        "objectId": rng.integers(0, 4, (H, W, 1)).astype(np.float32),  # (H, W, 1) form
        "materialId": rng.integers(0, 3, (H, W)).astype(np.float32),
        "blush": _half(rng.random((H, W))),
        "wrinkle": _half(rng.random((H, W, 1))),
        "distance": (rng.random((H, W)) * 500).astype(np.float32),
        "noisy": _half(rng.random((H, W, 4))),
    }
    for typename, names in CRYPTO_NAMES.items():
        pool = np.array([0] + [cryptomatte.id_bits(n) for n in names], np.uint32)
        layers.update(cryptomatte.rank_layers(typename, pool[rng.integers(0, len(pool), (H, W, 8))]))
    return beauty, layers


def _metadata(**extra):
    md = {
        "chromaticities": (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290),
        "framesPerSecond": (24000, 1001),
        "capDate": "2026:03:14 15:09:26",
        "facerender:version": "0.1.0",
        "facerender:shot": "scenes/smile.usda",
        "facerender:frame": 12,
        "facerender:spp": 64,
        "facerender:seed": 1012,
        "facerender:quality": "final",
        "facerender:renderSeconds": 3.25,
        "facerender:gitCommit": "0123456789abcdef0123456789abcdef01234567+dirty",
        "facerender:objectIds": OBJECT_NAMES,
        "facerender:materialIds": MATERIAL_NAMES,
        **{k: v for t, names in CRYPTO_NAMES.items() for k, v in cryptomatte.header(t, names).items()},
    }
    md.update(extra)
    return md


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    path = tmp_path_factory.mktemp("layers") / "smile.0012.exr"
    beauty, layers = _frame()
    write_exr_layers(path, beauty, layers, _metadata())
    return path, beauty, layers


def test_round_trip_of_every_layer_is_exact(written):
    path, beauty, layers = written
    got_beauty, got, _ = read_exr_layers(path)
    np.testing.assert_array_equal(got_beauty, beauty)
    assert set(got) == set(image_io.LAYERS) == set(layers)
    for name, want in layers.items():
        want = want.reshape(H, W, -1)
        assert got[name].dtype == np.float32 and got[name].shape == want.shape, name
        np.testing.assert_array_equal(got[name], want, err_msg=name)


def test_channel_names_formats_and_compression_as_oiio_reads_them(written):
    path, _, _ = written
    inp = oiio.ImageInput.open(str(path))
    try:
        spec = inp.spec()
        assert not inp.seek_subimage(1, 0), "expected a single-part EXR"
    finally:
        inp.close()
    names = tuple(spec.channelnames)
    # OIIO lists R G B A first; OpenEXR keeps the rest sorted by name.
    assert names[:4] == ("R", "G", "B", "A")
    assert dict(zip(names, (str(f) for f in spec.channelformats))) == EXPECTED_FORMATS
    assert spec.getattribute("compression") == "zip"
    assert spec.alpha_channel == 3 and names[spec.z_channel] == "Z"


def test_header_types_and_values(written):
    path, _, _ = written
    _, _, spec = read_exr_layers(path)
    types = {a.name: str(a.type) for a in spec.extra_attribs}
    assert types["chromaticities"] == "float[8]"
    np.testing.assert_allclose(spec.getattribute("chromaticities"), _metadata()["chromaticities"], rtol=1e-6)
    assert types["framesPerSecond"] == "rational" and spec.getattribute("framesPerSecond") == (24000, 1001)
    # OIIO calls EXR's capDate "DateTime".
    assert types["DateTime"] == "string" and spec.getattribute("DateTime") == "2026:03:14 15:09:26"
    for key, kind in (("version", "string"), ("shot", "string"), ("frame", "int"), ("spp", "int"),
                      ("seed", "int"), ("quality", "string"), ("renderSeconds", "float"),
                      ("gitCommit", "string"), ("objectIds", "string"), ("materialIds", "string")):
        assert types[f"facerender:{key}"] == kind, key
    assert spec.getattribute("facerender:frame") == 12
    assert spec.getattribute("facerender:renderSeconds") == 3.25
    assert spec.getattribute("facerender:objectIds") == "1=/Face/Head;2=/Face/EyeL;3=/Face/EyeR"
    assert image_io.parse_id_names(spec.getattribute("facerender:objectIds")) == OBJECT_NAMES
    assert image_io.parse_id_names(spec.getattribute("facerender:materialIds")) == MATERIAL_NAMES


def test_header_as_openexr_itself_reads_it(written):
    """The attribute names and types a non-OIIO reader (Nuke, OpenEXR's own
    library) sees: OIIO renames some attributes on the way in and out."""
    import OpenEXR
    from fractions import Fraction

    path, _, _ = written
    header = OpenEXR.File(str(path), header_only=True).header()
    assert header["capDate"] == "2026:03:14 15:09:26"
    assert header["framesPerSecond"] == Fraction(24000, 1001)
    assert len(header["chromaticities"]) == 8
    assert header["compression"] == OpenEXR.ZIP_COMPRESSION
    assert header["type"] == OpenEXR.scanlineimage
    assert header["facerender:frame"] == 12 and header["facerender:gitCommit"].endswith("+dirty")
    # Cryptomatte's attributes under the spec's own names (no prefix added by OIIO)
    key = cryptomatte.layer_key("CryptoObject")
    assert header[f"cryptomatte/{key}/name"] == "CryptoObject"
    assert header[f"cryptomatte/{key}/hash"] == "MurmurHash3_32"
    assert header[f"cryptomatte/{key}/conversion"] == "uint32_to_float32"
    assert set(json.loads(header[f"cryptomatte/{key}/manifest"])) == set(OBJECT_NAMES.values())


def test_unknown_values_are_omitted_and_float_rates_become_rationals(tmp_path):
    beauty, _ = _frame()
    path = write_exr_layers(tmp_path / "a.exr", beauty, {},
                            _metadata(**{"facerender:gitCommit": None, "framesPerSecond": 24.0}))
    _, layers, spec = read_exr_layers(path)
    assert layers == {} and tuple(spec.channelnames) == ("R", "G", "B", "A")
    assert spec.getattribute("facerender:gitCommit") is None
    assert spec.getattribute("framesPerSecond") == (24, 1)


def test_a_plain_rgba_exr_reads_as_beauty_without_layers(tmp_path):
    beauty, _ = _frame()
    path = image_io.write_exr(tmp_path / "plain.exr", beauty)
    got, layers, _ = read_exr_layers(path)
    np.testing.assert_array_equal(got, beauty)
    assert layers == {}


@pytest.mark.parametrize("key, value, error, match", [
    ("capDate", None, ValueError, "lacks required header attribute.*capDate"),
    ("capDate", "2026-03-14", ValueError, "capDate '2026-03-14' is not"),
    ("facerender:frame", "12", TypeError, "'facerender:frame' must be int"),
    ("facerender:spp", True, TypeError, "'facerender:spp' must be int"),
    ("chromaticities", (0.64, 0.33), ValueError, "chromaticities needs 8 floats"),
    ("framesPerSecond", (0, 1), ValueError, "framesPerSecond must be positive"),
    ("facerender:objectIds", {1: "a;b"}, ValueError, "without ';', '='"),
    ("custom", [1, 2], TypeError, "'custom': unsupported value type list"),
])
def test_bad_header_values_are_refused_naming_the_key(tmp_path, key, value, error, match):
    beauty, layers = _frame()
    with pytest.raises(error, match=match):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata(**{key: value}))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("layer", ["beauty", "albedo", "Z", "P", "uv", "blush"])
def test_non_finite_values_are_refused_naming_the_layer(tmp_path, layer):
    beauty, layers = _frame()
    target = beauty if layer == "beauty" else layers[layer]
    target.reshape(-1)[7] = np.nan if layer != "P" else np.inf
    with pytest.raises(ValueError, match=f"layer '{layer}' has 1 non-finite values"):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata())
    assert list(tmp_path.iterdir()) == []


def test_values_beyond_half_range_are_refused_naming_the_layer(tmp_path):
    # 1e5 would silently become +inf in a half channel; a float channel keeps it.
    beauty, layers = _frame()
    layers["P"][0, 0, 0] = 1e5
    write_exr_layers(tmp_path / "ok.exr", beauty, layers, _metadata())
    layers["albedo"][0, 0, 0] = 1e5
    with pytest.raises(ValueError, match="layer 'albedo' has values beyond half's range"):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata())


@pytest.mark.parametrize("layer, shape, match", [
    ("uv", (H, W, 3), r"layer 'uv' has shape \(24, 32, 3\), expected \(24, 32, 2\)"),
    ("Z", (H + 1, W), r"layer 'Z' has shape \(25, 32\), expected \(24, 32\)"),
    ("N", (W, H, 3), r"layer 'N' has shape \(32, 24, 3\), expected \(24, 32, 3\)"),
])
def test_shape_mismatch_is_refused_naming_the_layer(tmp_path, layer, shape, match):
    beauty, layers = _frame()
    layers[layer] = np.zeros(shape, np.float32)
    with pytest.raises(ValueError, match=match):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata())
    assert list(tmp_path.iterdir()) == []


def test_unknown_layer_is_refused_listing_the_known_ones(tmp_path):
    beauty, layers = _frame()
    layers["normals"] = layers.pop("N")
    with pytest.raises(ValueError, match=r"unknown layer\(s\) 'normals'; known layers: albedo, N, Z"):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata())


def test_id_layers_hold_named_whole_numbers(tmp_path):
    beauty, layers = _frame()
    bad = dict(layers, objectId=layers["objectId"] + 0.5)
    with pytest.raises(ValueError, match="layer 'objectId' must hold whole-number ids"):
        write_exr_layers(tmp_path / "a.exr", beauty, bad, _metadata())
    with pytest.raises(ValueError, match="layer 'materialId' has ids without a name.*: \\[2\\]"):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata(**{"facerender:materialIds": {1: "skin"}}))
    md = _metadata()
    del md["facerender:objectIds"]
    with pytest.raises(ValueError, match="layer 'objectId' needs metadata 'facerender:objectIds'"):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, md)
    assert list(tmp_path.iterdir()) == []


def test_cryptomatte_layers_need_the_specs_header_and_named_ids(tmp_path):
    beauty, layers = _frame()
    key = cryptomatte.layer_key("CryptoObject")
    with pytest.raises(ValueError, match="CryptoObject needs all of its layers.*got only CryptoObject00"):
        write_exr_layers(tmp_path / "a.exr", beauty, {"CryptoObject00": layers["CryptoObject00"]}, _metadata())
    md = _metadata()
    del md[f"cryptomatte/{key}/hash"]
    with pytest.raises(ValueError, match=f"header 'cryptomatte/{key}/hash' = 'MurmurHash3_32'"):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, md)
    with pytest.raises(ValueError, match="needs header .*manifest.*JSON object"):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata(**{f"cryptomatte/{key}/manifest": "[1"}))
    short = cryptomatte.header("CryptoObject", ["/Face/Head"])[f"cryptomatte/{key}/manifest"]
    with pytest.raises(ValueError, match="CryptoObject has ids not in its manifest"):
        write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata(**{f"cryptomatte/{key}/manifest": short}))
    over = dict(layers, CryptoObject01=layers["CryptoObject01"] + np.float32([0, 1, 0, 0]))
    with pytest.raises(ValueError, match="coverage must be >= 0 and sum to at most 1"):
        write_exr_layers(tmp_path / "a.exr", beauty, over, _metadata())
    assert list(tmp_path.iterdir()) == []


def test_truncated_file_is_detected(tmp_path):
    beauty, layers = _frame()
    path = write_exr_layers(tmp_path / "a.exr", beauty, layers, _metadata())
    assert image_is_complete(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert not image_is_complete(path)
    with pytest.raises(OSError):
        read_exr_layers(path)


def test_write_failure_leaves_nothing_behind(tmp_path):
    """A file-size limit standing in for a full disk: ImageWriteError, and no
    EXR or temporary file left in the folder."""
    import resource
    import signal

    out = tmp_path / "out"
    out.mkdir()
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(REPO / 'tests')!r})
        from test_exr_layers import _frame, _metadata
        from pipeline.output.image_io import ImageWriteError, write_exr_layers
        beauty, layers = _frame()
        try:
            write_exr_layers({str(out / 'a.exr')!r}, beauty, layers, _metadata())
        except ImageWriteError as exc:
            print("ImageWriteError:", exc)
            sys.exit(3)
    """)

    def limit_file_size():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))  # the frame is ~40 KB

    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO,
                          preexec_fn=limit_file_size, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "a.exr" in proc.stdout
    assert list(out.iterdir()) == []


# --- git_commit: on a throwaway repository, never the working checkout ---

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@example.com",
                    "-c", "commit.gpgsign=false", *args], check=True, capture_output=True, timeout=30)


@needs_git
def test_git_commit_of_a_checkout_clean_and_dirty(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    assert git_commit(repo) is None  # not a checkout
    _git(repo, "init", "-q")
    assert git_commit(repo) is None  # no commit yet
    (repo / ".gitignore").write_text("renders/\n")
    (repo / "a.py").write_text("x = 1\n")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "first")
    clean = git_commit(repo)
    assert clean is not None and len(clean) == 40 and int(clean, 16) >= 0
    (repo / "renders").mkdir()
    (repo / "renders" / "f.exr").write_bytes(b"x")
    assert git_commit(repo) == clean  # ignored output does not make the tree dirty
    (repo / "a.py").write_text("x = 2\n")
    assert git_commit(repo) == clean + "+dirty"
    (repo / "a.py").write_text("x = 1\n")
    (repo / "new.py").write_text("")
    assert git_commit(repo) == clean + "+dirty"  # an untracked, unignored file
    (repo / "sub").mkdir()
    assert git_commit(repo / "sub") is None  # inside a checkout, but not its top


def test_git_commit_is_none_without_git(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty folder: no git to run
    assert git_commit(REPO) is None
    assert os.environ["PATH"] == str(tmp_path)
