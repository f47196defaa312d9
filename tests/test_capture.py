"""`facerender import-capture`: a Live Link Face style CSV on the ICT character.

The tests write their own CSVs with a known performance (a smile ramp, a blink
and a head turn, at 30 fps timecode) and check the keys at frames, the
timecode → frame mapping (drop-frame, 30 → 24 fps), the rotations on the
evaluated rig, what is reported (clamping, unknown and missing columns), a
clear error for each malformed file, and one end-to-end import and render.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from pipeline.capture_shot import CaptureOptions, import_capture
from pipeline.cli import EXIT_BAD_INPUT, main
from pipeline.shot.data import ShotError
from rig.capture import (CAPTURE_MAP, HEAD_SHARE, NECK_SHARE, CaptureError, capture_keys, gaussian_smooth,
                         parse_timecode, read_capture, timecode_frames)

ARKIT_52 = [c for c, col in CAPTURE_MAP.items() if col.unit == "weight"]
ANGLES = [c for c, col in CAPTURE_MAP.items() if col.unit == "radians"]
HEADER = ["Timecode", "BlendShapeCount"] + list(CAPTURE_MAP)
ROWS = 90  # three seconds at 30 fps
TURN_DEG = 20.0


def _timecode(frame: int, rate: int = 30, start=(1, 2, 3, 20), sep=":") -> str:
    h, m, s, f = start
    n = ((h * 60 + m) * 60 + s) * rate + f + frame
    f, n = n % rate, n // rate
    s, n = n % 60, n // 60
    return f"{n // 60:02d}:{n % 60:02d}:{s:02d}{sep}{f:02d}"


def _smile(k):  # ramp 0 → 1 over rows 0..30, then held
    return min(k / 30, 1.0)


def _blink(k):  # a triangle peaking at row 45
    return max(0.0, 1.0 - abs(k - 45) / 3)


def _turn(k):  # radians: 0 → TURN_DEG over the take, linear in time
    return math.radians(TURN_DEG) * k / (ROWS - 1)


def performance_rows(n=ROWS):
    rows = []
    for k in range(n):
        v = dict.fromkeys(CAPTURE_MAP, 0.0)
        v["MouthSmileLeft"] = v["MouthSmileRight"] = _smile(k)
        v["EyeBlinkLeft"] = v["EyeBlinkRight"] = _blink(k)
        v["HeadYaw"] = _turn(k)
        rows.append([_timecode(k), "61"] + [f"{v[c]:.9g}" for c in CAPTURE_MAP])
    return rows


def write_csv(path, rows, header=HEADER, tail="\n"):
    path.write_text("\n".join(",".join(r) for r in [header] + rows) + tail, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def controls(ict_asset):
    from pxr import Usd

    from rig.controls import read_controls

    return read_controls(Usd.Stage.Open(str(ict_asset)), "/ICTFace", str(ict_asset))


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    return write_csv(tmp_path_factory.mktemp("capture") / "take.csv", performance_rows())


def _keys(path, controls, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return capture_keys(read_capture(path), controls, **kw)


# ----------------------------------------------------------------------------
# the mapping table
# ----------------------------------------------------------------------------

def test_the_table_has_every_live_link_face_column_and_ict_has_its_dofs(controls):
    assert len(ARKIT_52) == 52 and ANGLES == ["HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch",
                                              "LeftEyeRoll", "RightEyeYaw", "RightEyePitch", "RightEyeRoll"]
    targets = [d for col in CAPTURE_MAP.values() for d, _ in col.dofs]
    assert set(targets) <= set(controls.table.names)
    assert len(targets) == len(set(targets))  # no DOF is driven by two columns
    # every entry that is not one column to one DOF says why
    for name, col in CAPTURE_MAP.items():
        if len(col.dofs) != 1:
            assert col.why, name
    assert [d for d, _ in CAPTURE_MAP["CheekPuff"].dofs] == ["cheekPuff_L", "cheekPuff_R"]
    assert CAPTURE_MAP["TongueOut"].dofs == ()


def test_arkit_left_is_the_characters_left_on_ict(ict_asset):
    """ARKit's "Left" is the face's own left (+X on the ICT stage), and so is ICT's _L."""
    from rig.controls import load_rig

    rig = load_rig(ict_asset, rig="shapes")

    def points(**values):
        phi = rig.dofs.defaults()[None].copy()
        for n, v in values.items():
            phi[0, rig.dofs.index(n)] = v
        return rig.evaluate_pose(rig.pose_from_dofs(phi))[0].numpy()[0][0].astype(np.float64)

    rest = points()
    for shape in ("eyeBlink_L", "mouthSmile_L", "browOuterUp_L", "cheekPuff_L"):
        moved = np.linalg.norm(points(**{shape: 1.0}) - rest, axis=1)
        assert rest[moved > 0.3 * moved.max(), 0].mean() > 1.0, shape
    assert (points(jawLeft=1.0) - rest)[:, 0].sum() > 0  # the jaw moves toward +X


