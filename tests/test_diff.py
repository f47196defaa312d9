"""``facerender diff`` / ``bless`` on synthetic images written with OpenImageIO:
metrics against NumPy, the threshold rules, exit codes, sequences, config
files, AOV layers, JSON, the HTML report, the bless manifest, and the diff bench's pair.

No renders here (tests/test_golden.py renders); the whole file runs in a few seconds.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from pipeline.review import diff
from pipeline.review.bless import bless, main_bless
from pipeline.review.diff import (FAIL, MISMATCH, PASS, UNREADABLE, WARN, DiffError, compare, find_frames,
                                  load_config)
from pipeline.review.diff_cli import BAD_INPUT, main_diff
from pipeline.review.diff_report import write_report
from pipeline.review.references import MANIFEST_NAME, read_manifest

RGBA = ("R", "G", "B", "A")


def write(path: Path, pixels: np.ndarray, channels=RGBA, fmt: str = "half", attrs: dict | None = None,
          origin: tuple[int, int] = (0, 0)) -> Path:
    """Write (H, W, C) float pixels as an EXR (ZIP) with these channel names and header attributes."""
    pixels = np.ascontiguousarray(pixels, dtype=np.float32)
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.channelnames = tuple(channels)
    spec.x, spec.y = origin
    spec.full_x, spec.full_y = origin
    spec.attribute("compression", "zip")
    for k, v in (attrs or {}).items():
        spec.attribute(k, v)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(pixels), out.geterror()
    out.close()
    return path


def face(h: int = 64, w: int = 64, seed: int = 0) -> np.ndarray:
    """A smooth RGBA image with values like a render's (0.05..0.3)."""
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    rgb = np.stack([0.1 + 0.2 * x, 0.08 + 0.1 * y, 0.05 + 0.05 * x * y], axis=-1)
    rgb += np.random.default_rng(seed).normal(0.0, 0.002, rgb.shape)
    return np.concatenate([rgb, np.ones((h, w, 1))], axis=-1).astype(np.float32)


def half(a: np.ndarray) -> np.ndarray:
    return a.astype(np.float16).astype(np.float32)


# ----------------------------------------------------------------- metrics


def test_identical_images_pass_exactly(tmp_path):
    img = face()
    r = compare(write(tmp_path / "a.exr", img), write(tmp_path / "b.exr", img))
    (fr,) = r.frames
    (s,) = fr.sets
    assert r.code == PASS and s.name == "beauty" and s.channels == RGBA
    assert s.mean == 0 and s.rms == 0 and s.max_error == 0 and s.psnr is None and s.flip_mean == 0


def test_metrics_match_numpy(tmp_path):
    a = half(face())
    b = a.copy()
    b[..., :3] += np.random.default_rng(1).uniform(-0.01, 0.01, b[..., :3].shape)
    b[3, 5, 1] += 0.5  # the worst pixel: x = 5, y = 3, channel G
    b = half(b)
    r = compare(write(tmp_path / "a.exr", a), write(tmp_path / "b.exr", b), {"pool": 1})
    (s,) = r.frames[0].sets
    d = np.abs(a - b)
    assert s.mean == pytest.approx(d.mean(), rel=1e-4)
    assert s.rms == pytest.approx(np.sqrt((d ** 2).mean()), rel=1e-4)
    assert s.psnr == pytest.approx(20 * math.log10(1.0 / np.sqrt((d ** 2).mean())), abs=0.01)
    assert s.max_error == pytest.approx(d.max(), rel=1e-6)
    assert s.max_pixel == (5, 3, "G")
    over = (d > diff.DEFAULT_THRESHOLDS.fail).any(axis=-1)
    assert s.cells == s.pixels == 64 * 64 and s.cells_over_fail == s.pixels_over_fail == int(over.sum())
    assert 0 < s.flip_mean < s.flip_max <= 1


