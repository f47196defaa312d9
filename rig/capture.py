"""Performance capture in: a Live Link Face style CSV → keys on a character's DOFs.

Phone face-capture apps (Epic's Live Link Face, on ARKit) record one row per
captured frame: a ``Timecode``, a ``BlendShapeCount``, the 52 ARKit blend-shape
coefficients (``EyeBlinkLeft`` … ``TongueOut``, 0..1) and nine angles
(``HeadYaw HeadPitch HeadRoll``, ``LeftEye…``/``RightEye…`` ``Yaw Pitch Roll``).
ICT FaceKit's expression shapes carry ARKit's names in ICT style
(``eyeBlink_L``), so a capture keys the character's shapes almost one to one.

The order of operations (:func:`read_capture`, then :func:`capture_keys`):

1. **read**: the header names the columns (matched ignoring case, so ARKit's own
   ``eyeBlinkLeft`` spelling works too); every row is checked (its field count,
   every number column a finite decimal number, the timecode well formed and
   later than the row before). A bad file is a :class:`CaptureError` naming
   the file, the row (1-based, as a text editor counts lines) and the column.
2. **time**: each timecode becomes seconds from the first row (:func:`timecode_frames`):
   ``HH:MM:SS:FF`` with an optional sub-frame fraction (``…:07.5`` is half-way
   to frame 8); ``;`` before the frames marks SMPTE drop-frame (29.97 or 59.94:
   frame numbers 00 and 01 (00–03 at 59.94) are skipped at each minute except
   every tenth, so the timecode keeps to the wall clock). The timecode's rate
   is the one given (``--timecode-rate``), else read from the file: the
   smallest standard rate above the largest frame number seen at a change of
   second (30, with a warning, when the take never crosses one).
3. **clamp**: coefficients outside [0, 1] are clamped (a warning counts them per column).
4. **angles**: radians → degrees (the convention below).
5. **smooth** (optional): a Gaussian of σ ``smooth`` seconds over the sample
   *times* (normalised weights, so uneven spacing and the ends of the take need
   no padding; cut at 4σ), before resampling so that no resampled frame
   aliases capture jitter.
6. **resample**: linear interpolation onto the shot's frame times ``k / fps``,
   k = 0 … ⌊duration · fps⌋, keyed on frames ``start + k``.
7. **map**: each column drives the DOFs :data:`CAPTURE_MAP` gives it (value × gain,
   summed where several columns meet one DOF), clamped to the DOF's range
   (a warning counts the frames clamped per DOF).

Which rig: a capture keys blend shapes and joints directly, so it needs a rig
that leaves them free. :func:`capture_rig` picks, of the character's rigs, the
one where most of the mapped DOFs are free inputs (the active rig on a tie).
On ICT that is ``shapes`` (every shape and the ten joint DOFs, no expressions):
the default ``facs`` rig computes the shapes from AUs and emotions, and keys on
them would be refused. Columns whose DOFs the character lacks, or the chosen rig
computes, are reported and skipped; so are unknown columns, and missing ones
(their DOFs keep their defaults). None of that aborts the import.

Conventions. ARKit's face frame has +X at the face's own left, +Y up and +Z
out of the face, which are the ICT stage's axes; "Left" in an ARKit name is
the face's own left, and so is ICT's ``_L`` (+X, checked on the asset's
geometry in ``tests/test_capture.py``), so sides map one to one. The sources
this was written from do not state the signs of Live Link Face's angles;
facerender takes them as right-handed turns about those axes, which are also
the ICT joint DOFs' axes (gain +1, checked on the evaluated rig in the tests):

==================  ====================================================  =============
column              positive value (right-handed, about the axis)          DOFs
==================  ====================================================  =============
``HeadYaw``         about +Y: the face turns to the character's left       head 60 %, neck 40 %
``HeadPitch``       about +X: the chin goes down (a nod)                   head 60 %, neck 40 %
``HeadRoll``        about +Z: the top of the head tips to the character's  head 60 %, neck 40 %
                    right
``*EyeYaw``         about +Y: the eye looks to the character's left        the eye's yaw
``*EyePitch``       about +X: the eye looks down                           the eye's pitch
==================  ====================================================  =============

The angle columns are taken as **radians** (as Live Link Face is said to write
them; unconfirmed, like the signs) and keyed in degrees, the ``rotate`` DOFs' unit. The head/neck split is the one
:data:`rig.facs.JOINT_UNITS` uses for a FACS head turn, so a captured turn and an
AU51 turn bend the neck alike. Eye roll has no DOF (an eyeball's roll about its
own gaze barely shows); those columns are reported as unmapped. Should a take
turn the wrong way (an app writing the other sign or another unit),
:data:`CAPTURE_MAP`'s gains and :data:`DEGREES_PER_UNIT` are the one place to change.

Pure numpy after the CSV is read; no pxr here (:mod:`pipeline.capture_shot`
writes the shot).
"""

