"""Image-diff regression testing: compare two images, folders or sequences.

    facerender diff REFERENCE TEST [--fail X --failpercent P ...] [--json [FILE]] [--html DIR]

REFERENCE and TEST (``A`` and ``B`` below) are each an image file, a folder
holding one image sequence, or a sequence pattern (``renders/shot/shot.####.exr``,
``shot.%04d.exr`` or ``shot.@.exr``). Frames are matched by frame number;
a frame present on one side only is reported and fails.

For every frame and every **channel set** (the beauty channels ``R G B A …``
and each AOV layer ``layer.channel`` by its name) this reports, through
OpenImageIO's ``ImageBufAlgo.compare`` and ``FLIP_diff``:

======================  ==========================================================
mean, rms               mean absolute and RMS difference over pixels and channels
psnr                    peak signal-to-noise ratio in dB (``None`` = identical)
max_error, max_pixel    largest channel difference and its (x, y, channel)
warn/fail fraction      share of *gate cells* over ``warn`` / ``fail`` (below)
pixels_over_warn/fail   the same counted per pixel, before pooling (idiff's counts)
flip_mean, flip_max     HDR-FLIP (ACES tone mapper) of the first three channels
                        (by default skipped for passing frames over 1 Mpixel: FLIP_MODES)
======================  ==========================================================

**The gate.** Monte Carlo noise differs pixel by pixel between two renders at
different seeds by far more than a real 5 % change of an albedo does, but it
averages out over an area while a real change does not. So before the
thresholds are applied, both images are box-averaged in ``pool`` × ``pool``
pixel cells (``ImageBufAlgo.resize`` with a box filter) and the thresholds act
on those cells, with idiff's rules (a cell fails when any channel differs by
more than ``fail``, and by more than ``failrelative`` × the cell's mean
value when that is set):

- FAIL when more than ``allowfailures`` cells fail AND either more than
  ``failpercent`` % of cells fail or one cell differs by more than ``hardfail``;
  also when ``flipfail`` is set and the mean FLIP exceeds it;
- else WARN, the same with ``warn``, ``warnpercent``, ``hardwarn``, ``flipwarn``;
- else PASS.

``pool = 1`` gives exactly idiff's per-pixel semantics. The price of pooling:
a change confined to a few pixels that moves no cell's mean by more than
``fail`` passes. Renders at the same seed are bit-identical, so where the
noise is the same on both sides ``--pool 1 --fail 0 --warn 0`` is the strict
"nothing changed at all" check. The defaults
(:data:`DEFAULT_THRESHOLDS`) are measured for the path-traced default shot at
our test settings (128×128, 128 spp, linear values of a face around 0.1–0.2):
see the comments there and ``tests/data/golden/thresholds.toml``. Thresholds
come, in increasing precedence, from the defaults, a ``thresholds.toml`` beside
the reference images, and the call (command-line flags).

Exit codes (:data:`EXIT_CODES`): 0 pass, 1 warnings only, 2 failure (pixels
over the thresholds, or a frame missing on one side), 3 size, data window or
channel mismatch, 4 unreadable or truncated file (or a reference whose
checksum no longer matches its bless manifest). The run's code is the worst
frame's. Bad input that is not an image — an unknown flag (argparse), an
unknown key in thresholds.toml, a folder holding several sequences — exits 5
(``diff_cli.BAD_INPUT``) with one line naming the file and the value: not 2,
so that a CI script never reads a broken command as "the images differ". Sizes, windows and channel names are checked here before any pixel
is compared: OIIO would otherwise compare over the union of the two windows.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import OpenImageIO as oiio

from pipeline.review.errors import DiffError, UnreadableImage
from pipeline.review.references import MANIFEST_NAME, manifest_notes, read_manifest, verify_reference

IBA = oiio.ImageBufAlgo

PASS, WARN, FAIL, MISMATCH, UNREADABLE = 0, 1, 2, 3, 4
EXIT_CODES = {PASS: "pass", WARN: "warn", FAIL: "FAIL", MISMATCH: "MISMATCH", UNREADABLE: "UNREADABLE"}

CONFIG_NAME = "thresholds.toml"
# FLIP is by far the slowest metric (≈ 5 s for a 1920×1080 pair on 2 idle
# cores, 15 s when busy, against 0.3–0.4 s for everything else). "auto"
# computes it for images up to FLIP_AUTO_PIXELS and for every frame that warns
# or fails; "all" for every frame; "none" never.
FLIP_MODES = ("auto", "all", "none")
FLIP_AUTO_PIXELS = 1024 * 1024
IMAGE_EXTENSIONS = (".exr", ".tif", ".tiff", ".png", ".jpg", ".jpeg", ".hdr")
BEAUTY = "beauty"

# Header attributes that describe how a frame was made; a difference is
# reported beside the pixels ("settings differ") so that a failure caused by
# a changed sample count is not blamed on the change under test.
SETTING_KEYS = ("facerender:spp", "facerender:seed", "facerender:shot", "Software")


# --------------------------------------------------------------------------- thresholds


@dataclass(frozen=True)
class Thresholds:
    """Pass/warn/fail thresholds, named as OIIO's idiff names them (plus ``pool``,
    ``flipfail``, ``flipwarn``). Differences are in the images' own linear units;
    percentages are of gate cells (``pool`` × ``pool`` pixel blocks)."""

    fail: float = 0.006
    failrelative: float = 0.0
    failpercent: float = 0.0
    hardfail: float = math.inf
    allowfailures: int = 0
    warn: float = 0.004
    warnrelative: float = 0.0
    warnpercent: float = 0.0
    hardwarn: float = math.inf
    pool: int = 16
    flipfail: float = math.inf
    flipwarn: float = math.inf

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or math.isnan(v) or v < 0:
                raise DiffError(f"threshold {f.name} = {v!r} must be a number >= 0")
        # (int() of an infinite threshold would raise OverflowError, naming nothing)
        if not math.isfinite(self.pool) or self.pool < 1 or int(self.pool) != self.pool:
            raise DiffError(f"threshold pool = {self.pool!r} must be a whole number >= 1")
        if not math.isfinite(self.allowfailures) or int(self.allowfailures) != self.allowfailures:
            raise DiffError(f"threshold allowfailures = {self.allowfailures!r} must be a whole number")

    def replace(self, **changes) -> "Thresholds":
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})


# Defaults for path-traced renders at our test settings (tests/golden.py:
# 128×128, 128 spp, box filter). Measured (see tests/data/golden/thresholds.toml
# for the table): between two seeds the worst 16×16 cell of any golden frame
# differs by at most 0.0037; a 5 % darker face albedo moves 14+ of the 64
# cells by more than 0.006 (up to 0.010); moving the key light by 10 cm, 18+.
# `fail` sits ~1.6× above the noise and ~1.6× below a 5 % albedo change.
# Be gentle raising these: every step up lets a real change through.
DEFAULT_THRESHOLDS = Thresholds()

THRESHOLD_NAMES = tuple(f.name for f in dataclasses.fields(Thresholds))


@dataclass(frozen=True)
class ThresholdConfig:
    """Thresholds for the beauty set and, optionally, per AOV layer name."""

    default: Thresholds = DEFAULT_THRESHOLDS
    layers: dict = field(default_factory=dict)  # layer name -> Thresholds
    path: Path | None = None

    def for_set(self, name: str) -> Thresholds:
        return self.layers.get(name, self.default)

    def with_overrides(self, **changes) -> "ThresholdConfig":
        """Call-site values win over the file's, for every layer."""
        return ThresholdConfig(self.default.replace(**changes),
                               {k: t.replace(**changes) for k, t in self.layers.items()}, self.path)


