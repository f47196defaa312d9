"""The scan's maps carried into the fitted character's skin (``facerender fit-scan``'s
texture step): :func:`shading.texture_transfer.transfer_maps` from the scan onto ICT's
``M_Face`` UV layout (colour de-lit into ``albedo``, the tangent normal map retargeted;
the procedural maps fill where the scan has no data), written as image files and read by
the character's ``M_Face`` material through ``UsdUVTexture``.

Files (beside the .usdc): ``<name>_albedo.png`` (sRGB-encoded 8-bit, linear Rec.709 when
decoded) and ``<name>_normal.png`` (raw, ``0.5 n + 0.5``, x along +u, y along +v).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.ict.obj import ObjMesh
from rig.scan.scan_mesh import ScanMesh
from rig.scan.similarity import Similarity

#: scan map option -> (transfer map name, how read_map decodes it)
MAP_KINDS = {"color": ("albedo", "colour"), "normal": ("normal", "normal")}
SKIN_MATERIAL = "M_Face"


def transfer_scan_maps(ict_mesh: ObjMesh, fitted: np.ndarray, scan: ScanMesh, scan_to_ict: Similarity,
                       maps: dict[str, Path], resolution: int) -> tuple[dict[str, np.ndarray], dict]:
    """(name -> (R, R, C) float32 maps in M_Face's layout, figures). ``fitted``: (N, 3) cm,
    the fitted head in skin space; the scan is brought there by ``scan_to_ict``."""
    from shading.skin_textures import base_maps
    from shading.texture_transfer import read_map, transfer_maps

    source = {MAP_KINDS[k][0]: read_map(p, MAP_KINDS[k][1]) for k, p in maps.items() if k in MAP_KINDS}
    if not source:
        return {}, {}
    counts = ict_mesh.face_counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces = ict_mesh.groups[SKIN_MATERIAL]
    corners = starts[faces][:, None] + np.arange(4)[None, :]  # M_Face is quads (the importer's data)
    albedo, _, normal = base_maps(resolution)
    report: dict = {}
    t0 = time.perf_counter()
    out, coverage = transfer_maps(fitted, ict_mesh.face_vertex_indices[corners], ict_mesh.uv,
                                  ict_mesh.face_uv_indices[corners], scan_to_ict.apply(scan.points),
                                  scan.triangles, scan.uv, scan.triangle_uv, source, resolution,
                                  {"albedo": albedo, "normal": normal}, max_distance=2.0, report=report)
    report["seconds_total"] = time.perf_counter() - t0
    report["coverage"] = float(coverage.mean())
    return out, report


def encode_png(image: np.ndarray, srgb: bool) -> bytes:
    """8-bit PNG bytes of an (R, R, C) float32 image (row 0 at the top)."""
    import colour
    import OpenImageIO as oiio

    img = np.clip(image, 0.0, 1.0)
    if srgb:  # the file's encoding, not a display view: UsdUVTexture's sRGB decodes it back
        img = colour.cctf_encoding(img, function="sRGB")
    data = np.ascontiguousarray((img * 255.0 + 0.5).astype(np.uint8))
    fd, tmp = tempfile.mkstemp(suffix=".png")
    os.close(fd)
    try:
        o = oiio.ImageOutput.create(tmp)
        o.open(tmp, oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2], "uint8"))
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
    return tuple(files)


def bind_textures(stage_path: Path, name: str, maps: dict[str, np.ndarray]) -> None:
    """Author ``UsdUVTexture`` readers of the texture files on /ICTFace/Looks/M_Face
    (diffuseColor from the albedo, normal from the normal map), saving ``stage_path``."""
    from pxr import Sdf, Usd, UsdShade

    stage = Usd.Stage.Open(str(stage_path))
    look = f"/ICTFace/Looks/{SKIN_MATERIAL}"
    surface = UsdShade.Shader(stage.GetPrimAtPath(f"{look}/PreviewSurface"))
    st = UsdShade.Shader.Define(stage, f"{look}/stReader")
    st.CreateIdAttr("UsdPrimvarReader_float2")
    st.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    for map_name, input_name, space, scale, bias in (
            ("albedo", "diffuseColor", "sRGB", (1, 1, 1, 1), (0, 0, 0, 0)),
            ("normal", "normal", "raw", (2, 2, 2, 1), (-1, -1, -1, 0))):
        if map_name not in maps:
            continue
        tex = UsdShade.Shader.Define(stage, f"{look}/{map_name}Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(f"./{name}_{map_name}.png"))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(scale)
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(bias)
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st.ConnectableAPI(), "result")
        value_type = Sdf.ValueTypeNames.Color3f if input_name == "diffuseColor" else Sdf.ValueTypeNames.Normal3f
        inp = surface.GetInput(input_name) or surface.CreateInput(input_name, value_type)
        inp.ConnectToSource(tex.ConnectableAPI(), "rgb", UsdShade.AttributeType.Output, Sdf.ValueTypeNames.Float3)
    stage.GetRootLayer().Save()
