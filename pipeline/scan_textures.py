"""The scan's maps carried into the fitted character's skin (``facerender fit-scan``'s
texture step): :func:`shading.texture_transfer.transfer_maps` from the scan onto ICT's
``M_Face`` UV layout (colour de-lit into ``albedo``, the tangent normal map retargeted;
the procedural maps fill where the scan has no data), written as image files and read by
the character's ``M_Face`` material through ``UsdUVTexture``.

Files (beside the .usdc): ``<name>_albedo.png`` (sRGB-encoded 8-bit, linear Rec.709 when
decoded), ``<name>_normal.png`` (raw, ``0.5 n + 0.5``, x along +u, y along +v: the scan's
detail only, the renderer lays the procedural pores over it), ``<name>_specular.png`` (raw
8-bit grey + alpha: the sharp lobe's weight the scan's specular map implies, and where the
scan has data, feathered) and ``<name>_height.png`` (raw 8-bit grey: the displacement's fine
band, cm = ``2 HEIGHT_RANGE_CM · v − HEIGHT_RANGE_CM``; :mod:`shading.scan_height`).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.ict.obj import ObjMesh
from rig.scan.errors import ScanFitError
from rig.scan.scan_mesh import ScanMesh
from rig.scan.similarity import Similarity

#: scan map option -> (transfer map name, how read_map decodes it)
MAP_KINDS = {"color": ("albedo", "colour"), "normal": ("normal", "normal"), "specular": ("specular", "raw"),
             "displacement": ("height", "raw")}
SKIN_MATERIAL = "M_Face"
BACK_MATERIAL = "M_BackHead"  # the scalp and the back of the head: the scan's colour, tone-matched at the seam
HEIGHT_RANGE_CM = 0.02  # the height file's ± range (the fine band's p1/p99 is about ±0.007 cm)


def _prepared_sources(maps: dict[str, Path], scan: ScanMesh, scale_cm: float) -> tuple[dict, dict]:
    """(transfer source maps by name, figures): colour and normal as read; the displacement
    calibrated against the normal map and high-passed into cm, the specular map into the
    sharp lobe's weight plus a ``coverage`` map of ones (:mod:`shading.scan_height`)."""
    from shading.scan_height import (HEIGHT_HIGHPASS_CM, calibrate_height_scale, height_detail_cm, scan_texel_cm,
                                     specular_factor)
    from shading.skin_specular import SHARP_WEIGHT
    from shading.texture_transfer import read_map

    source = {MAP_KINDS[k][0]: read_map(p, MAP_KINDS[k][1]) for k, p in maps.items() if k in MAP_KINDS}
    figures: dict = {}
    if "specular" in source:
        factor, median = specular_factor(source["specular"])
        source["specular"] = np.clip(SHARP_WEIGHT * factor, 0.0, 1.0)
        figures["specular"] = {"median": median}
    if "height" in source:
        if "normal" not in source:
            raise ScanFitError("--displacement needs --normal (its scale is calibrated against it)",
                               file=maps["displacement"])
        disp = source["height"][..., 0]
        texel = scan_texel_cm(scan.points * scale_cm, scan.triangles, scan.uv, scan.triangle_uv,
                              source["normal"].shape[0])
        try:
            cal = calibrate_height_scale(disp, source["normal"], texel)
        except ValueError as err:
            raise ScanFitError(f"--displacement: {err}", file=maps["displacement"]) from None
        source["height"] = height_detail_cm(disp, cal["cm_per_unit"], texel * source["normal"].shape[0] / disp.shape[0])
        figures["height"] = {**cal, "normal_texel_cm": texel, "highpass_cm": HEIGHT_HIGHPASS_CM}
    if "specular" in source or "height" in source:
        source["coverage"] = np.ones((8, 8, 1), np.float32)
    return source, figures