def load_config(path: str | Path, base: Thresholds = DEFAULT_THRESHOLDS) -> ThresholdConfig:
    """Read a ``thresholds.toml``: top-level keys are threshold names; a table
    ``[layers.NAME]`` overrides them for one AOV layer. Unknown keys are errors
    naming the file and the key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise DiffError(f"{path}: cannot read threshold config: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise DiffError(f"{path}: not valid TOML: {exc}") from None

    def parse(table: dict, where: str, start: Thresholds) -> Thresholds:
        unknown = sorted(set(table) - set(THRESHOLD_NAMES))
        if unknown:
            raise DiffError(f"{path}: unknown key '{where}{unknown[0]}' (known: {', '.join(THRESHOLD_NAMES)})")
        try:
            return start.replace(**table)
        except DiffError as exc:
            raise DiffError(f"{path}: {where}{exc}") from None

    layers_table = data.pop("layers", {})
    if not isinstance(layers_table, dict) or not all(isinstance(v, dict) for v in layers_table.values()):
        raise DiffError(f"{path}: 'layers' must hold tables [layers.NAME]")
    default = parse(data, "", base)
    layers = {name: parse(t, f"layers.{name}.", default) for name, t in layers_table.items()}
    return ThresholdConfig(default, layers, path)


# --------------------------------------------------------------------------- finding frames

_HASHES = re.compile(r"#+|@+|%0?(\d*)d")
_FRAME_NAME = re.compile(r"^(?P<stem>.*?)[._](?P<frame>-?\d+)(?P<ext>\.[A-Za-z0-9]+)$")


@dataclass(frozen=True)
class Source:
    """What one side of a comparison names: ``frames`` maps frame number (or
    None for a lone image without one) to its file."""

    text: str
    frames: dict
    directory: Path  # where a thresholds.toml / manifest.json would live
    single: bool


def find_frames(text: str | Path) -> Source:
    """Resolve a file, a folder holding one sequence, or a pattern with ``####``,
    ``@`` or ``%04d`` into its frames. A folder holding several sequences is an
    error naming them (name one with a pattern)."""
    text = str(text)
    path = Path(text)
    if _HASHES.search(path.name):
        folder = path.parent
        regex = _pattern_regex(path.name)
        if not folder.is_dir():
            raise UnreadableImage(f"{text}: folder {folder} does not exist")
        frames = {}
        for entry in sorted(folder.iterdir()):
            m = regex.match(entry.name)
            if m and entry.is_file():
                frames[int(m.group("frame"))] = entry
        return Source(text, frames, folder, False)
    if path.is_dir():
        seqs: dict[tuple[str, str], dict] = {}
        for entry in sorted(path.iterdir()):
            m = _FRAME_NAME.match(entry.name)
            if m and entry.is_file() and not entry.name.startswith(".") \
                    and m.group("ext").lower() in IMAGE_EXTENSIONS:
                seqs.setdefault((m.group("stem"), m.group("ext").lower()), {})[int(m.group("frame"))] = entry
        # Render folders hold EXRs and their PNG previews: the EXRs are the data.
        exr = {k: v for k, v in seqs.items() if k[1] == ".exr"}
        seqs = exr or seqs
        if len(seqs) > 1:
            names = ", ".join(f"{s}.####{e}" for s, e in sorted(seqs))
            raise DiffError(f"{text}: folder holds several sequences ({names}); name one with a pattern")
        frames = next(iter(seqs.values())) if seqs else {}
        return Source(text, frames, path, False)
    if path.is_file():
        m = _FRAME_NAME.match(path.name)
        return Source(text, {int(m.group("frame")) if m else None: path}, path.parent, True)
    raise UnreadableImage(f"{text}: no such file, folder or sequence")


def _pattern_regex(name: str) -> re.Pattern:
    out, pos, seen = [], 0, False
    for m in _HASHES.finditer(name):
        if seen:
            raise DiffError(f"{name}: a sequence pattern may hold one frame number, not several")
        seen = True
        out.append(re.escape(name[pos:m.start()]))
        token = m.group(0)
        width = len(token) if token[0] in "#@" else int(m.group(1) or 1)
        # idiff/oiiotool: '#' is 4 digits, '@' one; both pad to at least that width.
        if token == "#":
            width = 4
        out.append(rf"(?P<frame>-?\d{{{width},}})")
        pos = m.end()
    out.append(re.escape(name[pos:]))
    return re.compile("^" + "".join(out) + "$")


# --------------------------------------------------------------------------- results


@dataclass
class SetResult:
    """One channel set of one frame. Differences are in the images' linear units."""

    name: str
    channels: tuple
    code: int
    mean: float
    rms: float
    psnr: float | None
    max_error: float
    max_pixel: tuple  # (x, y, channel name)
    cells: int
    cells_over_warn: int
    cells_over_fail: int
    cell_max_error: float
    pixels: int = 0
    pixels_over_warn: int = 0  # per pixel, before pooling (idiff's counts)
    pixels_over_fail: int = 0
    flip_mean: float | None = None
    flip_max: float | None = None
    thresholds: Thresholds = DEFAULT_THRESHOLDS
    # NaN/inf values by image ("A", "B") and channel, nonzero counts only: any fails
    # the set (every other metric is then meaningless: a NaN compares as no difference)
    nonfinite: dict = field(default_factory=dict)

    @property
    def warn_fraction(self) -> float:
        return self.cells_over_warn / max(self.cells, 1)

    @property
    def fail_fraction(self) -> float:
        return self.cells_over_fail / max(self.cells, 1)

    @property
    def severity(self) -> float:
        """Worst cell difference as a multiple of the fail threshold (sort key)."""
        return self.cell_max_error / self.thresholds.fail if self.thresholds.fail > 0 else \
            (math.inf if self.cell_max_error > 0 else 0.0)