from __future__ import annotations

import csv
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .dof import suggest

TIMECODE = "Timecode"
BLEND_SHAPE_COUNT = "BlendShapeCount"
HEAD_SHARE, NECK_SHARE = 0.6, 0.4


@dataclass(frozen=True)
class Column:
    """How one capture column drives DOFs.

    unit: ``"weight"`` (an ARKit coefficient, clamped to [0, 1]) or ``"radians"``
    (an angle, keyed in degrees). dofs: (DOF name, gain) pairs: the DOF gets
    gain × value (× :data:`DEGREES_PER_UNIT` for angles); empty: the character
    has nothing for it. why: the reason, for an entry that is not one to one.
    """

    unit: str
    dofs: tuple[tuple[str, float], ...]
    why: str = ""


def _w(*dofs: str, why: str = "") -> Column:
    return Column("weight", tuple((d, 1.0) for d in dofs), why)


def _head(axis: str) -> Column:
    return Column("radians", ((f"head{axis}", HEAD_SHARE), (f"neck{axis}", NECK_SHARE)),
                  "split 60/40 between the head and neck joints, as rig/facs.py splits AU51-56")


#: Every column a Live Link Face CSV has (bar Timecode and BlendShapeCount), in its order.
CAPTURE_MAP: dict[str, Column] = {
    "EyeBlinkLeft": _w("eyeBlink_L"),
    "EyeLookDownLeft": _w("eyeLookDown_L", why="ICT's eyeLook* shapes move the lids only; the eye "
                                               "joint turns from LeftEyePitch/Yaw, so nothing doubles up"),
    "EyeLookInLeft": _w("eyeLookIn_L"),
    "EyeLookOutLeft": _w("eyeLookOut_L"),
    "EyeLookUpLeft": _w("eyeLookUp_L"),
    "EyeSquintLeft": _w("eyeSquint_L"),
    "EyeWideLeft": _w("eyeWide_L"),
    "EyeBlinkRight": _w("eyeBlink_R"),
    "EyeLookDownRight": _w("eyeLookDown_R"),
    "EyeLookInRight": _w("eyeLookIn_R"),
    "EyeLookOutRight": _w("eyeLookOut_R"),
    "EyeLookUpRight": _w("eyeLookUp_R"),
    "EyeSquintRight": _w("eyeSquint_R"),
    "EyeWideRight": _w("eyeWide_R"),
    "JawForward": _w("jawForward"),
    "JawRight": _w("jawRight"),
    "JawLeft": _w("jawLeft"),
    "JawOpen": _w("jawOpen", why="ICT opens the jaw by its shape (teeth included); no DOF turns the jaw joint"),
    "MouthClose": _w("mouthClose"),
    "MouthFunnel": _w("mouthFunnel"),
    "MouthPucker": _w("mouthPucker"),
    "MouthRight": _w("mouthRight"),
    "MouthLeft": _w("mouthLeft"),
    "MouthSmileLeft": _w("mouthSmile_L"),
    "MouthSmileRight": _w("mouthSmile_R"),
    "MouthFrownLeft": _w("mouthFrown_L"),
    "MouthFrownRight": _w("mouthFrown_R"),
    "MouthDimpleLeft": _w("mouthDimple_L"),
    "MouthDimpleRight": _w("mouthDimple_R"),
    "MouthStretchLeft": _w("mouthStretch_L"),
    "MouthStretchRight": _w("mouthStretch_R"),
    "MouthRollLower": _w("mouthRollLower"),
    "MouthRollUpper": _w("mouthRollUpper"),
    "MouthShrugLower": _w("mouthShrugLower"),
    "MouthShrugUpper": _w("mouthShrugUpper"),
    "MouthPressLeft": _w("mouthPress_L"),
    "MouthPressRight": _w("mouthPress_R"),
    "MouthLowerDownLeft": _w("mouthLowerDown_L"),
    "MouthLowerDownRight": _w("mouthLowerDown_R"),
    "MouthUpperUpLeft": _w("mouthUpperUp_L"),
    "MouthUpperUpRight": _w("mouthUpperUp_R"),
    "BrowDownLeft": _w("browDown_L"),
    "BrowDownRight": _w("browDown_R"),
    "BrowInnerUp": _w("browInnerUp_L", "browInnerUp_R",
                      why="ARKit measures both inner brows as one; ICT has a shape per side: both at full"),
    "BrowOuterUpLeft": _w("browOuterUp_L"),
    "BrowOuterUpRight": _w("browOuterUp_R"),
    "CheekPuff": _w("cheekPuff_L", "cheekPuff_R",
                    why="ARKit measures both cheeks as one; ICT has a shape per side: both at full"),
    "CheekSquintLeft": _w("cheekSquint_L", why="ICT's extra cheekRaiser_L (FACS AU6) has no ARKit "
                                               "measure and stays at its default"),
    "CheekSquintRight": _w("cheekSquint_R"),
    "NoseSneerLeft": _w("noseSneer_L"),
    "NoseSneerRight": _w("noseSneer_R"),
    "TongueOut": _w(why="ICT has no tongue shape"),
    "HeadYaw": _head("Yaw"),
    "HeadPitch": _head("Pitch"),
    "HeadRoll": _head("Roll"),
    "LeftEyeYaw": Column("radians", (("eyeYaw_L", 1.0),)),
    "LeftEyePitch": Column("radians", (("eyePitch_L", 1.0),)),
    "LeftEyeRoll": Column("radians", (), "no eye-roll DOF (a roll about the gaze barely shows)"),
    "RightEyeYaw": Column("radians", (("eyeYaw_R", 1.0),)),
    "RightEyePitch": Column("radians", (("eyePitch_R", 1.0),)),
    "RightEyeRoll": Column("radians", (), "no eye-roll DOF (a roll about the gaze barely shows)"),
}

