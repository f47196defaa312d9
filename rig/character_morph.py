"""A character that morphs into another of the same topology: the ``characterMorph`` DOF.

The source lecture's "full-body morphing": one DOF (0 = the base character, 1 = the other)
interpolates positions, normals, joint placement, expression shapes and texture maps.
:func:`write_character_morph` writes it as a small layer over the base asset (a sublayer:
the base's data is not copied), derived from the two committed assets::

    characterMorph                    control, 0..1 (the one a shot keys)
    characterMorphRest                blendShape channel ``characterMorphRest`` = characterMorph
    characterMorph_<joint>            translate DOF per joint that moves = characterMorph · |Δt|
    morph_<shape>                     blendShape channel ``morph_<shape>`` = <shape> · characterMorph
    characterMorphMaps                material blend of the face (base → other's) = characterMorph

UsdSkel semantics (blend shapes move the rest points, *then* LBS): the joints' rest
translations interpolate as joint-translation animation (the ``translate`` DOFs, in the
parent's space), and the bind transforms stay the base's. With translation-only bind and
rest transforms (the ICT importer's), a point skinned at morph m with no other motion is
``p + m · Σ_j w_j Δb_j`` (Δb: the joints' bind-position change), so the rest blend shape
is taken in the bind pose: ``δ = (P_other − P_base) − W Δb``; then p(m) = P_base + m (P_other
− P_base) exactly, and joint j sits at b_j + m Δb_j. Normals: δn = N_other − N_base (pure
translations do not turn normals). Expression shapes interpolate by ``morph_<shape>``, the
difference of the two characters' shapes, weighted ``w · m`` (a product UsdSkel cannot
form itself, so the rig's expressions compute it and UsdSkel sees plain channel weights).

Skin weights: UsdSkel has one set of weights per mesh, so the morph character skins with
the base's. At any pose without joint rotations (every expression: no DOF turns the jaw)
that is exact at both ends; under a head or eye turn the points where the two characters'
weights differ (the scanned character's are re-derived on its own shape) move as the base's
weights say. Blush/wrinkle regions stay the base's; the expression shapes' blush and wrinkle
offsets interpolate with them. The identity shapes (``identity000`` …) get no difference
shape: they are ICT's additive basis on either head.

Texture maps: the face's material blends (Mitsuba ``blendbsdf``, the ``blend`` material DOF of
:mod:`rig.dof`) from the base's ``M_Face`` into a copy of the other's (``M_Face_morphTarget``,
its image files read from the other asset's folder). The DOF names both materials relative to
the character's SkelRoot (``Looks/M_Face``), so the morph renders wherever a shot references it.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import numpy as np

from .errors import RigError
from .morph_dof import MORPH_DOF

_IDENTITY = re.compile(r"identity\d{3}\Z")  # rig/ict/identity_shapes.py's channels
STORE_ABOVE = 1e-3  # blush/wrinkle offsets below this are dropped (as rig.ict.blush_wrinkle.STORE_ABOVE)

REST_CHANNEL = "characterMorphRest"
MAPS_DOF = "characterMorphMaps"
SHAPE_PREFIX = "morph_"
SKIN_MATERIAL = "M_Face"
TARGET_SUFFIX = "_morphTarget"
#: A difference shape keeps a point whose offset differs by more than this (cm: 0.1 um, far below
#: the 1e-5 × bbox ≈ 3e-4 cm the rig is checked to) ...
OFFSET_EPSILON_CM = 1e-5
#: ... or whose normal offset differs by more than this (0.57 deg; the shapes' normal offsets
#: differ by a little everywhere, as the two faces' normals do: 1e-3 would store 2x the points).
NORMAL_EPSILON = 1e-2


def _head(stage, file):
    from pxr import UsdGeom, UsdSkel

    root = stage.GetDefaultPrim()
    if not root or not root.IsA(UsdSkel.Root):
        raise RigError("the default prim is not a SkelRoot", file=file)
    meshes = [p for p in root.GetChildren() if p.IsA(UsdGeom.Mesh) and p.HasAPI(UsdSkel.BindingAPI)]
    if len(meshes) != 1:
        raise RigError(f"{len(meshes)} skinned meshes under {root.GetPath()}; a morph needs exactly one", file=file)
    return root, meshes[0]


def _translations(mats, what: str, file) -> np.ndarray:
    """(J, 3) translations of 4×4 matrices that must be pure translations."""
    m = np.array([np.array(x) for x in mats], np.float64).reshape(-1, 4, 4)
    if np.abs(m[:, :3, :3] - np.eye(3)).max() > 1e-9:
        raise RigError(f"{what} are not pure translations; the morph's joint interpolation assumes them", file=file)
    return m[:, 3, :3]


class _Character:
    """What the morph reads of one character (numpy, skin space, cm)."""

    def __init__(self, path: Path):
        from pxr import Usd, UsdGeom, UsdSkel

        self.path = Path(path)
        self.stage = Usd.Stage.Open(str(path))
        if self.stage is None:
            raise RigError("cannot open", file=str(path))
        root, head = _head(self.stage, str(path))
        self.root, self.head = root.GetPath(), head.GetPath()
        mesh = UsdGeom.Mesh(head)
        self.points = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
        self.normals = np.asarray(mesh.GetNormalsAttr().Get(), np.float64)
        self.topology = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
        binding = UsdSkel.BindingAPI(head)
        if not Gf_is_identity(binding.GetGeomBindTransformAttr().Get()):
            raise RigError("geomBindTransform is not the identity", file=str(path), prim=str(self.head))
        skel = UsdSkel.Skeleton(self.stage.GetPrimAtPath(binding.GetSkeletonRel().GetTargets()[0]))
        self.joints = [str(j) for j in skel.GetJointsAttr().Get()]
        self.skeleton = skel.GetPath()
        self.bind = _translations(skel.GetBindTransformsAttr().Get(), "bindTransforms", str(path))
        self.rest = _translations(skel.GetRestTransformsAttr().Get(), "restTransforms", str(path))
        ji = binding.GetJointIndicesPrimvar()
        k = ji.GetElementSize()
        idx = np.asarray(ji.Get()).reshape(-1, k)
        w = np.asarray(binding.GetJointWeightsPrimvar().Get(), np.float64).reshape(-1, k)
        self.weights = np.zeros((len(self.points), len(self.joints)))
        np.add.at(self.weights, (np.repeat(np.arange(len(idx)), k), idx.reshape(-1)), w.reshape(-1))
        self.channels = [str(c) for c in binding.GetBlendShapesAttr().Get()]
        self.targets = [str(t) for t in binding.GetBlendShapeTargetsRel().GetTargets()]

    def dense_shape(self, channel: str) -> tuple[np.ndarray, np.ndarray, dict]:
        """(N, 3) offsets, (N, 3) normal offsets and attribute name -> (N,) offsets of ``channel``."""
        from pxr import UsdSkel

        prim = self.stage.GetPrimAtPath(self.targets[self.channels.index(channel)])
        bs = UsdSkel.BlendShape(prim)
        if bs.GetInbetweens():
            raise RigError(f"blend shape {channel!r} has in-betweens; the morph handles plain shapes only",
                           file=str(self.path), prim=str(prim.GetPath()))
        n = len(self.points)
        idx = bs.GetPointIndicesAttr().Get()
        idx = np.arange(n) if idx is None or len(idx) == 0 else np.asarray(idx)
        off, noff = np.zeros((n, 3)), np.zeros((n, 3))
        off[idx] = np.asarray(bs.GetOffsetsAttr().Get(), np.float64)
        if bs.GetNormalOffsetsAttr().HasAuthoredValue():
            noff[idx] = np.asarray(bs.GetNormalOffsetsAttr().Get(), np.float64)
        attrs = {}
        for a in prim.GetAttributes():
            if a.GetName().startswith("facerender:offsets:"):
                v = np.zeros(n)
                v[idx] = np.asarray(a.Get(), np.float64)
                attrs[a.GetName().split(":", 2)[2]] = v
        return off, noff, attrs


def Gf_is_identity(m) -> bool:
    return m is None or np.allclose(np.array(m), np.eye(4))


def _check_same_topology(a: _Character, b: _Character) -> None:
    if len(a.points) != len(b.points) or not np.array_equal(a.topology, b.topology):
        raise RigError(f"{b.path} has another topology than {a.path} ({len(b.points)} vs {len(a.points)} points); "
                       "a morph needs the same mesh", file=str(b.path))
    if a.joints != b.joints:
        raise RigError(f"{b.path}: joints {b.joints} differ from {a.path}'s {a.joints}", file=str(b.path))


def rest_morph_offsets(a: _Character, b: _Character) -> tuple[np.ndarray, np.ndarray]:
    """The rest blend shape in the bind pose (module docstring): (N, 3) δ = (P_b − P_a) − W_a Δbind,
    and δn = N_b − N_a."""
    return (b.points - a.points) - a.weights @ (b.bind - a.bind), b.normals - a.normals


def _fmt(x: float) -> str:
    return f"{x:.9g}"


def _morph_dofs(a: _Character, b: _Character, controls, shape_channels: list[str]):
    """(new Dofs, expressions) of the morph (module docstring)."""
    from .dof import Dof

    dofs = [Dof(MORPH_DOF, "control", 0.0, 0.0, 1.0, True,
                doc=f"character morph: 0 = {a.path.stem}, 1 = {b.path.stem} (shape, joints, maps)"),
            Dof(REST_CHANNEL, "blendShape", 0.0, 0.0, 1.0, True, target=REST_CHANNEL,
                doc=f"{MORPH_DOF}'s rest shape, taken in the bind pose")]
    exprs = {REST_CHANNEL: MORPH_DOF}
    for j, name in enumerate(a.joints):
        delta = b.rest[j] - a.rest[j]
        length = float(np.linalg.norm(delta))
        if length < 1e-9:
            continue
        dof = f"{MORPH_DOF}_{name.rsplit('/', 1)[-1]}"
        dofs.append(Dof(dof, "translate", 0.0, 0.0, length, True, target=name, axis=tuple(delta / length),
                        doc=f"{MORPH_DOF}'s move of joint {name} (cm, parent space)"))
        exprs[dof] = f"{MORPH_DOF} * {_fmt(length)}"
    for c in shape_channels:
        base = controls.table[c] if c in controls.table else None
        lo, hi = (min(base.minimum, 0.0), max(base.maximum, 0.0)) if base is not None else (-1.0, 1.0)
        dofs.append(Dof(SHAPE_PREFIX + c, "blendShape", 0.0, lo, hi, True, target=SHAPE_PREFIX + c,
                        doc=f"{c} of {b.path.stem} less {a.path.stem}'s, weighted {c} · {MORPH_DOF}"))
        exprs[SHAPE_PREFIX + c] = f"{c} * {MORPH_DOF}"
    dofs.append(Dof(MAPS_DOF, "material", 0.0, 0.0, 1.0, True, target=f"Looks/{SKIN_MATERIAL}",
                    parameter="blend", blend_with=f"Looks/{SKIN_MATERIAL}{TARGET_SUFFIX}",  # under the SkelRoot
                    doc=f"{MORPH_DOF}'s blend of the face material into {b.path.stem}'s maps"))
    exprs[MAPS_DOF] = MORPH_DOF
    return dofs, exprs


def _write_shape(stage, path: str, indices, offsets, normal_offsets, attrs=None) -> None:
    from pxr import Sdf, UsdSkel, Vt

    bs = UsdSkel.BlendShape.Define(stage, path)
    bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32)))
    bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(offsets, np.float32)))
    bs.CreateNormalOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(normal_offsets, np.float32)))
    for name, v in (attrs or {}).items():
        bs.GetPrim().CreateAttribute(f"facerender:offsets:{name}", Sdf.ValueTypeNames.FloatArray).Set(
            Vt.FloatArray.FromNumpy(np.asarray(v, np.float32)))


def _difference_shapes(stage, a: _Character, b: _Character, root: str) -> tuple[list[str], dict]:
    """``morph_<c>`` = b's shape c less a's, for every channel both have, written where they
    differ (sparse); returns (channels written, channel -> points stored)."""
    written, sizes = [], {}
    for c in a.channels:
        if c not in b.channels or _IDENTITY.match(c):
            continue  # identity shapes: ICT's additive basis on either head, kept as the base's
        oa, na, aa = a.dense_shape(c)
        ob, nb, ab = b.dense_shape(c)
        d, dn = ob - oa, nb - na
        dattr = {k: ab.get(k, 0.0) - aa.get(k, 0.0) for k in sorted(set(aa) | set(ab))}
        keep = (np.abs(d).max(1) > OFFSET_EPSILON_CM) | (np.linalg.norm(dn, axis=1) > NORMAL_EPSILON)
        for v in dattr.values():
            keep |= np.abs(v) > STORE_ABOVE
        if not keep.any():
            continue
        idx = np.flatnonzero(keep)
        _write_shape(stage, f"{root}/BlendShapes/{SHAPE_PREFIX}{c}", idx, d[idx], dn[idx],
                     {k: np.where(np.abs(v[idx]) > STORE_ABOVE, v[idx], 0.0) for k, v in dattr.items()
                      if np.any(np.abs(v[idx]) > STORE_ABOVE)})
        written.append(c)
        sizes[c] = int(len(idx))
    return written, sizes


def _copy_target_material(layer, b: _Character, out_dir: Path, root: str) -> None:
    """b's face material as ``<root>/Looks/M_Face_morphTarget`` in ``layer``, its texture files
    re-anchored relative to ``out_dir`` (the files stay in b's folder)."""
    from pxr import Sdf

    src_path = Sdf.Path(f"{b.root}/Looks/{SKIN_MATERIAL}")
    src_layer = b.stage.GetRootLayer()
    if not src_layer.GetPrimAtPath(src_path):
        raise RigError(f"no material {src_path} to morph into", file=str(b.path))
    dst = Sdf.Path(f"{root}/Looks/{SKIN_MATERIAL}{TARGET_SUFFIX}")
    Sdf.CreatePrimInLayer(layer, dst.GetParentPath())
    if not Sdf.CopySpec(src_layer, src_path, layer, dst):
        raise RigError(f"cannot copy {src_path}", file=str(b.path))
    spec = layer.GetPrimAtPath(dst)
    for shader in spec.nameChildren:
        for prop in shader.properties:
            if isinstance(prop, Sdf.AttributeSpec) and prop.typeName == Sdf.ValueTypeNames.Asset and prop.default:
                src_file = (b.path.parent / prop.default.path).resolve()
                prop.default = Sdf.AssetPath(os.path.relpath(src_file, out_dir.resolve()).replace(os.sep, "/"))
            if isinstance(prop, Sdf.AttributeSpec):
                conns = list(prop.connectionPathList.explicitItems)
                if conns:
                    prop.connectionPathList.explicitItems = [p.ReplacePrefix(src_path, dst) for p in conns]


def write_character_morph(base: str | Path, other: str | Path, out: str | Path) -> dict:
    """Write ``out`` (a .usdc sublayering ``base``, relative path): ``base`` (a character
    asset) with the ``characterMorph`` DOF into ``other`` (same topology and joints). Returns
    figures for the report: rest offset sizes, difference shapes and their points. Written to a temporary name and renamed: nothing
    half-written. RigError naming the file for characters that cannot morph."""
    from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

    from .controls import RigSpec, read_controls, write_controls
    from .dof import DofTable

    base, other, out = Path(base), Path(other), Path(out)
    a, b = _Character(base), _Character(other)
    _check_same_topology(a, b)
    controls = read_controls(a.stage, str(a.root), str(base))
    if controls is None:
        raise RigError("the base character has no Controls prim", file=str(base))
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=out.suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    tmp.unlink()
    try:
        stage = Usd.Stage.CreateNew(str(tmp))
        layer = stage.GetRootLayer()
        layer.subLayerPaths.append(os.path.relpath(base.resolve(), out.parent.resolve()).replace(os.sep, "/"))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(a.stage))
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(a.stage))
        stage.SetDefaultPrim(stage.GetPrimAtPath(a.root))
        root = str(a.root)
        delta, dn = rest_morph_offsets(a, b)
        _write_shape(stage, f"{root}/BlendShapes/{REST_CHANNEL}", np.arange(len(a.points)), delta, dn)
        channels, sizes = _difference_shapes(stage, a, b, root)
        names = a.channels + [REST_CHANNEL] + [SHAPE_PREFIX + c for c in channels]
        binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(a.head))
        binding.CreateBlendShapesAttr().Set(Vt.TokenArray(names))
        binding.CreateBlendShapeTargetsRel().SetTargets(
            [Sdf.Path(t) for t in a.targets] + [Sdf.Path(f"{root}/BlendShapes/{n}") for n in names[len(a.channels):]])
        _copy_target_material(layer, b, out.parent, root)
        dofs, exprs = _morph_dofs(a, b, controls, channels)
        table = DofTable(tuple(controls.table) + tuple(dofs))
        rigs = []
        for spec in controls.rigs.values():
            mine = [d.name for d in dofs if not d.name.startswith(SHAPE_PREFIX)
                    or d.name[len(SHAPE_PREFIX):] in spec.dofs]
            rigs.append(RigSpec(spec.name, spec.dofs + tuple(mine), {**spec.expressions,
                                                                      **{n: exprs[n] for n in mine if n in exprs}},
                                spec.doc))
        write_controls(stage, root, table, rigs, groups=list(controls.groups.values()))
        figures = {"base": base.name, "other": other.name,
                   "rest_offset_max_cm": float(np.linalg.norm(b.points - a.points, axis=1).max()),
                   "joint_moves_cm": {j: float(np.linalg.norm(b.bind[i] - a.bind[i])) for i, j in enumerate(a.joints)},
                   "skin_weights_differ_at_points": int((np.abs(a.weights - b.weights).max(1) > 1e-6).sum()),
                   "difference_shapes": sizes}
        layer.customLayerData = {"facerender:converter": "rig.character_morph.write_character_morph",
                                 "facerender:morphBase": base.name, "facerender:morphOther": other.name,
                                 "facerender:morphFigures": str(figures)}
        layer.Save()
        temps = [(tmp, out)] + [(_temp_file(out.parent, name, data), out.parent / name)
                                for name, data in _credit_files(base, other, out)]
        for src, dst in temps:
            os.replace(src, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        for src, _ in locals().get("temps", ()):
            src.unlink(missing_ok=True)
        raise
    return figures


def _temp_file(folder: Path, name: str, data: bytes) -> Path:
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(tmp, 0o644)
    return Path(tmp)


def _credit_files(base: Path, other: Path, out: Path) -> list[tuple[str, bytes]]:
    """The licences of both characters (copied verbatim, as each asset carries them) and an
    ATTRIBUTION.md that points at theirs: the morph is derived from both."""
    files, seen = [], set()
    for folder in (base.parent, other.parent):
        for f in sorted(folder.glob("LICENSE*")):
            if f.name not in seen:
                seen.add(f.name)
                files.append((f.name, f.read_bytes()))
    rel = {p: os.path.relpath(p.parent.resolve(), out.parent.resolve()).replace(os.sep, "/") for p in (base, other)}
    text = f"""# {out.name}: {base.stem} morphing into {other.stem}

Written by `rig/character_morph.py` (`make morph`) from the two committed characters; it
sublayers `{rel[base]}/{base.name}` and reads `{rel[other]}/{other.name}`'s shape, joints
and face maps. Both characters' credits apply to it and to anything derived from it:

- `{rel[base]}/ATTRIBUTION.md` ({base.stem})
- `{rel[other]}/ATTRIBUTION.md` ({other.stem})

The licences are copied here verbatim: {", ".join(f"`{n}`" for n, _ in files)}.
"""
    return files + [("ATTRIBUTION.md", text.encode())]


def main(argv=None) -> int:
    import argparse
    import json

    p = argparse.ArgumentParser(prog="python -m rig.character_morph", description=__doc__.split("\n")[0])
    p.add_argument("base", help="the character at morph 0 (a .usdc asset)")
    p.add_argument("other", help="the character at morph 1 (same topology and joints)")
    p.add_argument("-o", "--output", required=True, help="the morph layer to write (.usdc)")
    args = p.parse_args(argv)
    print(json.dumps(write_character_morph(args.base, args.other, args.output), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