@dataclass
class FrameResult:
    frame: int | None
    a: Path | None
    b: Path | None
    code: int
    message: str = ""
    sets: list = field(default_factory=list)
    notes: list = field(default_factory=list)  # settings that differ between A and B
    seconds: float = 0.0

    @property
    def status(self) -> str:
        return EXIT_CODES[self.code]

    @property
    def severity(self) -> float:
        return max((s.severity for s in self.sets), default=math.inf if self.code >= FAIL else 0.0)

    def label(self) -> str:
        return "-" if self.frame is None else f"{self.frame:04d}"


@dataclass
class DiffResult:
    a: Source
    b: Source
    frames: list  # FrameResult, worst first
    config: ThresholdConfig
    seconds: float

    @property
    def code(self) -> int:
        return max((f.code for f in self.frames), default=PASS)

    @property
    def missing_in_a(self) -> list:
        return sorted(f.frame for f in self.frames if f.a is None)

    @property
    def missing_in_b(self) -> list:
        return sorted(f.frame for f in self.frames if f.b is None)

    def counts(self) -> dict:
        out = {name: 0 for name in EXIT_CODES.values()}
        for f in self.frames:
            out[f.status] += 1
        return out


# --------------------------------------------------------------------------- comparing


def read_image(path: Path) -> oiio.ImageBuf:
    """Decode a whole image in its own pixel format (OIIO's operations compute in float whatever
    they read; a float copy of a half file would double the bytes every metric walks); a
    truncated or corrupt file raises UnreadableImage."""
    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise UnreadableImage(f"{path}: cannot open image: {buf.geterror()}")
    if buf.spec().deep:
        raise UnreadableImage(f"{path}: deep images are not supported")
    if not buf.read(0, 0, True) or buf.has_error:
        raise UnreadableImage(f"{path}: incomplete or corrupt image: {buf.geterror() or oiio.geterror()}")
    return buf