# ----------------------------------------------------------------------------
# keys, frames, timecodes
# ----------------------------------------------------------------------------

def test_keys_at_frames_same_rate(take, controls):
    k = _keys(take, controls, fps=30.0, start=1)
    assert k.rig == "shapes"  # the facs rig computes the shapes; shapes leaves them free
    np.testing.assert_array_equal(k.frames, np.arange(1, ROWS + 1))
    for side in "LR":
        np.testing.assert_allclose(k.keys[f"mouthSmile_{side}"][[0, 15, 30, 60]], [0, 0.5, 1, 1], atol=1e-6)
        np.testing.assert_allclose(k.keys[f"eyeBlink_{side}"][[41, 44, 45, 46, 49]], [0, 2 / 3, 1, 2 / 3, 0],
                                   atol=1e-6)
    yaw = np.degrees([_turn(i) for i in range(ROWS)])
    np.testing.assert_allclose(k.keys["headYaw"], HEAD_SHARE * yaw, atol=1e-4)
    np.testing.assert_allclose(k.keys["neckYaw"], NECK_SHARE * yaw, atol=1e-4)
    np.testing.assert_allclose(k.keys["headYaw"][-1] + k.keys["neckYaw"][-1], TURN_DEG, atol=1e-4)
    assert not np.any(k.keys["jawOpen"])
    assert "cheekRaiser_L" not in k.keys and "tongueOut" not in k.keys


def test_resampling_30_to_24_fps_and_start(take, controls):
    k = _keys(take, controls, fps=24.0, start=101)
    # 89 intervals of 1/30 s = 2.9667 s: frames at k/24 s up to 71/24 s
    np.testing.assert_array_equal(k.frames, np.arange(101, 101 + 72))
    t = np.arange(72) / 24
    np.testing.assert_allclose(k.keys["mouthSmile_L"], np.minimum(t, 1.0), atol=1e-6)  # the ramp is 1/s
    np.testing.assert_allclose(k.keys["headYaw"], HEAD_SHARE * TURN_DEG * t / ((ROWS - 1) / 30), atol=1e-4)
    # the blink's peak (row 45 = 1.5 s) falls on frame 36 exactly; its neighbours are interpolated
    np.testing.assert_allclose(k.keys["eyeBlink_L"][[35, 36, 37]], [1 - 1.25 / 3, 1, 1 - 1.25 / 3], atol=1e-6)


def test_timecode_parsing_and_frames():
    tc = parse_timecode("12:34:56:07.123")
    assert (tc.hours, tc.minutes, tc.seconds, tc.frames, tc.drop) == (12, 34, 56, 7, False)
    assert tc.fraction == pytest.approx(0.123)
    assert timecode_frames(parse_timecode("00:00:01:15.5"), 30) == 45.5
    assert timecode_frames(parse_timecode("00:00:01:15"), 60) == 75
    # drop-frame (29.97): frames ;00 and ;01 are skipped at each minute but every tenth
    df = [timecode_frames(parse_timecode(t), 30) for t in ("00:00:59;28", "00:00:59;29", "00:01:00;02",
                                                           "00:01:00;03")]
    assert df == [1798, 1799, 1800, 1801]
    assert timecode_frames(parse_timecode("00:10:00;00"), 30) == 17982  # ten minutes hold 9 · 2 fewer
    assert timecode_frames(parse_timecode("01:00:00;00"), 30) == 107892  # one hour of 29.97
    with pytest.raises(ValueError, match="skipped"):
        timecode_frames(parse_timecode("00:01:00;01"), 30)
    with pytest.raises(ValueError, match="does not exist"):
        timecode_frames(parse_timecode("00:00:00:30"), 30)
    for bad in ("1:2:3", "00:00:00:00:00", "00:61:00:00", "aa:bb:cc:dd", "00:00:00.00"):
        with pytest.raises(ValueError):
            parse_timecode(bad)