#: Degrees per unit of an angle column (the columns hold radians; rotate DOFs take degrees).
DEGREES_PER_UNIT = 180.0 / math.pi
#: Nominal timecode rates (frames per timecode second) a rate is inferred among.
NOMINAL_RATES = (24, 25, 30, 48, 50, 60)
#: Drop-frame: nominal rate -> frames skipped per minute (not every tenth); real rate nominal·1000/1001.
DROP_FRAMES = {30: 2, 60: 4}
#: Frames one shot may hold (69 minutes at 24 fps): a timecode jump of hours, or an fps typo,
#: would otherwise write gigabytes of keys.
MAX_FRAMES = 100_000
#: Gaussian support, in σ: beyond it a weight is below 3.4e-4 of the centre's.
SMOOTH_SUPPORT = 4.0

_TIMECODE = re.compile(r"(\d{1,2}):(\d{2}):(\d{2})([:;])(\d{2})(?:\.(\d+))?")
# Plain decimal numbers only: Python's float() also takes 'nan', 'inf' and '1_0'.
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


class CaptureError(ValueError):
    """A capture file that cannot be read: ``"<file>: row <r>: column '<c>': <problem>"``.

    Attributes: ``file`` (str), ``row`` (1-based line, or None), ``column``
    (header name, or None), ``problem`` (the bare reason).
    """

    def __init__(self, problem: str, *, file, row: int | None = None, column: str | None = None):
        self.file, self.row, self.column, self.problem = str(file), row, column, problem
        parts = [self.file]
        if row is not None:
            parts.append(f"row {row}")
        if column is not None:
            parts.append(f"column {column!r}")
        super().__init__(": ".join(parts + [problem]))