def channel_sets(names) -> dict:
    """Group channel names into sets: ``R G B A Z`` → ``beauty``; ``diffuse.R`` →
    ``diffuse`` (split at the last dot). Returns {set name: [channel names]}."""
    sets: dict[str, list] = {}
    for n in names:
        layer = n.rsplit(".", 1)[0] if "." in n else BEAUTY
        sets.setdefault(layer, []).append(n)
    return sets


def check_compatible(a: oiio.ImageBuf, b: oiio.ImageBuf, a_path, b_path) -> str:
    """'' when A and B can be compared pixel for pixel, else why not (sizes,
    data or display windows, channel names)."""
    sa, sb = a.spec(), b.spec()
    if (sa.width, sa.height) != (sb.width, sb.height):
        return f"size differs: {a_path} is {sa.width}x{sa.height}, {b_path} is {sb.width}x{sb.height}"
    if (sa.x, sa.y) != (sb.x, sb.y):
        return f"data window differs: {a_path} starts at ({sa.x}, {sa.y}), {b_path} at ({sb.x}, {sb.y})"
    if (sa.full_x, sa.full_y, sa.full_width, sa.full_height) != (sb.full_x, sb.full_y, sb.full_width, sb.full_height):
        return (f"display window differs: {a_path} {sa.full_width}x{sa.full_height}+{sa.full_x}+{sa.full_y}, "
                f"{b_path} {sb.full_width}x{sb.full_height}+{sb.full_x}+{sb.full_y}")
    ca, cb = list(sa.channelnames), list(sb.channelnames)
    if sorted(ca) != sorted(cb):
        only_a = [c for c in ca if c not in cb]
        only_b = [c for c in cb if c not in ca]
        return f"channels differ: only in {a_path}: {only_a or '-'}; only in {b_path}: {only_b or '-'}"
    return ""