def test_drop_frame_capture_is_on_the_wall_clock(tmp_path, controls):
    """29.97 drop-frame across a minute: rows keep 1001/30000 s apart through the skipped labels."""
    labels = [f"00:00:59;{f:02d}" for f in range(20, 30)] + [f"00:01:00;{f:02d}" for f in range(2, 30)] \
        + [f"00:01:01;{f:02d}" for f in range(0, 12)]
    rows = [[t, "61"] + ["0"] * len(CAPTURE_MAP) for t in labels]
    cap = read_capture(write_csv(tmp_path / "df.csv", rows))
    assert cap.drop and cap.rate == pytest.approx(30000 / 1001)
    np.testing.assert_allclose(np.diff(cap.times), 1001 / 30000, rtol=1e-12)
    k = _keys(tmp_path / "df.csv", controls, fps=24.0)
    assert len(k.frames) == math.floor(49 * 1001 / 30000 * 24 + 1e-6) + 1


def test_timecode_rate_read_from_the_file_or_given(tmp_path):
    sixty = [[_timecode(k, rate=60), "61"] + ["0"] * len(CAPTURE_MAP) for k in range(90)]
    cap = read_capture(write_csv(tmp_path / "sixty.csv", sixty))
    assert cap.rate == 60 and cap.duration == pytest.approx(89 / 60)
    # a take inside one second of timecode says nothing of its rate: 30 is assumed, with a warning
    short = [[f"00:00:05:{f:02d}", "61"] + ["0"] * len(CAPTURE_MAP) for f in range(10)]
    with pytest.warns(UserWarning, match="assumed 30"):
        assert read_capture(write_csv(tmp_path / "short.csv", short)).rate == 30
    given = read_capture(tmp_path / "short.csv", 29.97)
    assert given.rate == pytest.approx(30000 / 1001) and given.duration == pytest.approx(9 * 1001 / 30000)
    with pytest.raises(ValueError, match="not one of"):
        read_capture(tmp_path / "short.csv", 31)


def test_smoothing_is_a_normalised_gaussian_over_time():
    t = np.arange(200) / 60.0
    step = (t >= t[100]).astype(np.float64)[:, None]
    sigma = 0.051  # 4σ = 12.24 samples: the cut falls between samples
    s = gaussian_smooth(t, step, sigma)[:, 0]
    assert np.all(np.diff(s) >= -1e-12) and s[0] == 0.0 and s[-1] == 1.0
    assert s[99] + s[100] == pytest.approx(1.0)  # symmetric about the step
    # interior samples equal a direct convolution with the truncated, normalised kernel
    offs = np.arange(-12, 13) / 60.0
    w = np.exp(-0.5 * (offs / sigma) ** 2)
    np.testing.assert_allclose(s[50:150], np.convolve(step[:, 0], w / w.sum(), mode="same")[50:150], atol=1e-12)
    const = np.full((50, 2), 0.3)
    np.testing.assert_allclose(gaussian_smooth(np.sort(np.random.default_rng(1).random(50)), const, 0.1), const)
    np.testing.assert_array_equal(gaussian_smooth(t, step, 0.0), step)


def test_smoothing_applies_before_resampling(take, controls):
    raw = _keys(take, controls, fps=30.0)
    smooth = _keys(take, controls, fps=30.0, smooth=0.05)
    assert smooth.keys["eyeBlink_L"].max() < 0.8 * raw.keys["eyeBlink_L"].max()
    assert smooth.keys["eyeBlink_L"].sum() == pytest.approx(raw.keys["eyeBlink_L"].sum(), rel=1e-3)
    np.testing.assert_allclose(smooth.keys["headYaw"][20:70], raw.keys["headYaw"][20:70], atol=1e-3)  # linear


# ----------------------------------------------------------------------------
# what is reported
# ----------------------------------------------------------------------------