def test_pooling_separates_noise_from_a_real_shift(tmp_path):
    """Zero-mean per-pixel noise much larger than `fail` passes once pooled; a
    uniform shift smaller than the noise fails. With pool = 1 (idiff's per-pixel
    rule) the noise fails."""
    rng = np.random.default_rng(2)
    a = face(128, 128)
    noisy = a.copy()
    noisy[..., :3] += rng.normal(0.0, 0.02, a[..., :3].shape)  # 3x the fail threshold per pixel
    shifted = a.copy()
    shifted[..., :3] *= 0.95  # a 5 % albedo-like change: 0.004..0.015
    pa, pn, ps = (write(tmp_path / f"{n}.exr", x) for n, x in (("a", a), ("n", noisy), ("s", shifted)))
    assert compare(pa, pn).code == PASS
    assert compare(pa, pn, {"pool": 1}).code == FAIL
    assert compare(pa, ps).code == FAIL


@pytest.mark.parametrize("changes,thresholds,expected", [
    # 2 of 4096 pixels over fail (0.006), by 0.02
    ({(1, 1): 0.02, (9, 9): 0.02}, {"pool": 1}, FAIL),
    # allowed failures still warn (warnpercent 0): the frame is not silently clean
    ({(1, 1): 0.02, (9, 9): 0.02}, {"pool": 1, "failpercent": 0.1}, WARN),  # 0.05 % fail, 0.1 % allowed
    ({(1, 1): 0.02, (9, 9): 0.02}, {"pool": 1, "failpercent": 0.1, "warnpercent": 0.1}, PASS),
    ({(1, 1): 0.02, (9, 9): 0.02}, {"pool": 1, "allowfailures": 2}, WARN),
    ({(1, 1): 0.02, (9, 9): 0.02}, {"pool": 1, "allowfailures": 1}, FAIL),
    ({(1, 1): 0.5, (9, 9): 0.02}, {"pool": 1, "failpercent": 1, "hardfail": 0.1}, FAIL),
    ({(1, 1): 0.5, (9, 9): 0.02}, {"pool": 1, "failpercent": 1, "hardfail": 0.1, "allowfailures": 2}, WARN),
    # over warn (0.004) but under fail: a warning, exit 1
    ({(1, 1): 0.005}, {"pool": 1}, WARN),
    ({(1, 1): 0.005}, {"pool": 1, "warnpercent": 1}, PASS),
    ({(1, 1): 0.005}, {"pool": 1, "warnpercent": 1, "hardwarn": 0.0045}, WARN),
    # relative: 0.02 over a value of ~0.1 is 20 %
    ({(1, 1): 0.02}, {"pool": 1, "failrelative": 0.5, "warnrelative": 0.5}, PASS),
    ({(1, 1): 0.02}, {"pool": 1, "failrelative": 0.1}, FAIL),
])
def test_threshold_rules(tmp_path, changes, thresholds, expected):
    a = half(face(seed=3))
    b = a.copy()
    for (y, x), delta in changes.items():
        b[y, x, 0] += delta
    r = compare(write(tmp_path / "a.exr", a), write(tmp_path / "b.exr", half(b)), thresholds, flip=False)
    assert r.code == expected, diff.format_table(r)


def test_flip_thresholds(tmp_path):
    a = face()
    b = a * 1.3
    pa, pb = write(tmp_path / "a.exr", a), write(tmp_path / "b.exr", b)
    flip = compare(pa, pb).frames[0].sets[0].flip_mean
    assert flip > 0.01
    assert compare(pa, pb, {"fail": 1, "warn": 1}).code == PASS
    assert compare(pa, pb, {"fail": 1, "warn": 1, "flipwarn": flip / 2}).code == WARN
    assert compare(pa, pb, {"fail": 1, "warn": 1, "flipfail": flip / 2}).code == FAIL


def test_flip_modes(tmp_path, monkeypatch):
    """'auto' skips FLIP (the slow metric) only for large frames that pass."""
    monkeypatch.setattr(diff, "FLIP_AUTO_PIXELS", 100)  # make 64x64 "large"
    a = face()
    pa, same, worse = (write(tmp_path / f"{n}.exr", x) for n, x in (("a", a), ("s", a), ("w", a * 1.2)))
    flip_of = lambda b, **kw: compare(pa, b, **kw).frames[0].sets[0].flip_mean  # noqa: E731
    assert flip_of(same) is None and flip_of(worse) > 0
    assert flip_of(same, flip="all") == 0 and flip_of(worse, flip="none") is None
    assert flip_of(same, thresholds={"flipfail": 0.5}) == 0
    with pytest.raises(DiffError, match="FLIP mode 'some'"):
        compare(pa, same, flip="some")