def _subset(buf: oiio.ImageBuf, names: list, nthreads: int = 0) -> oiio.ImageBuf:
    all_names = list(buf.spec().channelnames)
    idx = tuple(all_names.index(n) for n in names)
    if idx == tuple(range(len(all_names))):
        return buf
    return IBA.channels(buf, idx, nthreads=nthreads)


def _pooled(buf: oiio.ImageBuf, pool: int, nthreads: int = 0) -> oiio.ImageBuf:
    spec = buf.spec()
    w, h = -(-spec.width // pool), -(-spec.height // pool)
    return IBA.resize(buf, "box", roi=oiio.ROI(0, w, 0, h, 0, 1, 0, spec.nchannels), nthreads=nthreads)


def compare_set(a: oiio.ImageBuf, b: oiio.ImageBuf, name: str, t: Thresholds,
                flip: bool | str = "auto", nthreads: int = 0) -> SetResult:
    """Metrics and verdict for one channel set; ``a`` and ``b`` hold exactly its
    channels, same size and window (checked by the caller). ``flip``: one of
    :data:`FLIP_MODES` (True = "auto", False = "none"). ``nthreads``: OIIO
    threads per operation (0 = all cores)."""
    mode = flip_mode(flip)
    raw = IBA.compare(a, b, t.fail, t.warn, t.failrelative, t.warnrelative, nthreads=nthreads)
    spec = a.spec()
    names = tuple(spec.channelnames)
    if t.pool > 1:
        pa, pb = _pooled(a, t.pool, nthreads), _pooled(b, t.pool, nthreads)
        gate = IBA.compare(pa, pb, t.fail, t.warn, t.failrelative, t.warnrelative, nthreads=nthreads)
        cells = pa.spec().width * pa.spec().height
    else:
        gate, cells = raw, spec.width * spec.height
    maxc = min(max(int(raw.maxc), 0), len(names) - 1)
    result = SetResult(
        name=name, channels=names, code=PASS, mean=float(raw.meanerror), rms=float(raw.rms_error),
        psnr=float(raw.PSNR) if raw.rms_error > 0 and math.isfinite(raw.PSNR) else None,
        max_error=float(raw.maxerror), max_pixel=(int(raw.maxx), int(raw.maxy), names[maxc]),
        cells=cells, cells_over_warn=int(gate.nwarn), cells_over_fail=int(gate.nfail),
        cell_max_error=float(gate.maxerror), pixels=spec.width * spec.height,
        pixels_over_warn=int(raw.nwarn), pixels_over_fail=int(raw.nfail),
        thresholds=t, nonfinite=nonfinite_counts(a, b, nthreads))
    result.code = verdict(result, t)
    wanted = mode == "all" or (mode == "auto" and (
        result.pixels <= FLIP_AUTO_PIXELS or result.code != PASS
        or math.isfinite(t.flipfail) or math.isfinite(t.flipwarn)))
    if wanted and len(names) >= 3:
        fa = a if len(names) == 3 else IBA.channels(a, (0, 1, 2), nthreads=nthreads)
        fb = b if len(names) == 3 else IBA.channels(b, (0, 1, 2), nthreads=nthreads)
        fmap = IBA.FLIP_diff(fa, fb, nthreads=nthreads)  # (reference, test); HDR, ACES tone mapper
        stats = IBA.computePixelStats(fmap, nthreads=nthreads)
        result.flip_mean, result.flip_max = float(stats.avg[0]), float(stats.max[0])
    result.code = verdict(result, t)
    return result


def nonfinite_counts(a: oiio.ImageBuf, b: oiio.ImageBuf, nthreads: int = 0) -> dict:
    """{"A" | "B": {channel: pixels holding NaN or inf}}, images and channels without any left out."""
    out = {}
    for side, buf in (("A", a), ("B", b)):
        stats = IBA.computePixelStats(buf, nthreads=nthreads)
        counts = {name: int(n) + int(i) for name, n, i in zip(buf.spec().channelnames, stats.nancount, stats.infcount)
                  if n or i}
        if counts:
            out[side] = counts
    return out


def nonfinite_text(s: SetResult) -> str:
    """'non-finite (NaN/inf) pixels: B (test) R 12, G 12' or ''."""
    if not s.nonfinite:
        return ""
    sides = {"A": "A (reference)", "B": "B (test)"}
    return "non-finite (NaN/inf) pixels: " + "; ".join(
        f"{sides[side]} " + ", ".join(f"{ch} {n}" for ch, n in counts.items()) for side, counts in s.nonfinite.items())


def flip_mode(flip: bool | str) -> str:
    mode = {True: "auto", False: "none"}.get(flip, flip) if isinstance(flip, bool) else flip
    if mode not in FLIP_MODES:
        raise DiffError(f"FLIP mode '{flip}' is not one of {', '.join(FLIP_MODES)}")
    return mode


def verdict(r: SetResult, t: Thresholds) -> int:
    """idiff's rules on gate cells (see the module docstring); any NaN or inf fails."""
    if r.nonfinite:
        return FAIL
    flip = r.flip_mean if r.flip_mean is not None else 0.0
    if r.cells_over_fail > t.allowfailures and (
            r.cells_over_fail > t.failpercent / 100.0 * r.cells or r.cell_max_error > t.hardfail):
        return FAIL
    if flip > t.flipfail:
        return FAIL
    if r.cells_over_warn > t.warnpercent / 100.0 * r.cells or r.cell_max_error > t.hardwarn or flip > t.flipwarn:
        return WARN
    return PASS


def compare_frame(frame, a_path: Path | None, b_path: Path | None, config: ThresholdConfig,
                  flip: bool | str = "auto", manifest: dict | None = None, nthreads: int = 0) -> FrameResult:
    """Compare one frame of A (reference) with B (test), every channel set."""
    t0 = time.perf_counter()
    if a_path is None or b_path is None:
        side = "reference (A)" if a_path is None else "test (B)"
        return FrameResult(frame, a_path, b_path, FAIL, f"frame missing in the {side}")
    try:
        a = read_image(a_path)
        b = read_image(b_path)
        if manifest is not None:
            changed = verify_reference(manifest, a_path)
            if changed:
                raise UnreadableImage(changed)
    except UnreadableImage as exc:
        return FrameResult(frame, a_path, b_path, UNREADABLE, str(exc), seconds=time.perf_counter() - t0)
    out = FrameResult(frame, a_path, b_path, PASS, notes=settings_notes(a, b, a_path, manifest))
    why = check_compatible(a, b, a_path, b_path)
    if why:
        out.code, out.message = MISMATCH, why
        out.seconds = time.perf_counter() - t0
        return out
    for name, names in channel_sets(a.spec().channelnames).items():
        sa, sb = _subset(a, names, nthreads), _subset(b, names, nthreads)
        out.sets.append(compare_set(sa, sb, name, config.for_set(name), flip, nthreads))
    out.code = max(s.code for s in out.sets)
    bad = [f"{s.name}: {nonfinite_text(s)}" for s in out.sets if s.nonfinite]
    if bad:
        out.message = "; ".join(bad)
    out.seconds = time.perf_counter() - t0
    return out


def settings_notes(a: oiio.ImageBuf, b: oiio.ImageBuf, a_path: Path, manifest: dict | None) -> list:
    """Render settings recorded in the two headers (and the reference manifest)
    that differ, as sentences: 'facerender:spp: reference 128, test 16'."""
    notes = []
    sa, sb = a.spec(), b.spec()
    for key in SETTING_KEYS:
        va, vb = sa.getattribute(key), sb.getattribute(key)
        if key == "facerender:shot":  # an absolute path on the machine that rendered it
            va, vb = (Path(v).name if isinstance(v, str) else v for v in (va, vb))
        if va != vb and not (va is None and vb is None):
            notes.append(f"{key}: reference {va!r}, test {vb!r}")
    if manifest is not None:
        notes.extend(manifest_notes(manifest, a_path, sb))
    return notes


def compare(a: str | Path, b: str | Path, thresholds: dict | None = None, *, flip: bool | str = "auto",
            jobs: int | None = None, progress: bool = False) -> DiffResult:
    """Compare A (reference) with B (test): images, folders or sequence patterns.

    thresholds: overrides by name (``{"fail": 0.01}``) on top of the defaults
        and of ``thresholds.toml`` beside A's images.
    flip: "auto", "all" or "none" (:data:`FLIP_MODES`; True = "auto").
    jobs: frames compared at once (threads; OIIO releases the GIL), default
        the CPU count.
    """
    t0 = time.perf_counter()
    flip = flip_mode(flip)
    sa, sb = find_frames(a), find_frames(b)
    if not sa.frames:
        raise UnreadableImage(f"{a}: no images found")
    if not sb.frames:
        raise UnreadableImage(f"{b}: no images found")
    config_path = sa.directory / CONFIG_NAME
    config = load_config(config_path) if config_path.is_file() else ThresholdConfig()
    unknown = sorted(set(thresholds or {}) - set(THRESHOLD_NAMES))
    if unknown:
        raise DiffError(f"unknown threshold '{unknown[0]}' (known: {', '.join(THRESHOLD_NAMES)})")
    config = config.with_overrides(**(thresholds or {}))

    manifest = read_manifest(sa.directory / MANIFEST_NAME) if (sa.directory / MANIFEST_NAME).is_file() else None

    if sa.single and sb.single:
        pairs = [(next(iter(sa.frames)), next(iter(sa.frames.values())), next(iter(sb.frames.values())))]
    else:
        keys = sorted(set(sa.frames) | set(sb.frames), key=lambda k: (k is None, k or 0))
        pairs = [(k, sa.frames.get(k), sb.frames.get(k)) for k in keys]

    jobs = max(1, min(jobs or os.cpu_count() or 1, len(pairs)))
    # One frame: OIIO spreads each operation over every core. Several frames
    # at once: one thread per operation, so the frames themselves fill the
    # cores instead of contending for them.
    nthreads = 0 if jobs == 1 else 1
    bar = _progress(len(pairs), progress)
    results = []
    try:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(compare_frame, k, pa, pb, config, flip, manifest, nthreads)
                       for k, pa, pb in pairs]
            for fut in futures:
                results.append(fut.result())
                bar.update(1)
    finally:
        bar.close()
    results.sort(key=lambda r: (-r.code, -r.severity, r.frame if r.frame is not None else -1))
    return DiffResult(sa, sb, results, config, time.perf_counter() - t0)