def test_values_outside_0_1_are_clamped_and_counted_per_column(tmp_path, controls):
    rows = performance_rows(40)
    blink, jaw = HEADER.index("EyeBlinkLeft"), HEADER.index("JawOpen")
    for r in (3, 4, 5):
        rows[r][blink] = "1.25"
    for r in (10, 11):
        rows[r][jaw] = "-0.1"
    path = write_csv(tmp_path / "over.csv", rows)
    with pytest.warns(UserWarning) as caught:
        k = capture_keys(read_capture(path), controls, fps=30.0)
    assert k.clamped == {"EyeBlinkLeft": 3, "JawOpen": 2}
    text = " ".join(str(w.message) for w in caught)
    assert "EyeBlinkLeft 3 value(s)" in text and "JawOpen 2 value(s)" in text and str(path) in text
    assert k.keys["eyeBlink_L"].max() == 1.0 and k.keys["jawOpen"].min() == 0.0


def test_angles_beyond_a_dof_range_are_clamped_and_counted(tmp_path, controls):
    rows = performance_rows(10)
    yaw = HEADER.index("HeadYaw")
    rows[5][yaw] = f"{math.radians(100):.9g}"  # head 60 (range ±50), neck 40 (±40)
    with pytest.warns(UserWarning) as caught:
        k = capture_keys(read_capture(write_csv(tmp_path / "far.csv", rows)), controls, fps=30.0)
    assert any("headYaw 1 frame(s) to [-50, 50]" in str(w.message) for w in caught)
    assert k.clamped_dofs == {"headYaw": 1}
    assert k.keys["headYaw"][5] == 50 and k.keys["neckYaw"][5] == pytest.approx(40)


def test_unknown_and_missing_columns_are_listed_and_do_not_abort(tmp_path, controls):
    header = ["Timecode", "eyeBlinkLeft", "HeadYaw", "TongueOut", "Foo", "LeftEyeRoll"]  # ARKit's own case too
    rows = [[_timecode(k), f"{_blink(k + 42):.6g}", "0", "0.5", "x", "0"] for k in range(10)]
    path = write_csv(tmp_path / "few.csv", rows, header=header)
    with pytest.warns(UserWarning) as caught:
        k = capture_keys(read_capture(path), controls, fps=30.0)
    text = "\n".join(str(w.message) for w in caught)
    assert k.unknown == ("Foo",) and "unknown column(s), ignored: Foo" in text
    assert "BlendShapeCount" not in k.missing and "MouthSmileLeft" in k.missing and len(k.missing) == 61 - 4
    assert "column(s) missing" in text and "MouthSmileLeft" in text
    assert set(k.unmapped) == {"TongueOut", "LeftEyeRoll"} and "TongueOut (ICT has no tongue shape)" in text
    np.testing.assert_allclose(k.keys["eyeBlink_L"][[0, 3, 6]], [0, 1, 0], atol=1e-6)
    assert set(k.keys) == {"eyeBlink_L", "headYaw", "neckYaw"}


# ----------------------------------------------------------------------------
# malformed files
# ----------------------------------------------------------------------------

def _malformed(tmp_path, case):
    rows = performance_rows(6)
    header = list(HEADER)
    smile = HEADER.index("MouthSmileLeft")
    text = None
    if case == "ragged short":
        rows[2] = rows[2][:10]
    elif case == "ragged long":
        rows[3] = rows[3] + ["0"]
    elif case == "text":
        rows[1][smile] = "abc"
    elif case == "nan":
        rows[1][smile] = "nan"
    elif case == "empty cell":
        rows[4][smile] = " "
    elif case == "backwards":
        rows[3][0] = rows[1][0]
    elif case == "repeated":
        rows[3][0] = rows[2][0]
    elif case == "bad timecode":
        rows[2][0] = "00:00:xx:01"
    elif case == "mixed drop":
        rows[2][0] = rows[2][0][:8] + ";" + rows[2][0][9:]
    elif case == "no timecode":
        header[0] = "Time"
    elif case == "empty":
        text = ""
    elif case == "header only":
        text = ",".join(HEADER) + "\n"
    elif case == "duplicate column":
        header[5] = header[4]
    path = tmp_path / f"{case.replace(' ', '_')}.csv"
    if text is None:
        write_csv(path, rows, header=header)
    else:
        path.write_text(text)
    return path