@dataclass(frozen=True)
class Timecode:
    """One parsed timecode: hours, minutes, seconds, frames, the sub-frame fraction, drop-frame."""

    hours: int
    minutes: int
    seconds: int
    frames: int
    fraction: float
    drop: bool


def parse_timecode(text: str) -> Timecode:
    """``"12:34:56:07.123"`` (non-drop) or ``"00:01:00;02"`` (drop-frame); ValueError says why."""
    m = _TIMECODE.fullmatch(text.strip())
    if m is None:
        raise ValueError(f"{text!r} is not a timecode HH:MM:SS:FF[.fraction] (';' before FF for drop-frame)")
    h, mi, s, sep, f, frac = m.groups()
    tc = Timecode(int(h), int(mi), int(s), int(f), float(f"0.{frac}") if frac else 0.0, sep == ";")
    if tc.minutes > 59 or tc.seconds > 59:
        raise ValueError(f"{text!r}: minutes and seconds run 00-59")
    return tc


def timecode_frames(tc: Timecode, nominal: int) -> float:
    """Frames since 00:00:00:00 at ``nominal`` frames per timecode second, sub-frame
    fraction included; drop-frame labels (``tc.drop``) counted without the skipped ones."""
    if tc.frames >= nominal:
        raise ValueError(f"frame {tc.frames:02d} does not exist at {nominal} frames per second")
    n = (tc.hours * 3600 + tc.minutes * 60 + tc.seconds) * nominal + tc.frames
    if tc.drop:
        skip = DROP_FRAMES.get(nominal)
        if skip is None:
            raise ValueError(f"drop-frame timecode (';') needs a 30 or 60 frame count, not {nominal}")
        if tc.seconds == 0 and tc.minutes % 10 and tc.frames < skip:
            raise ValueError(f"{tc.minutes:02d}:00;{tc.frames:02d} is skipped in drop-frame timecode "
                             f"(frames 00-{skip - 1:02d} of each minute not divisible by ten)")
        total_minutes = tc.hours * 60 + tc.minutes
        n -= skip * (total_minutes - total_minutes // 10)
    return n + tc.fraction


def timecode_rate(nominal: int, drop: bool) -> float:
    """Real frames per second: ``nominal`` or, for drop-frame, nominal · 1000/1001."""
    return nominal * 1000.0 / 1001.0 if drop else float(nominal)


def _nominal_of(rate: float) -> tuple[int, bool]:
    """(nominal, fractional) for a timecode rate given as 30, 29.97, 59.94 …"""
    for n in NOMINAL_RATES:
        if abs(rate - n) < 1e-6:
            return n, False
        if abs(rate - n * 1000 / 1001) < 5e-3:
            return n, True
    raise ValueError(f"timecode rate {rate:g} is not one of "
                     + ", ".join(f"{n}" + (f" / {n * 1000 / 1001:.3f}" if n in (24, 30, 48, 60) else "")
                                 for n in NOMINAL_RATES))


@dataclass(frozen=True)
class Capture:
    """A capture file, read and checked (values as written: not clamped, not converted).

    file: its path. times: (N,) float64 seconds after the first row, strictly
    increasing. rate: the timecode's real frames per second; drop: drop-frame.
    columns: :data:`CAPTURE_MAP` name -> (N,) float64, for the columns the file
    has. unknown: header names it has that are neither those nor Timecode /
    BlendShapeCount. missing: :data:`CAPTURE_MAP` names it lacks. rows: the
    1-based line of each data row (for messages).
    """

    file: str
    times: np.ndarray
    rate: float
    drop: bool
    columns: dict
    unknown: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if self.times.size else 0.0


def read_capture(path, timecode_rate_hint: float | None = None) -> Capture:
    """Read a Live Link Face style CSV (see the module docstring). ``timecode_rate_hint``:
    the timecode's rate (30, 29.97, 60 …); None reads it from the file. A malformed
    file is a :class:`CaptureError` naming the file, the row and the column."""
    path = Path(path)
    file = str(path)
    header, header_row, records = _read_records(path)
    names = _header_names(header, header_row, file)
    lower = {n.lower(): i for i, n in enumerate(names)}
    if TIMECODE.lower() not in lower:
        raise CaptureError(f"no {TIMECODE} column (the header has {', '.join(names[:4])}"
                           f"{', …' if len(names) > 4 else ''})", file=file, row=header_row, column=TIMECODE)
    known = {k.lower(): k for k in CAPTURE_MAP}
    numeric = {i: known.get(n.lower(), n) for i, n in enumerate(names)
               if n.lower() in known or n.lower() == BLEND_SHAPE_COUNT.lower()}
    if not records:
        raise CaptureError("the file has a header but no data rows", file=file, row=header_row)

    tc_col = lower[TIMECODE.lower()]
    rows = np.array([r for r, _ in records], np.int64)
    stamps = []
    for row, rec in records:
        if len(rec) != len(names):
            col = names[len(rec)] if len(rec) < len(names) else f"#{len(names) + 1} (past the header's last)"
            raise CaptureError(f"the row has {len(rec)} fields, the header {len(names)}", file=file, row=row,
                               column=col)
        try:
            stamps.append(parse_timecode(rec[tc_col]))
        except ValueError as err:
            raise CaptureError(str(err), file=file, row=row, column=names[tc_col]) from None
    values, bad = {}, []
    by_column = list(zip(*(rec for _, rec in records)))  # one transpose, in C
    for i in numeric:
        values[i], k = _numbers(by_column[i])
        if k is not None:
            bad.append((k, i))
    if bad:  # the first bad cell in reading order
        k, i = min(bad)
        text = records[k][1][i].strip()
        what = "is empty" if not text else f"holds {text[:40]!r}, not a finite number"
        raise CaptureError(what, file=file, row=records[k][0], column=names[i])
    times, rate, drop = _seconds(stamps, rows, names[tc_col], file, timecode_rate_hint)
    columns = {numeric[i]: values[i] for i in numeric if numeric[i] in CAPTURE_MAP}
    unknown = tuple(n for n in names if n.lower() not in known
                    and n.lower() not in (TIMECODE.lower(), BLEND_SHAPE_COUNT.lower()))
    missing = tuple(k for k in CAPTURE_MAP if k not in columns)
    return Capture(file, times, rate, drop, columns, unknown, missing, rows)


def _numbers(cells) -> tuple[np.ndarray, int | None]:
    """(values (N,) float64, index of the first cell that is not a finite decimal number or None)."""
    joined = "".join(cells)
    # fast path: numpy parses as float() does, which also takes '1_0' and non-ASCII digits
    if joined.isascii() and "_" not in joined:
        try:
            v = np.asarray(cells, dtype=np.float64)
            if np.all(np.isfinite(v)):
                return v, None
        except ValueError:
            pass
    v = np.zeros(len(cells))
    for k, text in enumerate(cells):
        text = text.strip()
        if not _NUMBER.fullmatch(text) or not math.isfinite(x := float(text)):
            return v, k
        v[k] = x
    return v, None


def _read_records(path: Path) -> tuple[list[str], int, list[tuple[int, list[str]]]]:
    """(header fields, its line, [(line, fields)] of the data rows); blank lines skipped."""
    file = str(path)
    records, header, header_row = [], None, None
    # utf-8-sig: a spreadsheet's byte-order mark is not part of the first column's name
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        try:
            for rec in reader:
                if not any(f.strip() for f in rec):
                    continue
                if header is None:
                    header, header_row = rec, reader.line_num
                else:
                    records.append((reader.line_num, rec))
        except UnicodeDecodeError as err:
            raise CaptureError(f"not UTF-8 text ({err.reason})", file=file, row=reader.line_num + 1) from None
        except csv.Error as err:
            raise CaptureError(f"not CSV: {err}", file=file, row=reader.line_num) from None
    if header is None:
        raise CaptureError("the file is empty (no header row)", file=file, row=1)
    return header, header_row, records


def _header_names(header: list[str], row: int, file: str) -> list[str]:
    names = [h.strip() for h in header]
    seen = {}
    for i, n in enumerate(names):
        if not n:
            raise CaptureError(f"header field {i + 1} is empty", file=file, row=row, column=f"#{i + 1}")
        if n.lower() in seen:
            raise CaptureError(f"the header names it twice (fields {seen[n.lower()] + 1} and {i + 1})",
                               file=file, row=row, column=n)
        seen[n.lower()] = i
    return names


def _seconds(stamps: list[Timecode], rows: np.ndarray, column: str, file: str,
             rate_hint: float | None) -> tuple[np.ndarray, float, bool]:
    """(times (N,) seconds after the first row, real rate, drop-frame) of the timecodes."""
    drop = stamps[0].drop
    for k, (tc, row) in enumerate(zip(stamps, rows)):
        if tc.drop != drop:
            raise CaptureError("drop-frame (';') and non-drop (':') timecodes are mixed", file=file,
                               row=int(row), column=column)
        # the labels order as the frames do at any rate, so this needs no rate yet
        if k and _order(tc) <= _order(stamps[k - 1]):
            raise CaptureError(f"timecode {_label(tc)} is not after the previous row's "
                               f"{_label(stamps[k - 1])} (row {int(rows[k - 1])}); timecodes must increase",
                               file=file, row=int(row), column=column)
    if rate_hint is not None:
        nominal, fractional = _nominal_of(float(rate_hint))
        if drop and not fractional:
            raise ValueError(f"{file}: drop-frame timecodes (';') run at {nominal * 1000 / 1001:.2f}, "
                             f"not {rate_hint:g}")
    else:
        nominal = _infer_nominal(stamps, drop, file)
        fractional = drop
    rate = timecode_rate(nominal, fractional)
    frames = np.empty(len(stamps), np.float64)
    for k, (tc, row) in enumerate(zip(stamps, rows)):
        try:
            frames[k] = timecode_frames(tc, nominal)
        except ValueError as err:
            raise CaptureError(str(err), file=file, row=int(row), column=column) from None
    return (frames - frames[0]) / rate, rate, drop


def _order(tc: Timecode) -> tuple:
    return tc.hours, tc.minutes, tc.seconds, tc.frames, tc.fraction


def _label(tc: Timecode) -> str:
    frac = f"{tc.fraction:.3f}".lstrip("0") if tc.fraction else ""
    return f"{tc.hours:02d}:{tc.minutes:02d}:{tc.seconds:02d}{';' if tc.drop else ':'}{tc.frames:02d}{frac}"


def _infer_nominal(stamps: list[Timecode], drop: bool, file: str) -> int:
    """The timecode's frame count per second: the smallest standard one above the largest
    frame number seen just before the seconds change (30 when the take never crosses one)."""
    wraps = [a.frames for a, b in zip(stamps, stamps[1:]) if (a.hours, a.minutes, a.seconds)
             != (b.hours, b.minutes, b.seconds)]
    top = max(tc.frames for tc in stamps)
    if not wraps:
        guess = 60 if top >= 30 else 30
        warnings.warn(f"{file}: the take never crosses a second of timecode, so its rate cannot be read "
                      f"from it; assumed {timecode_rate(guess, drop):g} frames per second "
                      "(give the timecode rate to be sure)")
        return guess
    last = max(max(wraps), top)
    choices = [n for n in NOMINAL_RATES if n > last and (not drop or n in DROP_FRAMES)]
    if not choices:
        raise CaptureError(f"frame numbers reach {last}, past any timecode rate", file=file, column=TIMECODE)
    return choices[0]


# ----------------------------------------------------------------------------
# from the capture to keys
# ----------------------------------------------------------------------------

def gaussian_smooth(times: np.ndarray, values: np.ndarray, sigma: float) -> np.ndarray:
    """Values (N, C) smoothed over ``times`` (N,) seconds, increasing, by a Gaussian of
    ``sigma`` seconds: each sample the normalised weighted mean of its neighbours
    within :data:`SMOOTH_SUPPORT` σ (uneven spacing and the take's ends need no padding)."""
    t = np.asarray(times, np.float64)
    v = np.asarray(values, np.float64)
    if sigma <= 0 or t.size < 2:
        return v.copy()
    reach = SMOOTH_SUPPORT * sigma
    lo = np.searchsorted(t, t - reach, side="left")
    hi = np.searchsorted(t, t + reach, side="right")
    width = int(np.max(np.maximum(np.arange(t.size) - lo, hi - 1 - np.arange(t.size))))
    acc = np.zeros_like(v)
    norm = np.zeros(t.size)
    idx = np.arange(t.size)
    for off in range(-width, width + 1):  # one shifted pass per neighbour offset, vectorised over samples
        j = idx + off
        ok = (j >= 0) & (j < t.size)
        jj = np.where(ok, j, 0)
        dt = t[jj] - t
        w = np.where(ok & (np.abs(dt) <= reach), np.exp(-0.5 * (dt / sigma) ** 2), 0.0)
        acc += w[:, None] * v[jj]
        norm += w
    return acc / norm[:, None]


def resample(times: np.ndarray, values: np.ndarray, out_times: np.ndarray) -> np.ndarray:
    """(M, C) linear interpolation of ``values`` (N, C) at ``times`` (N,) onto ``out_times`` (M,)
    (held at the ends)."""
    v = np.asarray(values, np.float64)
    return np.stack([np.interp(out_times, times, v[:, c]) for c in range(v.shape[1])], axis=1)


def frame_times(duration: float, fps: float) -> np.ndarray:
    """(K,) seconds of the output frames: k / fps for k = 0 … ⌊duration · fps⌋."""
    n = int(math.floor(duration * fps + 1e-6)) + 1
    return np.arange(n, dtype=np.float64) / fps


def free_dofs(spec) -> list[str]:
    """The DOFs of ``spec`` (a :class:`rig.controls.RigSpec`) no expression computes: what keys can drive."""
    return [n for n in spec.dofs if n not in spec.expressions]


def capture_rig(controls, dof_names) -> str:
    """The rig of ``controls`` (:class:`rig.controls.Controls`) leaving the most of
    ``dof_names`` free; the active rig wins a tie, then the first authored."""
    wanted = set(dof_names)
    order = [controls.active] + [r for r in controls.rigs if r != controls.active]
    return max(order, key=lambda r: (len(wanted & set(free_dofs(controls.rigs[r]))), -order.index(r)))


@dataclass(frozen=True)
class CaptureKeys:
    """What a capture keys on a character.

    frames: (K,) float64 frame numbers (``start`` … ``start + K - 1``). keys: DOF
    name -> (K,) float32 values (weights, or degrees for rotate DOFs). rig: the rig
    the keys are for (the shot selects it). fps: frames per second. The report:
    unknown (columns the map does not know), missing (map columns the file lacks),
    unmapped (column -> why its values drive nothing), clamped (column -> values
    outside [0, 1]), clamped_dofs (DOF -> frames clamped to its range).
    """

    frames: np.ndarray
    keys: dict
    rig: str
    fps: float
    unknown: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    unmapped: dict = field(default_factory=dict)
    clamped: dict = field(default_factory=dict)
    clamped_dofs: dict = field(default_factory=dict)


def capture_keys(capture: Capture, controls, fps: float = 24.0, start: int = 1,
                 smooth: float | None = None) -> CaptureKeys:
    """Keys on the DOFs of ``controls`` (the character's :class:`rig.controls.Controls`)
    for ``capture``, at ``fps`` from frame ``start``; ``smooth``: Gaussian σ in seconds
    (None or 0: none). Everything skipped or clamped is reported (warnings)."""
    file = capture.file
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"--fps must be a positive number, got {fps!r}")
    if int(start) != start:
        raise ValueError(f"--start must be a whole frame number, got {start!r}")
    if smooth is not None and not (math.isfinite(smooth) and smooth >= 0):
        raise ValueError(f"--smooth must be a duration in seconds >= 0, got {smooth!r}")

    table = controls.table
    mapped = [d for col in capture.columns for d, _ in CAPTURE_MAP[col].dofs if d in table]
    rig = capture_rig(controls, mapped)
    unmapped = {}
    for col in capture.columns:
        entry = CAPTURE_MAP[col]
        if not entry.dofs:
            unmapped[col] = entry.why or "the map gives it no DOF"
            continue
        lacking = [d for d, _ in entry.dofs if d not in table]
        spec = controls.rigs[rig]
        computed = [d for d, _ in entry.dofs if d in spec.expressions]
        unlisted = [d for d, _ in entry.dofs if d in table and d not in spec.dofs]
        if lacking:
            unmapped[col] = f"the character has no DOF {', '.join(lacking)}{suggest(lacking[0], table.names)}"
        elif computed:
            unmapped[col] = f"rig {rig!r} computes {', '.join(computed)} by expressions"
        elif unlisted:
            unmapped[col] = f"rig {rig!r} does not drive {', '.join(unlisted)}"

    used = [c for c in capture.columns if c not in unmapped]
    clamped = {}
    cols = []
    for c in used:
        v = capture.columns[c]
        if CAPTURE_MAP[c].unit == "weight":
            out = int(np.count_nonzero((v < 0) | (v > 1)))
            if out:
                clamped[c] = out
            v = np.clip(v, 0.0, 1.0)
        else:
            v = v * DEGREES_PER_UNIT
        cols.append(v)
    if capture.duration * fps >= MAX_FRAMES:
        raise ValueError(f"{file}: the take lasts {capture.duration:.1f} s, {capture.duration * fps:.0f} frames at "
                         f"{fps:g} fps; at most {MAX_FRAMES} frames a shot (split the take)")
    times = frame_times(capture.duration, float(fps))
    frames = start + np.arange(times.size, dtype=np.float64)  # whole frames: k/fps·fps is not always k
    keys, clamped_dofs = {}, {}
    if cols:
        data = np.stack(cols, axis=1)
        if smooth:
            data = gaussian_smooth(capture.times, data, float(smooth))
        data = resample(capture.times, data, times)
        acc = {}
        for k, c in enumerate(used):
            for d, gain in CAPTURE_MAP[c].dofs:
                acc[d] = acc.get(d, 0.0) + gain * data[:, k]
        for d, v in acc.items():
            dof = table[d]
            if dof.clamp:
                out = int(np.count_nonzero((v < dof.minimum) | (v > dof.maximum)))
                if out:
                    clamped_dofs[d] = out
                v = np.clip(v, dof.minimum, dof.maximum)
            keys[d] = v.astype(np.float32)

    result = CaptureKeys(frames, keys, rig, float(fps), capture.unknown, capture.missing, unmapped, clamped,
                         clamped_dofs)
    _warn(result, controls, file)
    return result


