"""``facerender fit-scan``: the ICT rig fitted to a head scan and written as a character.

The steps: read the scan (:mod:`rig.scan.scan_mesh`) and check its texture files decode,
before anything else; fit the ICT head to it (:func:`rig.scan.register.register`:
similarity from the landmark file, identity coefficients, Laplacian-regularised
closest-point refinement, rigid parts following); carry ICT's 57 expressions onto the
fitted identity (:mod:`rig.scan.expression_transfer`: deformation transfer or ICT's additive deltas on
the skin, the rigid parts' motions conjugated; lid and lip closure measured in ``fit_report.json``); then convert it exactly as ``import-ict`` converts ICT's head
(:func:`rig.ict.importer.import_ict` with the fitted points), so the joints, skin
weights, blush and wrinkle values are re-derived the same way. A fit that diverges is
reported (ScanFitError naming the scan) and nothing is written.

Output folder ``OUT`` (written through temporary names, renamed at the end):
``<OUT name>.usdc`` (defaultPrim ``/ICTFace``, the same contract as ``ict_face``),
``LICENSE`` (ICT's MIT), ``LICENSE-scan.txt`` (the scan's licence, verbatim),
``ATTRIBUTION.md`` (both credits), ``fit_report.json`` (the fit's figures).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.scan.errors import ScanFitError
from rig.scan.expression_compare import expression_reshape
from rig.scan.expression_transfer import EXPRESSION_METHODS, METHOD_TEXT, transfer_expressions
from rig.scan.ict_head import load_ict_head
from rig.scan.landmarks import read_scan_landmarks
from rig.scan.register import FitResult, FitSettings, register
from rig.scan.scan_mesh import read_scan_obj

from pipeline.scan_textures import bind_textures, texture_files, transfer_scan_maps

REPO = Path(__file__).resolve().parents[1]
DEFAULT_FACEKIT = REPO.parent / "shared" / "assets" / "ict-facekit"
#: Where committed landmark files live when the scan's folder has none (``<scan stem>.landmarks.json``).
LANDMARK_FOLDERS = (REPO / "scenes" / "assets" / "lee_perry_smith",)
MAP_NAMES = ("color", "specular", "normal", "displacement")


@dataclass(frozen=True)
class ScanFitReport:
    """What ``fit_scan`` wrote and measured. asset: the .usdc; seconds: wall time per step."""

    asset: Path
    fit: FitResult
    seconds: dict


def find_landmarks(scan: Path, landmarks: Path | None) -> Path:
    """The landmark file: ``landmarks`` if given, else ``<stem>.landmarks.json`` beside the
    scan or in :data:`LANDMARK_FOLDERS`; ScanFitError naming the places looked in."""
    if landmarks is not None:
        return Path(landmarks)
    places = [scan.parent / f"{scan.stem}.landmarks.json"] + [d / f"{scan.stem}.landmarks.json" for d in LANDMARK_FOLDERS]
    for p in places:
        if p.is_file():
            return p
    raise ScanFitError("no landmark file for this scan (looked for " + ", ".join(map(str, places))
                       + "); pass --landmarks", file=scan)


def check_textures(maps: dict[str, Path]) -> dict[str, tuple[int, int, int]]:
    """Each map must exist and decode: name -> (width, height, channels); ScanFitError naming the file."""
    import OpenImageIO as oiio

    out = {}
    for name, path in maps.items():
        path = Path(path)
        if not path.is_file():
            raise ScanFitError(f"--{name} texture not found", file=path)
        inp = oiio.ImageInput.open(str(path))
        if inp is None:
            raise ScanFitError(f"--{name} texture does not decode: {oiio.geterror() or 'unknown format'}", file=path)
        try:
            spec = inp.spec()
            pixels = inp.read_image(0, 0, 0, spec.nchannels, "uint8")
            if pixels is None:
                raise ScanFitError(f"--{name} texture does not decode: {inp.geterror()}", file=path)
        finally:
            inp.close()
        out[name] = (spec.width, spec.height, spec.nchannels)
    return out


#: The extreme shapes the expression transfer is measured on: name -> shapes at weight 1.
CLOSURE_POSES = {"eyeBlink_L": ("eyeBlink_L",), "eyeBlink_R": ("eyeBlink_R",), "jawOpen": ("jawOpen",),
                 "jawOpen+mouthClose": ("jawOpen", "mouthClose"), "mouthFunnel": ("mouthFunnel",)}


def closure_report(facekit: Path, head, fitted: np.ndarray, reshape=None) -> dict:
    """For each of CLOSURE_POSES, ICT's and the fitted character's (transferred by
    ``reshape``, default additive) share of the eye seen through the lids and of the
    mouth's centre line seen into (:mod:`rig.scan.closure`; 0 = closed)."""
    from rig.ict.obj import read_expression_points, read_neutral_obj
    from rig.scan import ict_regions as R
    from rig.scan.closure import eye_visible_fraction, mouth_see_through_fraction

    mesh = read_neutral_obj(facekit / "generic_neutral_mesh.obj")
    corners = (int(head.landmarks[48]), int(head.landmarks[54]))  # Multi-PIE mouth corners
    reshape = reshape or transfer_expressions(head.neutral, fitted)
    out = {}
    for pose, names in CLOSURE_POSES.items():
        shapes = [read_expression_points(facekit / f"{n}.obj", mesh) for n in names]
        row = {}
        for who, pts in (("ict", head.neutral + sum(p - head.neutral for p in shapes)),
                         ("fitted", fitted + sum(reshape(n, p) - fitted for n, p in zip(names, shapes)))):
            row[who] = {"eye_L_visible": eye_visible_fraction(pts, head.triangles, R.EYEBALL_L),
                        "eye_R_visible": eye_visible_fraction(pts, head.triangles, R.EYEBALL_R),
                        "mouth_see_through": mouth_see_through_fraction(pts, head.triangles, corners)}
        out[pose] = row
    return out