class _NoProgress:
    def update(self, n):
        pass

    def close(self):
        pass


def _progress(total: int, enabled: bool):
    if not enabled or total < 2:
        return _NoProgress()
    from tqdm import tqdm

    return tqdm(total=total, desc="diff", unit="frame", dynamic_ncols=True, file=sys.stderr, leave=False)


# --------------------------------------------------------------------------- reporting


def _fmt(v, spec=".5f"):
    if v is None:
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return format(v, spec)


def format_table(result: DiffResult, limit: int | None = None) -> str:
    """The terminal report: one row per frame and channel set, worst first."""
    t = result.config.default
    lines = [
        f"facerender diff  A (reference) {result.a.text}",
        f"                 B (test)      {result.b.text}",
        f"thresholds: pool {t.pool} px, fail {_g(t.fail)} (>{_g(t.failpercent)}% of cells, hardfail {_g(t.hardfail)}, "
        f"allowfailures {t.allowfailures}), warn {_g(t.warn)} (>{_g(t.warnpercent)}%)"
        + (f"   [{result.config.path}]" if result.config.path else ""),
        "",
    ]
    head = f"{'frame':>6} {'set':<10} {'result':<10} {'mean':>9} {'rms':>9} {'PSNR':>7} " \
           f"{'max error @ (x, y, ch)':<28} {'>warn':>7} {'>fail':>7} {'cellmax':>9} {'FLIP':>7}"
    lines += [head, "-" * len(head)]
    shown = result.frames if limit is None else result.frames[:limit]
    for fr in shown:
        if not fr.sets:
            lines.append(f"{fr.label():>6} {'':<10} {fr.status:<10} {fr.message}")
        for s in fr.sets:
            mx = f"{_fmt(s.max_error)} @ ({s.max_pixel[0]}, {s.max_pixel[1]}, {s.max_pixel[2]})"
            lines.append(
                f"{fr.label():>6} {s.name:<10} {EXIT_CODES[s.code]:<10} {_fmt(s.mean)} {_fmt(s.rms)} "
                f"{_fmt(s.psnr, '7.2f') if s.psnr is not None else 'inf':>7} {mx:<28} {100 * s.warn_fraction:6.1f}% {100 * s.fail_fraction:6.1f}% "
                f"{_fmt(s.cell_max_error)} {_fmt(s.flip_mean, '.4f'):>7}")
            if s.nonfinite:
                lines.append(f"{'':>6} {'':<10} {'FAIL':<10} {nonfinite_text(s)}")
        for note in fr.notes:
            lines.append(f"{'':>6} {'':<10} {'settings':<10} {note}")
    if limit is not None and len(result.frames) > limit:
        lines.append(f"... {len(result.frames) - limit} more frame(s)")
    c = result.counts()
    summary = (f"{len(result.frames)} frame(s): {c['FAIL']} failed, {c['warn']} warned, {c['pass']} passed, "
               f"{c['MISMATCH']} mismatched, {c['UNREADABLE']} unreadable; {result.seconds:.2f} s")
    if result.missing_in_a:
        summary += f"; missing in A: {_frames_text(result.missing_in_a)}"
    if result.missing_in_b:
        summary += f"; missing in B: {_frames_text(result.missing_in_b)}"
    lines += ["", f">warn, >fail: share of {t.pool}x{t.pool}-pixel cells over the threshold; cellmax: the worst "
                  f"cell's difference (what the gate compares with fail); mean, rms, max: per pixel",
              summary, f"result: {EXIT_CODES[result.code]} (exit {result.code})"]
    return "\n".join(lines)