def _warn(r: CaptureKeys, controls, file: str) -> None:
    """One warning per kind of thing skipped or changed, naming the columns."""
    if r.unknown:
        warnings.warn(f"{file}: {len(r.unknown)} unknown column(s), ignored: {', '.join(r.unknown)}")
    if r.missing:
        warnings.warn(f"{file}: {len(r.missing)} column(s) missing, their DOFs keep their defaults: "
                      f"{', '.join(r.missing)}")
    if r.unmapped:
        warnings.warn(f"{file}: {len(r.unmapped)} column(s) drive nothing on this character: "
                      + "; ".join(f"{c} ({why})" for c, why in r.unmapped.items()))
    if r.clamped:
        warnings.warn(f"{file}: coefficients outside [0, 1] clamped: "
                      + ", ".join(f"{c} {n} value(s)" for c, n in r.clamped.items()))
    if r.clamped_dofs:
        warnings.warn(f"{file}: keys clamped to their DOF's range: "
                      + ", ".join(f"{d} {n} frame(s) to [{controls.table[d].minimum:g}, "
                                  f"{controls.table[d].maximum:g}]" for d, n in r.clamped_dofs.items()))


__all__ = ["CAPTURE_MAP", "Column", "Capture", "CaptureError", "CaptureKeys", "Timecode", "capture_keys",
           "capture_rig", "free_dofs", "frame_times", "gaussian_smooth", "parse_timecode", "read_capture",
           "resample", "timecode_frames", "timecode_rate", "DEGREES_PER_UNIT", "HEAD_SHARE", "NECK_SHARE"]
