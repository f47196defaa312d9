"""``facerender bench transfer``: the scan's maps into the ICT face's UV layout, seconds per resolution.

The workload: the ICT neutral head (``../shared/assets/ict-facekit/generic_neutral_mesh.obj``;
its ``M_Face`` faces, UV tile (0, 0)) and the Lee Perry-Smith scan with its four maps
(``../shared/assets/lee-perry-smith/``), the scan put into ICT's space (cm) by a similarity
transform from 9 landmarks (:data:`SCAN_LANDMARK_PIXELS`: points picked on the scan's colour
map, against ICT's Multi-PIE landmark vertices) — a crude alignment, good to a few mm, that
stands in for ``fit-scan``'s fit here: the cost of the transfer does not depend on it.

Per resolution R it times :func:`shading.texture_transfer.transfer_maps` (albedo de-lit,
normal, height, specular; the procedural maps as the fallback) and prints its stages. The
peer, from the same run, is the obvious NumPy projection: the nearest scan vertex of each
texel point, brute force in chunks, timed on a fixed sample of texels and given per texel
beside the project's projection per texel (two Mitsuba rays per texel, and the maps sampled
there: the peer does less work). ``--json`` prints one object: ``{"2048": {"total_s": …,
"project_us_per_texel": …,
"numpy_nearest_us_per_texel": …, …}, …}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import rig.backend  # noqa: F401  (libLLVM before drjit)
from pipeline.bench.bench_args import positive_int_list

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "assets"
SCAN_DIR = SHARED / "lee-perry-smith"
ICT_DIR = SHARED / "ict-facekit"
DEFAULT_RESOLUTIONS = (2048, 4096)
PEER_SAMPLE = 20000  # texels the NumPy peer projects (it is O(texels × scan vertices))

#: Multi-PIE landmark index → (column, row) of the point on ``Map-COL.jpg`` (1024², picked by
#: eye: eye corners 36/39/42/45, nose tip 30, nose base 33, mouth corners 48/54, chin 8).
SCAN_LANDMARK_PIXELS = {36: (400, 305), 39: (465, 303), 42: (555, 303), 45: (620, 308), 30: (512, 395),
                        33: (512, 420), 48: (455, 478), 54: (568, 478), 8: (505, 620)}


def scan_point_at_pixel(mesh, col: int, row: int, size: int = 1024) -> np.ndarray:
    """The scan's surface point (3,) whose UV is texel (col, row) of a ``size``² map (row 0 at v = 1);
    ``mesh`` a :class:`rig.scan.scan_mesh.ScanMesh`."""
    uv = np.array([(col + 0.5) / size, 1.0 - (row + 0.5) / size])
    a, b, c = (mesh.uv[mesh.triangle_uv[:, i]] for i in range(3))
    e1, e2, ep = b - a, c - a, uv - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-14
    det = np.where(ok, det, 1.0)
    w1 = (ep[:, 0] * e2[:, 1] - ep[:, 1] * e2[:, 0]) / det
    w2 = (e1[:, 0] * ep[:, 1] - e1[:, 1] * ep[:, 0]) / det
    inside = np.flatnonzero(ok & (w1 >= 0) & (w2 >= 0) & (w1 + w2 <= 1))
    if not len(inside):
        raise ValueError(f"{mesh.path}: no face's UVs contain texel ({col}, {row})")
    i = inside[0]
    p = mesh.points[mesh.triangles[i]]
    return p[0] + w1[i] * (p[1] - p[0]) + w2[i] * (p[2] - p[0])


def workload():
    """(target arrays, source arrays, source maps) of the bench (module docstring)."""
    from rig.ict.obj import read_neutral_obj
    from rig.scan.scan_mesh import read_scan_obj
    from rig.scan.similarity import umeyama
    from shading.texture_transfer import read_map

    for path in (SCAN_DIR / "LeePerrySmith.obj", ICT_DIR / "generic_neutral_mesh.obj"):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: missing (the bench needs ../shared/assets)")
    ict = read_neutral_obj(ICT_DIR / "generic_neutral_mesh.obj")
    scan = read_scan_obj(SCAN_DIR / "LeePerrySmith.obj")
    landmarks = json.loads((ICT_DIR / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
    picked = np.array([scan_point_at_pixel(scan, *px) for px in SCAN_LANDMARK_PIXELS.values()])
    scan_cm = umeyama(picked, ict.points[[landmarks[k] for k in SCAN_LANDMARK_PIXELS]]).apply(scan.points)
    counts = ict.face_counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces = ict.groups["M_Face"]
    k = (starts[faces][:, None] + np.arange(4)[None, :])  # M_Face is all quads
    if not (counts[faces] == 4).all():
        raise ValueError(f"{ict.path}: M_Face is expected to be quads")
    target = (ict.points, ict.face_vertex_indices[k], ict.uv, ict.face_uv_indices[k])
    source = (scan_cm, scan.triangles, scan.uv, scan.triangle_uv)
    maps = {"albedo": read_map(SCAN_DIR / "Map-COL.jpg", "colour"),
            "specular": read_map(SCAN_DIR / "Map-SPEC.jpg", "raw"),
            "normal": read_map(SCAN_DIR / "Infinite-Level_02_Tangent_SmoothUV.jpg", "normal"),
            "height": read_map(SCAN_DIR / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg", "raw")}
    return target, source, maps


def numpy_nearest_us(points: np.ndarray, scan_points: np.ndarray, chunk: int = 2000) -> float:
    """µs per point of the NumPy peer: the nearest scan vertex by brute force."""
    t0 = time.perf_counter()
    sq = (scan_points ** 2).sum(axis=1)
    for i in range(0, len(points), chunk):
        p = points[i:i + chunk].astype(np.float64)
        np.argmin(sq[None, :] - 2.0 * p @ scan_points.T, axis=1)
    return (time.perf_counter() - t0) * 1e6 / max(len(points), 1)


def run(resolutions=DEFAULT_RESOLUTIONS, as_json: bool = False, out=None) -> dict:
    """Measure; print a table (or one JSON object) to ``out`` (None: sys.stdout); return the figures."""
    out = sys.stdout if out is None else out
    from shading.skin_textures import base_maps
    from shading.texture_transfer import transfer_maps

    target, source, maps = workload()
    result = {}
    for R in resolutions:
        albedo, _, normal = base_maps(R)
        report = {}
        t0 = time.perf_counter()
        transfer_maps(*target, *source, maps, R, {"albedo": albedo, "normal": normal}, max_distance=2.0,
                      report=report)
        total = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        pts = np.asarray(target[0], np.float64)
        sample = pts[rng.integers(0, len(pts), PEER_SAMPLE)]  # positions on the head, as texels have
        peer = numpy_nearest_us(sample, np.asarray(source[0], np.float64))
        rays_us = report["seconds"]["rays_sample"] * 1e6 / report["texels"]
        result[str(R)] = {"total_s": total, "stages_s": report["seconds"], "texels": report["texels"],
                          "covered": report["covered"], "project_us_per_texel": rays_us,
                          "numpy_nearest_us_per_texel": peer, "distance_cm": report["distance_cm"],
                          "delight": report.get("delight_albedo")}
    if as_json:
        print(json.dumps(result), file=out)
        return result
    print(f"facerender bench transfer — Lee Perry-Smith scan → ICT M_Face (albedo, specular, normal, height), "
          f"backend {rig.backend.MITSUBA_VARIANT}", file=out)
    print(f"{'R':>6} {'total s':>8} {'layout':>7} {'rays+sample':>12} {'delight':>8} {'blend+pad':>10} "
          f"{'project µs/texel':>17} {'numpy nearest µs/texel':>23} {'numpy/project':>14}", file=out)
    for R in resolutions:
        r = result[str(R)]
        st = r["stages_s"]
        print(f"{R:>6} {r['total_s']:>8.1f} {st['layout']:>7.1f} {st['rays_sample']:>12.1f} {st['delight']:>8.1f} "
              f"{st['blend_pad']:>10.1f} {r['project_us_per_texel']:>17.3f} {r['numpy_nearest_us_per_texel']:>23.3f} "
              f"{r['numpy_nearest_us_per_texel'] / r['project_us_per_texel']:>13.1f}x", file=out)
    first = result[str(resolutions[0])]
    print(f"coverage {first['covered']}/{first['texels']} texels; scan distance median "
          f"{first['distance_cm']['median']:.2f} cm, p95 {first['distance_cm']['p95']:.2f} cm "
          "(crude 9-landmark alignment)", file=out)
    if first["delight"]:
        b, a = first["delight"]["before"], first["delight"]["after"]
        print(f"baked light: directional {b['directional']:.3f} → {a['directional']:.3f}, occlusion "
              f"{b['occlusion']:.3f} → {a['occlusion']:.3f}, r² {b['r2']:.2f} → {a['r2']:.2f}, up/down "
              f"{b['up_down']:.3f} → {a['up_down']:.3f}, left/right {b['left_right']:.3f} → {a['left_right']:.3f}; "
              f"light from {np.round(b['light_direction'], 2).tolist()}", file=out)
    return result


def main(argv=None) -> int:
    """``facerender bench transfer [--json] [--resolutions 2048,4096]``."""
    parser = argparse.ArgumentParser(prog="facerender bench transfer", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--resolutions", type=positive_int_list("--resolutions"), default=DEFAULT_RESOLUTIONS,
                        help="comma-separated map resolutions R (default 2048,4096)")
    args = parser.parse_args(argv)
    try:
        run(args.resolutions, args.json)
    except FileNotFoundError as err:
        print(f"facerender bench transfer: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