def _g(v):
    return "inf" if isinstance(v, float) and math.isinf(v) else f"{v:g}"


def _frames_text(frames: list) -> str:
    return ", ".join("-" if f is None else f"{f:04d}" for f in frames)


def _json_number(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None  # JSON has no infinity or NaN: null means "unbounded" / "identical" / "not a number"
    return v


def to_json(result: DiffResult) -> dict:
    """A plain-data report (``--json``); infinities are written as null."""
    def thresholds(t: Thresholds) -> dict:
        return {k: _json_number(v) for k, v in dataclasses.asdict(t).items()}

    frames = []
    for fr in result.frames:
        frames.append({
            "frame": fr.frame, "a": str(fr.a) if fr.a else None, "b": str(fr.b) if fr.b else None,
            "status": fr.status, "code": fr.code, "message": fr.message, "notes": fr.notes,
            "seconds": round(fr.seconds, 4),
            "sets": [{
                "name": s.name, "channels": list(s.channels), "status": EXIT_CODES[s.code], "code": s.code,
                "mean": _json_number(s.mean), "rms": _json_number(s.rms), "psnr": _json_number(s.psnr),
                "max_error": _json_number(s.max_error),
                "max_pixel": {"x": s.max_pixel[0], "y": s.max_pixel[1], "channel": s.max_pixel[2]},
                "cells": s.cells, "cells_over_warn": s.cells_over_warn, "cells_over_fail": s.cells_over_fail,
                "warn_fraction": s.warn_fraction, "fail_fraction": s.fail_fraction,
                "cell_max_error": _json_number(s.cell_max_error),
                "pixels": s.pixels,
                "pixels_over_warn": s.pixels_over_warn, "pixels_over_fail": s.pixels_over_fail,
                "flip_mean": _json_number(s.flip_mean), "flip_max": _json_number(s.flip_max),
                "nonfinite": {side.lower(): counts for side, counts in s.nonfinite.items()},
                "thresholds": thresholds(s.thresholds),
            } for s in fr.sets],
        })
    return {
        "a": result.a.text, "b": result.b.text, "code": result.code, "status": EXIT_CODES[result.code],
        "counts": result.counts(), "missing_in_a": result.missing_in_a, "missing_in_b": result.missing_in_b,
        "thresholds": thresholds(result.config.default),
        "layer_thresholds": {k: thresholds(v) for k, v in result.config.layers.items()},
        "config": str(result.config.path) if result.config.path else None,
        "seconds": round(result.seconds, 4), "frames": frames,
    }


__all__ = ["Thresholds", "ThresholdConfig", "DEFAULT_THRESHOLDS", "load_config", "find_frames", "compare",
           "compare_frame", "read_image", "nonfinite_counts", "nonfinite_text", "channel_sets", "format_table", "to_json",
           "DiffResult", "FrameResult", "SetResult", "DiffError", "UnreadableImage", "FLIP_MODES", "THRESHOLD_NAMES",
           "PASS", "WARN", "FAIL", "MISMATCH", "UNREADABLE", "EXIT_CODES"]