#: How the 57 shapes are carried by default (rig/scan/expression_transfer.py): deformation
#: transfer, the lids held at ICT's additive deltas (transfer alone leaves a blink 6-7 % open).
DEFAULT_EXPRESSIONS = "mixed"


def fit_scan(scan: str | Path, out_dir: str | Path, *, maps: dict[str, Path] | None = None,
             landmarks: str | Path | None = None, facekit: str | Path = DEFAULT_FACEKIT,
             settings: FitSettings = FitSettings(), progress: bool = False,
             texture_resolution: int = 2048, expressions: str = DEFAULT_EXPRESSIONS) -> ScanFitReport:
    """Fit ICT's head to ``scan`` (OBJ with UVs) and write the character into ``out_dir``
    (module docstring). ``maps``: name (``MAP_NAMES``) -> texture file, checked before the
    fit; ``color`` and ``normal`` are carried into the skin at ``texture_resolution``
    (:mod:`pipeline.scan_textures`). ``expressions``: how the 57 shapes are carried
    (:data:`rig.scan.expression_transfer.EXPRESSION_METHODS`). Raises ScanFitError naming the file for bad input or a
    diverged fit."""
    from rig.ict.importer import import_ict

    t0 = time.perf_counter()
    scan = Path(scan)
    out = Path(out_dir)
    if expressions not in EXPRESSION_METHODS:
        raise ScanFitError(f"expressions {expressions!r}: expected one of {', '.join(EXPRESSION_METHODS)}", file=scan)
    maps = {k: Path(v) for k, v in (maps or {}).items()}
    mesh = read_scan_obj(scan)
    texture_info = check_textures(maps)
    lm_path = find_landmarks(scan, landmarks)
    scan_lm = read_scan_landmarks(lm_path, len(mesh.points))
    head, ict_mesh = load_ict_head(facekit)
    licence = _scan_licence(scan)
    t1 = time.perf_counter()
    fit = register(head, mesh, scan_lm, settings)
    t2 = time.perf_counter()
    report = _report(scan, lm_path, fit, texture_info)
    reshape, report["expressions"] = expression_reshape(Path(facekit), head, ict_mesh, fit.fitted_points, expressions)
    report["closure"] = closure_report(Path(facekit), head, fit.fitted_points, reshape)
    name = out.name or "scanfit"
    skin_maps, report["texture_transfer"] = transfer_scan_maps(ict_mesh, fit.fitted_points, mesh, fit.scan_to_ict,
                                                               maps, texture_resolution)
    t_tex = time.perf_counter()
    extra = [("fit_report.json", (json.dumps(report, indent=1, default=float) + "\n").encode()),
             *texture_files(name, skin_maps)]
    if licence is not None:
        extra.append(("LICENSE-scan.txt", licence.read_bytes()))
    asset = import_ict(facekit, out, progress=progress, reshape=reshape,
                       asset_name=f"{name}.usdc", extra_files=tuple(extra), identities=0,  # one identity
                       extra_layer_data=_layer_data(scan, fit), attribution_note=_attribution(scan, licence, fit, expressions),
                       edit_stage=(lambda path: bind_textures(path, name, skin_maps)) if skin_maps else None)
    t3 = time.perf_counter()
    seconds = {"read": t1 - t0, "fit": t2 - t1, "textures": t_tex - t2, "character": t3 - t_tex, "total": t3 - t0}
    tmp = out / ".fit_report.json.tmp"
    tmp.write_text(json.dumps({**report, "seconds": seconds}, indent=1, default=float) + "\n")
    os.replace(tmp, out / "fit_report.json")  # the timings added, atomically
    return ScanFitReport(asset, fit, seconds)