# ----------------------------------------------------------------- exit codes 3 and 4


def test_size_channel_and_window_mismatch_exit_3(tmp_path, capsys):
    a = write(tmp_path / "a.exr", face(64, 64))
    assert main_diff([str(a), str(write(tmp_path / "small.exr", face(64, 32))), "-q"]) == MISMATCH
    rgb = write(tmp_path / "rgb.exr", face()[..., :3], channels=("R", "G", "B"))
    assert main_diff([str(a), str(rgb)]) == MISMATCH
    assert "channels differ" in capsys.readouterr().out
    moved = write(tmp_path / "moved.exr", face(), origin=(4, 0))
    r = compare(a, moved)
    assert r.code == MISMATCH and "window differs" in r.frames[0].message


def test_truncated_and_missing_files_exit_4(tmp_path, capsys):
    a = write(tmp_path / "a.exr", face(256, 256, seed=4))
    data = a.read_bytes()
    cut = tmp_path / "cut.exr"
    cut.write_bytes(data[: len(data) // 2])
    assert main_diff([str(a), str(cut)]) == UNREADABLE
    out = capsys.readouterr().out
    assert "cut.exr" in out and "UNREADABLE" in out
    assert main_diff([str(a), str(tmp_path / "nope.exr")]) == UNREADABLE
    assert "nope.exr" in capsys.readouterr().err
    garbage = tmp_path / "garbage.exr"
    garbage.write_bytes(b"not an image at all")
    assert main_diff([str(garbage), str(a)]) == UNREADABLE


# ----------------------------------------------------------------- sequences


def test_sequences_match_by_frame_and_report_missing_frames(tmp_path):
    base = face()
    for f in (1, 2, 3, 5):
        write(tmp_path / "ref" / f"shot.{f:04d}.exr", base)
    for f in (1, 2, 3, 4):
        img = base.copy()
        if f == 2:
            img[..., :3] *= 0.9  # frame 2 really changed
        write(tmp_path / "new" / f"take2.{f:04d}.exr", img)
        (tmp_path / "new" / f"take2.{f:04d}.png").write_bytes(b"preview")  # previews beside EXRs are ignored
    r = compare(tmp_path / "ref", tmp_path / "new" / "take2.####.exr", jobs=2)
    assert r.code == FAIL
    assert r.missing_in_a == [4] and r.missing_in_b == [5]
    # Worst first: frames that could not be compared, then the failing one, then passes.
    assert [f.frame for f in r.frames] == [4, 5, 2, 1, 3]
    assert {f.frame: f.code for f in r.frames} == {1: PASS, 2: FAIL, 3: PASS, 4: FAIL, 5: FAIL}
    table = diff.format_table(r)
    assert "missing in A: 0004" in table and "missing in B: 0005" in table
    assert table.index("  0002 ") < table.index("  0001 ")  # worst first


@pytest.mark.parametrize("pattern", ["s.####.exr", "s.#.exr", "s.%04d.exr", "s.@@@@.exr"])
def test_pattern_syntaxes(tmp_path, pattern):
    for f in (7, 8):
        write(tmp_path / f"s.{f:04d}.exr", face())
    write(tmp_path / "other.0007.exr", face())
    src = find_frames(tmp_path / pattern)
    assert sorted(src.frames) == [7, 8] and all(p.name.startswith("s.") for p in src.frames.values())


def test_folder_with_two_sequences_is_an_error(tmp_path):
    write(tmp_path / "a.0001.exr", face())
    write(tmp_path / "b.0001.exr", face())
    with pytest.raises(DiffError, match=r"several sequences \(a\.####\.exr, b\.####\.exr\)"):
        find_frames(tmp_path)


# ----------------------------------------------------------------- config, layers, settings


def test_threshold_config_beside_the_references(tmp_path, capsys):
    a = face()
    b = a.copy()
    b[..., 0] += 0.01
    ref = write(tmp_path / "ref" / "x.0001.exr", a)
    new = write(tmp_path / "new" / "x.0001.exr", b)
    assert compare(ref, new).code == FAIL
    (tmp_path / "ref" / "thresholds.toml").write_text("fail = 0.02  # looser\nwarn = 0.015\n")
    r = compare(tmp_path / "ref", tmp_path / "new")
    assert r.code == PASS and r.config.path == tmp_path / "ref" / "thresholds.toml"
    # The call wins over the file.
    assert main_diff([str(tmp_path / "ref"), str(tmp_path / "new"), "--fail", "0.005", "-q"]) == FAIL
    (tmp_path / "ref" / "thresholds.toml").write_text("fial = 0.02\n")
    with pytest.raises(DiffError, match=r"thresholds\.toml: unknown key 'fial'"):
        compare(tmp_path / "ref", tmp_path / "new")
    # a comparison that could not run is not "the images differ" (2): 5, as a usage error
    assert main_diff([str(tmp_path / "ref"), str(tmp_path / "new")]) == BAD_INPUT
    assert "unknown key 'fial'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main_diff([str(tmp_path / "ref"), str(tmp_path / "new"), "--fial", "0.1"])
    assert exit_info.value.code == BAD_INPUT and "--fial" in capsys.readouterr().err
    (tmp_path / "ref" / "thresholds.toml").write_text("fail = -1\n")
    with pytest.raises(DiffError, match=r"thresholds\.toml: threshold fail = -1"):
        load_config(tmp_path / "ref" / "thresholds.toml")


def test_aov_layers_are_compared_by_name(tmp_path):
    names = RGBA + ("diffuse.R", "diffuse.G", "diffuse.B", "depth.Z")
    a = np.concatenate([face(), face()[..., :3] * 0.5, np.full((64, 64, 1), 80.0)], axis=-1)
    b = a.copy()
    b[..., 4] *= 0.8  # only the diffuse layer's R changes
    b[..., 7] += 0.5  # depth moves by 0.5 cm
    pa = write(tmp_path / "a.exr", a, names, fmt="float")
    # B stores its channels in another order: matched by name, not position.
    order = [7, 4, 5, 6, 0, 1, 2, 3]
    pb = write(tmp_path / "b.exr", b[..., order], [names[i] for i in order], fmt="float")
    r = compare(pa, pb)
    sets = {s.name: s for s in r.frames[0].sets}
    assert set(sets) == {"beauty", "diffuse", "depth"}
    assert sets["beauty"].code == PASS and sets["beauty"].max_error == 0
    assert sets["diffuse"].code == FAIL and sets["diffuse"].max_pixel[2] == "diffuse.R"
    assert sets["depth"].code == FAIL and sets["depth"].flip_mean is None
    (tmp_path / "thresholds.toml").write_text("[layers.depth]\nfail = 1.0\nwarn = 1.0\n")
    sets = {s.name: s for s in compare(pa, pb).frames[0].sets}
    assert sets["depth"].code == PASS and sets["diffuse"].code == FAIL


def test_settings_that_differ_are_reported(tmp_path):
    img = face()
    a = write(tmp_path / "a.exr", img, attrs={"facerender:spp": 128, "facerender:seed": 1})
    b = write(tmp_path / "b.exr", img, attrs={"facerender:spp": 16, "facerender:seed": 1})
    (fr,) = compare(a, b).frames
    assert fr.notes == ["facerender:spp: reference 128, test 16"]


# ----------------------------------------------------------------- output


def test_json_output(tmp_path, capsys):
    a = write(tmp_path / "a.0001.exr", face())
    b = write(tmp_path / "b.0001.exr", face() * 1.2)
    assert main_diff([str(a), str(b), "--json"]) == FAIL
    data = json.loads(capsys.readouterr().out)
    assert data["code"] == 2 and data["status"] == "FAIL" and data["counts"]["FAIL"] == 1
    (fr,) = data["frames"]
    assert fr["frame"] == 1 and fr["sets"][0]["name"] == "beauty"
    assert set(fr["sets"][0]) >= {"mean", "rms", "psnr", "max_error", "max_pixel", "fail_fraction",
                                  "warn_fraction", "flip_mean", "pixels", "pixels_over_fail"}
    assert data["thresholds"]["hardfail"] is None  # infinity is written as null
    out = tmp_path / "r.json"
    assert main_diff([str(a), str(b), "--json", str(out), "-q"]) == FAIL
    assert json.loads(out.read_text())["code"] == 2


def test_html_report(tmp_path):
    base = face(32, 48)
    for f in (1, 2):
        write(tmp_path / "a" / f"s.{f:04d}.exr", base)
    write(tmp_path / "b" / "s.0001.exr", base)
    write(tmp_path / "b" / "s.0002.exr", base * 1.2)
    write(tmp_path / "b" / "s.0003.exr", base)
    r = compare(tmp_path / "a", tmp_path / "b")
    index = write_report(r, tmp_path / "report")
    page = index.read_text()
    assert page.index("id='f0002'") < page.index("id='f0001'")  # worst first
    assert "frame missing in the reference (A)" in page and "classList.toggle('swap')" in page
    for kind in ("a", "b", "diff", "gate", "flip"):
        png = tmp_path / "report" / "frames" / f"0002_{kind}.png"
        assert f"frames/0002_{kind}.png" in page
        spec = oiio.ImageInput.open(str(png)).spec()
        assert (spec.width, spec.height, spec.nchannels) == (48, 32, 3)
    # Display transform: the A image is the sRGB encoding of the linear pixels.
    shown = oiio.ImageBuf(str(tmp_path / "report" / "frames" / "0001_a.png")).get_pixels(oiio.UINT8)
    from shading.colour import linear_to_display

    np.testing.assert_array_equal(shown, linear_to_display(half(base)[..., :3]))
    assert not [p for p in (tmp_path / "report").rglob(".*")], "temporary files left behind"


# ----------------------------------------------------------------- bless


def test_bless_manifest_and_checks(tmp_path, capsys):
    attrs = {"facerender:spp": 64, "facerender:seed": 5, "facerender:shot": "/x/shot.usda"}
    for f in (1, 2):
        write(tmp_path / "renders" / f"shot.{f:04d}.exr", face(seed=f), attrs=dict(attrs, **{"facerender:frame": f}))
    refs = tmp_path / "refs"
    assert main_bless([str(tmp_path / "renders"), str(refs), "--note", "first look", "-q"]) == 0
    m = read_manifest(refs / MANIFEST_NAME)
    entry = m["frames"]["shot.0001.exr"]
    assert entry["frame"] == 1 and entry["width"] == 64 and entry["format"] == "half"
    assert entry["settings"]["facerender:spp"] == 64 and entry["settings"]["facerender:seed"] == 5
    assert len(entry["sha256"]) == 64 and m["note"] == "first look" and m["versions"]["OpenImageIO"]
    assert compare(refs, tmp_path / "renders").code == PASS

    # A reference edited after blessing is refused, not trusted.
    write(refs / "shot.0002.exr", face(seed=99), attrs=attrs)
    r = compare(refs, tmp_path / "renders")
    assert r.code == UNREADABLE and "changed since it was blessed" in r.frames[0].message

    # A truncated render cannot be blessed; nothing is copied.
    bad = tmp_path / "bad" / "shot.0003.exr"
    bad.parent.mkdir()
    data = (tmp_path / "renders" / "shot.0001.exr").read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    assert main_bless([str(bad), str(tmp_path / "refs2")]) == UNREADABLE
    assert "shot.0003.exr" in capsys.readouterr().err and not (tmp_path / "refs2" / "shot.0003.exr").exists()

    # Re-blessing identical pixels keeps the blessed file, even if its header differs.
    bless(tmp_path / "renders", refs)  # re-copies 0002: its file no longer has the blessed checksum
    assert compare(refs, tmp_path / "renders").code == PASS
    sums = {k: v["sha256"] for k, v in read_manifest(refs / MANIFEST_NAME)["frames"].items()}
    write(tmp_path / "renders" / "shot.0001.exr", face(seed=1), attrs=dict(attrs, **{"facerender:spp": 65}))
    bless(tmp_path / "renders", refs)
    assert {k: v["sha256"] for k, v in read_manifest(refs / MANIFEST_NAME)["frames"].items()} == sums
    bless(tmp_path / "renders", refs, replace_identical=True)
    assert read_manifest(refs / MANIFEST_NAME)["frames"]["shot.0001.exr"]["sha256"] != sums["shot.0001.exr"]

    # --replace drops frames that are not in this bless.
    bless(tmp_path / "renders" / "shot.0001.exr", refs, replace=True)
    assert sorted(read_manifest(refs / MANIFEST_NAME)["frames"]) == ["shot.0001.exr"]
    assert not (refs / "shot.0002.exr").exists()


# ----------------------------------------------------------------- the bench's pair


def test_bench_diff_pair_agrees_with_oiio_compare(tmp_path):
    """``facerender bench diff`` times our frame comparison beside OIIO's ``compare`` (idiff's work)
    on the same pair (the timing lives in the bench, not here): both must measure the same
    differences, or the bench compares unlike work. Mean, RMS and maximum error of the RGBA set
    agree with OIIO's to float rounding, and the per-cell table covers the frame."""
    from pipeline.bench import bench_diff

    pa, pb = bench_diff.write_pair(tmp_path, 320, 180)
    _, ours = bench_diff.time_project(pa, pb)
    _, peer = bench_diff.time_oiio(pa, pb)
    (rgba,) = ours.sets
    assert rgba.cells == 20 * 12  # 16-pixel cells
    assert rgba.mean == pytest.approx(peer.meanerror, rel=1e-4)
    assert rgba.rms == pytest.approx(peer.rms_error, rel=1e-4)
    assert rgba.max_error == pytest.approx(peer.maxerror, rel=1e-4)
    assert rgba.rms == pytest.approx(0.01, rel=0.05)  # the noise B carries (half rounding aside)


def test_bench_diff_cli_prints_both_sides(capsys):
    from pipeline.cli import main

    assert main(["bench", "diff", "--size", "64x32", "--repeats", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["size"] == [64, 32] and out["project_s"] > 0 and out["oiio_s"] > 0
    assert out["ratio"] == pytest.approx(out["project_s"] / out["oiio_s"])


# ----------------------------------------------------------------- non-finite pixels


@pytest.mark.parametrize("case", ["all NaN in B", "a few NaN in B", "inf in A"])
def test_nan_or_inf_in_either_image_fails_and_is_reported(tmp_path, capsys, case):
    """An image of NaNs compares as 'no difference' (NaN > threshold is false): it must fail."""
    ref, test = face(), face()
    side, channel, count = {"all NaN in B": ("B (test)", "R", 64 * 64), "a few NaN in B": ("B (test)", "G", 3),
                            "inf in A": ("A (reference)", "B", 2)}[case]
    if case == "all NaN in B":
        test[...] = np.nan
    elif case == "a few NaN in B":
        test[[1, 5, 9], [2, 2, 2], 1] = np.nan
    else:
        ref[[0, 63], [0, 63], 2] = np.inf
    a, b = write(tmp_path / "a.exr", ref, fmt="float"), write(tmp_path / "b.exr", test, fmt="float")
    report = tmp_path / "report.json"
    assert main_diff([str(a), str(b), "--json", str(report), "--html", str(tmp_path / "html")]) == FAIL
    out = capsys.readouterr().out
    assert f"non-finite (NaN/inf) pixels: {side} {channel} {count}" in out, out
    data = json.loads(report.read_text())  # valid JSON: no bare NaN
    sets = data["frames"][0]["sets"]
    assert data["code"] == FAIL and sets[0]["nonfinite"][side[0].lower()][channel] == count, sets[0]
    assert "non-finite" in data["frames"][0]["message"]
    assert f"{side} {channel} {count}" in (tmp_path / "html" / "index.html").read_text()


@pytest.mark.parametrize("text, named", [
    ("[]", "holds list []"),
    ('{"format": "other/1", "frames": {}}', 'format is "other/1"'),
    ('{"format": "%s", "frames": null}', "frames is null, expected an object"),
])
def test_a_bad_bless_manifest_says_what_it_found(tmp_path, text, named):
    from pipeline.review.references import MANIFEST_FORMAT, read_manifest

    path = tmp_path / "manifest.json"
    path.write_text(text.replace("%s", MANIFEST_FORMAT))
    with pytest.raises(DiffError) as info:
        read_manifest(path)
    assert str(path) in str(info.value) and named in str(info.value)
    assert f"format is \"{MANIFEST_FORMAT}\"" not in str(info.value)  # never "format is X" for the right X