def transfer_scan_maps(ict_mesh: ObjMesh, fitted: np.ndarray, scan: ScanMesh, scan_to_ict: Similarity,
                       maps: dict[str, Path], resolution: int) -> tuple[dict[str, np.ndarray], dict]:
    """(name -> (R, R, C) float32 maps in M_Face's layout, figures). ``fitted``: (N, 3) cm,
    the fitted head in skin space; the scan is brought there by ``scan_to_ict``."""
    from shading.skin_specular import SHARP_WEIGHT
    from shading.skin_textures import base_maps
    from shading.texture_transfer import transfer_maps

    source, figures = _prepared_sources(maps, scan, scan_to_ict.scale)
    if not source:
        return {}, {}
    counts = ict_mesh.face_counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces = ict_mesh.groups[SKIN_MATERIAL]
    corners = starts[faces][:, None] + np.arange(4)[None, :]  # M_Face is quads (the importer's data)
    albedo, _, _ = base_maps(resolution)
    R = int(resolution)
    # the normal file holds the scan's detail only (a flat fallback): the renderer lays the
    # procedural pores (shading.skin_microstructure) over it everywhere
    fallback = {"albedo": albedo, "normal": np.broadcast_to(np.float32([0, 0, 1]), (R, R, 3)).copy(),
                "specular": np.full((R, R, 1), SHARP_WEIGHT, np.float32), "height": np.zeros((R, R, 1), np.float32),
                "coverage": np.zeros((R, R, 1), np.float32)}
    report: dict = dict(figures)
    t0 = time.perf_counter()
    out, coverage = transfer_maps(fitted, ict_mesh.face_vertex_indices[corners], ict_mesh.uv,
                                  ict_mesh.face_uv_indices[corners], scan_to_ict.apply(scan.points),
                                  scan.triangles, scan.uv, scan.triangle_uv, source, resolution,
                                  {k: v for k, v in fallback.items() if k in source}, max_distance=2.0,
                                  report=report)
    report["seconds_total"] = time.perf_counter() - t0
    report["coverage"] = float(coverage.mean())
    if "albedo" in out:
        out["backhead_albedo"], report["backhead"] = _backhead_albedo(ict_mesh, fitted, scan, scan_to_ict,
                                                                      source["albedo"], out["albedo"], R // 2)
    return out, report


def _corners(ict_mesh: ObjMesh, group: str) -> np.ndarray:
    """(F, 4) face-corner indices of a quad group (ICT's skin groups are quads)."""
    counts = ict_mesh.face_counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces = ict_mesh.groups[group]
    if (counts[faces] != 4).any():
        raise ValueError(f"{ict_mesh.path}: {group} is not all quads")
    return starts[faces][:, None] + np.arange(4)[None, :]


def _sample_at_uv(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(M, C) of an (R, R, C) map at USD st ``uv`` (M, 2), wrapped into the unit tile."""
    from shading.texture_transfer import sample_bilinear

    return sample_bilinear(image, uv - np.floor(uv))


def _backhead_albedo(ict_mesh: ObjMesh, fitted: np.ndarray, scan: ScanMesh, scan_to_ict: Similarity,
                     scan_colour: np.ndarray, face_albedo: np.ndarray, resolution: int) -> tuple[np.ndarray, dict]:
    """The scan's de-lit colour on the back of the head (:data:`BACK_MATERIAL`'s UV island; the
    scan is a whole head), tone-matched to the face's albedo along the seam: per channel, the
    gain that makes its mean over the seam vertices (the points both groups share, sampled
    at each group's own UVs) the face map's. The procedural base fills where the scan has no
    data, its mean matched as on the face."""
    from shading.skin_textures import base_maps
    from shading.texture_transfer import transfer_maps

    back, face = _corners(ict_mesh, BACK_MATERIAL), _corners(ict_mesh, SKIN_MATERIAL)
    fallback, _, _ = base_maps(resolution)
    figures: dict = {}
    out, coverage = transfer_maps(fitted, ict_mesh.face_vertex_indices[back], ict_mesh.uv,
                                  ict_mesh.face_uv_indices[back], scan_to_ict.apply(scan.points), scan.triangles,
                                  scan.uv, scan.triangle_uv, {"albedo": scan_colour}, resolution,
                                  {"albedo": fallback}, max_distance=2.0, report=figures)
    albedo = out["albedo"]
    fv, bv = ict_mesh.face_vertex_indices[face].ravel(), ict_mesh.face_vertex_indices[back].ravel()
    seam = np.intersect1d(fv, bv)
    # each seam point's first corner in either group gives its UV there
    first = lambda verts, seam_ids: np.array([np.flatnonzero(verts == v)[0] for v in seam_ids])  # noqa: E731
    f_uv = ict_mesh.uv[ict_mesh.face_uv_indices[face].ravel()[first(fv, seam)]]
    b_uv = ict_mesh.uv[ict_mesh.face_uv_indices[back].ravel()[first(bv, seam)]]
    gain = (_sample_at_uv(face_albedo, f_uv).mean(axis=0)
            / np.maximum(_sample_at_uv(albedo, b_uv).mean(axis=0), 1e-6))
    albedo = np.clip(albedo * gain.astype(np.float32), 0.0, 1.0)
    after = np.abs(_sample_at_uv(albedo, b_uv) - _sample_at_uv(face_albedo, f_uv)).mean(axis=0)
    figures.update(seam_points=int(len(seam)), seam_gain=gain.tolist(), seam_abs_difference=after.tolist(),
                   coverage=float(coverage.mean()))
    return albedo, figures


def encode_png(image: np.ndarray, srgb: bool, bits: int = 8) -> bytes:
    """8- or 16-bit PNG bytes of an (R, R, C) float32 image in [0, 1] (row 0 at the top)."""
    import colour
    import OpenImageIO as oiio

    img = np.clip(image, 0.0, 1.0)
    if srgb:  # the file's encoding, not a display view: UsdUVTexture's sRGB decodes it back
        img = colour.cctf_encoding(img, function="sRGB")
    top, kind = (65535.0, np.uint16) if bits == 16 else (255.0, np.uint8)
    data = np.ascontiguousarray((img * top + 0.5).astype(kind))
    fd, tmp = tempfile.mkstemp(suffix=".png")
    os.close(fd)
    try:
        o = oiio.ImageOutput.create(tmp)
        o.open(tmp, oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2],
                                    "uint16" if bits == 16 else "uint8"))
        o.write_image(data)
        o.close()
        return Path(tmp).read_bytes()
    finally:
        Path(tmp).unlink(missing_ok=True)


def texture_files(name: str, maps: dict[str, np.ndarray]) -> tuple[tuple[str, bytes], ...]:
    """The (file name, bytes) pairs of the transferred maps."""
    files = []
    if "albedo" in maps:
        files.append((f"{name}_albedo.png", encode_png(maps["albedo"], srgb=True)))
    if "normal" in maps:
        files.append((f"{name}_normal.png", encode_png(0.5 * maps["normal"] + 0.5, srgb=False)))
    if "backhead_albedo" in maps:
        files.append((f"{name}_backhead_albedo.png", encode_png(maps["backhead_albedo"], srgb=True)))
    if "specular" in maps:  # grey: the sharp lobe's weight; alpha: where the scan has data
        files.append((f"{name}_specular.png", encode_png(np.concatenate([maps["specular"], maps["coverage"]], axis=2),
                                                         srgb=False)))
    if "height" in maps:
        # 8 bits are enough: 1.6 µm steps against the band's ±50 µm (16 bits tripled the file, noise)
        files.append((f"{name}_height.png", encode_png(0.5 + maps["height"] / (2 * HEIGHT_RANGE_CM), srgb=False)))
    return tuple(files)


def _bind(stage, look: str, input_name: str, file: str, space: str, scale, bias) -> None:
    """A ``UsdUVTexture`` of ``file`` (reading ``st``) connected to ``look``'s PreviewSurface
    ``inputs:<input_name>`` (its ``rgb``, or ``r`` for the scalar clearcoat and displacement)."""
    from pxr import Sdf, UsdShade

    surface = UsdShade.Shader(stage.GetPrimAtPath(f"{look}/PreviewSurface"))
    st = UsdShade.Shader(stage.GetPrimAtPath(f"{look}/stReader"))
    if not st:
        st = UsdShade.Shader.Define(stage, f"{look}/stReader")
        st.CreateIdAttr("UsdPrimvarReader_float2")
        st.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex = UsdShade.Shader.Define(stage, f"{look}/{Path(file).stem.rsplit('_', 1)[-1]}Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
    tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(scale)
    tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(bias)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st.ConnectableAPI(), "result")
    scalar = input_name in ("clearcoat", "displacement")
    value_type = (Sdf.ValueTypeNames.Color3f if input_name == "diffuseColor" else Sdf.ValueTypeNames.Float
                  if scalar else Sdf.ValueTypeNames.Normal3f)
    inp = surface.GetInput(input_name) or surface.CreateInput(input_name, value_type)
    inp.ConnectToSource(tex.ConnectableAPI(), "r" if scalar else "rgb", UsdShade.AttributeType.Output,
                        Sdf.ValueTypeNames.Float if scalar else Sdf.ValueTypeNames.Float3)


def bind_textures(stage_path: Path, name: str, maps: dict[str, np.ndarray]) -> None:
    """Author ``UsdUVTexture`` readers of the texture files on /ICTFace/Looks/M_Face
    (diffuseColor from the albedo, normal from the normal map, clearcoat — the sharp lobe —
    from the specular map's grey, displacement in cm from the height) and on M_BackHead
    (diffuseColor from its albedo), saving ``stage_path``."""
    from pxr import Usd

    stage = Usd.Stage.Open(str(stage_path))
    hr = HEIGHT_RANGE_CM
    for map_name, look, input_name, space, scale, bias in (
            ("albedo", SKIN_MATERIAL, "diffuseColor", "sRGB", (1, 1, 1, 1), (0, 0, 0, 0)),
            ("normal", SKIN_MATERIAL, "normal", "raw", (2, 2, 2, 1), (-1, -1, -1, 0)),
            ("specular", SKIN_MATERIAL, "clearcoat", "raw", (1, 1, 1, 1), (0, 0, 0, 0)),
            ("height", SKIN_MATERIAL, "displacement", "raw", (2 * hr, 2 * hr, 2 * hr, 1), (-hr, -hr, -hr, 0)),
            ("backhead_albedo", BACK_MATERIAL, "diffuseColor", "sRGB", (1, 1, 1, 1), (0, 0, 0, 0))):
        if map_name in maps:
            _bind(stage, f"/ICTFace/Looks/{look}", input_name, f"./{name}_{map_name}.png", space, scale, bias)
    stage.GetRootLayer().Save()