def _scan_licence(scan: Path) -> Path | None:
    """The scan's licence file beside it (``*License*.txt`` / ``LICENSE*``), if any."""
    found = sorted(scan.parent.glob("*[Ll]icen[sc]e*"))
    return found[0] if found else None


def _report(scan: Path, lm_path: Path, fit: FitResult, textures: dict) -> dict:
    s = fit.scan_to_ict
    return {"scan": scan.name, "landmarks": lm_path.name,
            "scan_to_ict": {"rotation": s.rotation.tolist(), "scale": s.scale, "translation": s.translation.tolist()},
            "landmark_rms_cm": fit.landmark_rms_cm, "identity_coefficients": fit.coefficients.round(4).tolist(),
            "fit_error_mm": fit.error_mm, "textures": textures, "log": fit.log}


def _layer_data(scan: Path, fit: FitResult) -> dict:
    return {"facerender:converter": "pipeline.scan_fit.fit_scan (rig.ict.import_ict on the fitted identity)",
            "facerender:scan": scan.name,
            "facerender:fitErrorMm": {k: float(v) for k, v in fit.error_mm.items()},
            "facerender:identityCoefficients": json.dumps([round(float(c), 4) for c in fit.coefficients])}


def _attribution(scan: Path, licence: Path | None, fit: FitResult, method: str = DEFAULT_EXPRESSIONS) -> str:
    text = licence.read_text(errors="replace").strip() if licence is not None else "(no licence file found beside the scan)"
    e = fit.error_mm
    return f"""
## The scanned identity

The head's shape is fitted to the scan `{scan.name}` (`facerender fit-scan`, pipeline/scan_fit.py):

> {text}

The scan's licence is copied verbatim to `LICENSE-scan.txt`; keep it, and this credit, with
the asset and anything derived from it. Fit: similarity from 68 landmarks, {len(fit.coefficients)}
ICT identity coefficients, Laplacian-regularised closest-point refinement; scan-to-fit
distance over the face {e['median']:.2f} mm median, {e['p95']:.2f} mm p95 ({e['count']} scan vertices).
ICT's 57 expressions are carried onto the skin by {METHOD_TEXT[method]} and as conjugated rigid
motions on the teeth and eyeballs (rig/scan/expression_transfer.py).
"""