# case -> (row (1-based line; the header is line 1), column)
MALFORMED = {
    "ragged short": (4, HEADER[10]),
    "ragged long": (5, f"#{len(HEADER) + 1} (past the header's last)"),
    "text": (3, "MouthSmileLeft"),
    "nan": (3, "MouthSmileLeft"),
    "empty cell": (6, "MouthSmileLeft"),
    "backwards": (5, "Timecode"),
    "repeated": (5, "Timecode"),
    "bad timecode": (4, "Timecode"),
    "mixed drop": (4, "Timecode"),
    "no timecode": (1, "Timecode"),
    "empty": (1, None),
    "header only": (1, None),
    "duplicate column": (1, HEADER[4]),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_a_malformed_file_names_the_row_and_the_column(tmp_path, case):
    path = _malformed(tmp_path, case)
    row, column = MALFORMED[case]
    with pytest.raises(CaptureError) as err:
        read_capture(path)
    assert (err.value.row, err.value.column) == (row, column)
    text = str(err.value)
    assert text.startswith(f"{path}: row {row}: ") and (column is None or repr(column) in text)


def test_a_malformed_file_exits_2_through_the_cli(tmp_path, ict_asset, capsys):
    path = _malformed(tmp_path, "text")
    out = tmp_path / "shot.usda"
    assert main(["-q", "import-capture", str(path), "--character", str(ict_asset), "-o", str(out)]) \
        == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert f"{path}: row 3: column 'MouthSmileLeft': holds 'abc'" in err
    assert not out.exists() and not list(tmp_path.glob(".shot*"))
    good = write_csv(tmp_path / "good.csv", performance_rows(10))
    for bad in (["--fps", "0"], ["--fps", "nan"], ["--fps", "1e6"], ["--smooth", "-1"]):
        assert main(["-q", "import-capture", str(good), "--character", str(ict_asset), "-o", str(out)] + bad) \
            == EXIT_BAD_INPUT, bad
    assert "at most 100000 frames a shot" in capsys.readouterr().err
    assert not out.exists()


# ----------------------------------------------------------------------------
# the shot: rotations on the evaluated rig, the file, render
# ----------------------------------------------------------------------------

def _kabsch(a, b):
    """The rotation R (3, 3) with b - mean(b) ≈ R (a - mean(a))."""
    u, _, vt = np.linalg.svd((a - a.mean(0)).T @ (b - b.mean(0)))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1, 1, d]) @ u.T


def _angles(R):
    """(yaw about +Y, pitch about +X, roll about +Z) degrees of a small rotation R."""
    return (math.degrees(math.atan2(R[0, 2], R[2, 2])), math.degrees(math.atan2(-R[1, 2], R[2, 2])),
            math.degrees(math.atan2(R[1, 0], R[0, 0])))


@pytest.fixture(scope="module")
def turns(ict_asset, tmp_path_factory):
    """A shot whose frames 2..6 each hold one angle: head yaw, pitch, roll; left eye yaw; right eye pitch."""
    poses = [{}, {"HeadYaw": 20}, {"HeadPitch": 15}, {"HeadRoll": 10}, {"LeftEyeYaw": 12}, {"RightEyePitch": 9}]
    rows = []
    for k, pose in enumerate(poses):
        v = dict.fromkeys(CAPTURE_MAP, 0.0) | {c: math.radians(d) for c, d in pose.items()}
        rows.append([_timecode(k), "61"] + [f"{v[c]:.9g}" for c in CAPTURE_MAP])
    folder = tmp_path_factory.mktemp("turns")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = import_capture(write_csv(folder / "turns.csv", rows), ict_asset, folder / "shots" / "turns.usda",
                                CaptureOptions(fps=30.0))
    return result


def test_head_and_eyes_turn_the_stated_way_by_the_captured_angle(turns):
    from rig.controls import load_rig

    rig = load_rig(turns.shot)
    assert rig.spec.name == "shapes"
    points = rig.evaluate(np.arange(1, 7, dtype=np.float64), "world")[0].numpy()[0].astype(np.float64)
    mesh = rig.character.meshes[0]
    rest = points[0]

    def rigid(joint):  # points bound to one joint only
        j = rig.joint_names.index(joint)
        return np.any((mesh.joint_indices == j) & (mesh.joint_weights > 0.999), axis=1)

    head, eye_l, eye_r = rigid("root/neck/head"), rigid("root/neck/head/eye_L"), rigid("root/neck/head/eye_R")
    assert head.sum() > 1000 and eye_l.sum() > 100 and eye_r.sum() > 100
    # head + neck together turn the head by the whole captured angle, about the stated axis
    np.testing.assert_allclose(_angles(_kabsch(rest[head], points[1][head])), (20, 0, 0), atol=0.05)
    np.testing.assert_allclose(_angles(_kabsch(rest[head], points[2][head])), (0, 15, 0), atol=0.05)
    np.testing.assert_allclose(_angles(_kabsch(rest[head], points[3][head])), (0, 0, 10), atol=0.05)
    np.testing.assert_allclose(_angles(_kabsch(rest[eye_l], points[4][eye_l])), (12, 0, 0), atol=0.05)
    np.testing.assert_allclose(_angles(_kabsch(rest[eye_r], points[5][eye_r])), (0, 9, 0), atol=0.05)
    # in words: +HeadYaw turns the face to the character's left (+X), +HeadPitch drops the chin,
    # +HeadRoll tips the top of the head to the character's right (-X), +eye yaw looks to +X
    nose = np.argmax(np.where(head, rest[:, 2], -np.inf))
    top = np.argmax(np.where(head, rest[:, 1], -np.inf))
    pupil = np.argmax(np.where(eye_l, rest[:, 2], -np.inf))
    assert points[1][nose, 0] - rest[nose, 0] > 1.0
    assert points[2][nose, 1] - rest[nose, 1] < -1.0
    assert points[3][top, 0] - rest[top, 0] < -1.0
    assert points[4][pupil, 0] - rest[pupil, 0] > 0.1
    assert np.abs(points[4][~eye_l] - rest[~eye_l]).max() < 1e-4  # the eye turns alone


def test_the_shot_file(turns, ict_asset):
    from pxr import Usd

    from pipeline.shot.reader import read_shot

    stage = Usd.Stage.Open(str(turns.shot))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, 6) == (turns.first, turns.last)
    assert stage.GetFramesPerSecond() == stage.GetTimeCodesPerSecond() == 30
    layer = stage.GetRootLayer()
    ref = layer.GetPrimAtPath("/Shot/Character").referenceList.prependedItems[0]
    assert ref.assetPath.startswith("../") and ref.primPath == "/ICTFace"  # relative to the shot's folder
    controls = stage.GetPrimAtPath("/Shot/Character/Controls")
    assert controls.GetAttribute("facerender:activeRig").Get() == "shapes"
    assert controls.GetAttribute("facerender:dof:headYaw").GetTimeSamples() == [1, 2, 3, 4, 5, 6]
    assert stage.GetPrimAtPath("/Shot/Camera") and stage.GetPrimAtPath("/Shot/Lights/Key")
    assert [p.name for p in turns.shot.parent.iterdir()] == ["turns.usda"]  # no temporary left
    shot = read_shot(turns.shot)
    assert list(shot.frames) == [1, 2, 3, 4, 5, 6]


@pytest.mark.slow
def test_cli_import_then_render_a_tiny_frame(take, ict_asset, tmp_path, capsys):
    from pipeline.output.image_io import read_image

    shot = tmp_path / "take.usda"
    with pytest.warns(UserWarning, match="TongueOut"):
        assert main(["-q", "import-capture", str(take), "--character", str(ict_asset), "-o", str(shot),
                     "--fps", "24", "--smooth", "0.02"]) == 0
    out, err = capsys.readouterr()
    assert f"wrote {shot} (frames 1-72 at 24 fps, rig 'shapes'" in out
    renders = tmp_path / "renders"
    assert main(["-q", "render", str(shot), "-o", str(renders), "--frames", "1", "--width", "64", "--height", "64",
                 "--spp", "2"]) == 0
    pixels, spec = read_image(renders / "take.0001.exr")
    assert (spec.width, spec.height) == (64, 64)
    alpha = pixels[..., list(spec.channelnames).index("A")]
    assert 0.05 < alpha.mean() < 0.9  # the head is in frame, and does not fill it


def test_a_character_already_keyed_through_another_rig_is_refused(take, tmp_path):
    emotions = Path(__file__).resolve().parents[1] / "scenes" / "emotions.usda"
    if not emotions.exists():
        pytest.skip("scenes/emotions.usda not authored")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ShotError, match="already keys .*rig 'shapes'"):
            import_capture(take, emotions, tmp_path / "shot.usda")
    assert not list(tmp_path.iterdir())
