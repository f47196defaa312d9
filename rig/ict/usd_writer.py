"""Writing the character's USD stage (layout: :mod:`rig.ict.importer`) and checking it with UsdSkel.

Materials
    One ``UsdPreviewSurface`` per MTL material: ``roughness`` from the Phong exponent Ns
    via the Beckmann equivalence alpha = sqrt(2 / (Ns + 2)) and UsdPreviewSurface's
    perceptual roughness = sqrt(alpha); ``metallic`` 0. The MTL's Kd are greys and it gives
    no opacity, so ``LOOK`` (a look choice, not data) sets the albedos and opacity < 1 on
    the thin eye layers and the lash cards. The raw MTL values are kept in the
    material's customData (``facerender:mtl``) for the shading stage.

Texture coordinates: ``primvars:st`` is faceVarying and indexed exactly as the OBJ's
``vt`` / ``f`` indices. ICT's u runs over 0..7 (one unit tile per part, UDIM-like); the
values are kept as they are.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..facs import author_facs
from .blend_shapes import SparseShape
from .blush_wrinkle import ATTRIBUTES
from .facekit import JOINTS, SKIN_GROUPS, IctImportError
from .identity_shapes import add_identity_dofs, is_identity
from .look import LOOK, PRIMVAR_MATERIALS, SKIN_MAP_RESOLUTION, SKIN_MAP_SEED, eye_map_recipes, vertex_shading
from .mouth_look import (MTL_SOURCE, ROUGHNESS_PRIMVAR, ROUGHNESS_PRIMVAR_MATERIALS, TRANSLUCENCY_ATTRIBUTE,
                         TRANSLUCENT, binding_groups, mouth_roughness)
from .obj import ObjMesh
from .rigging import DerivedRig


def _gf_translate(p: np.ndarray):
    from pxr import Gf

    return Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(*(float(v) for v in p)))


def _roughness_from_ns(ns: float) -> float:
    alpha = math.sqrt(2.0 / (ns + 2.0))
    return math.sqrt(alpha)


def write_stage(path: Path, mesh: ObjMesh, normals: np.ndarray, rig: DerivedRig, shapes: list[SparseShape],
                mtl: dict, mtl_path: Path, layer_data: dict, orientation: str, flush: np.ndarray,
                regions: dict | None = None) -> None:
    """Write the character to the new file ``path`` (crate) and check it with UsdSkel.

    normals: (N, 3) float64 unit vertex normals of the neutral, skin space. mtl: the MTL's
    materials (:func:`rig.ict.obj.read_mtl`), read from ``mtl_path``. layer_data: the layer's
    customLayerData. orientation: ``rightHanded`` or ``leftHanded``. flush: (N,) float32,
    where the ``blush`` DOF shows (``primvars:facerender:blush:region``).
    """
    from pxr import Kind, Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.GetRootLayer().customLayerData = layer_data

    root = UsdSkel.Root.Define(stage, "/ICTFace")
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)

    skel = _define_skeleton(stage, rig)
    head = _define_head(stage, mesh, normals, rig, orientation, flush, regions or {})
    _bind_skinning(head, skel, rig, shapes)
    _define_blend_shapes(stage, shapes)
    _define_materials(stage, head, mesh, mtl, mtl_path, eye_map_recipes(mesh, rig))

    # FACS action units, emotions and gaze/head controls as DOFs + expressions (rig/facs.py)
    author_facs(stage, "/ICTFace", [s.name for s in shapes if not is_identity(s.name)])
    add_identity_dofs(stage, "/ICTFace", [s.name for s in shapes if is_identity(s.name)])  # rig/ict/identity_shapes.py

    _validate(stage, path, len(mesh.points), len(shapes))
    stage.GetRootLayer().Save()


def _define_skeleton(stage, rig: DerivedRig):
    """/ICTFace/Skeleton: the joints, bindTransforms at the joint positions (skel space),
    restTransforms the offsets from the parent."""
    from pxr import UsdSkel, Vt

    skel = UsdSkel.Skeleton.Define(stage, "/ICTFace/Skeleton")
    skel.CreateJointsAttr(list(JOINTS))
    skel.CreateJointNamesAttr([j.rsplit("/", 1)[-1] for j in JOINTS])
    bind = [_gf_translate(p) for p in rig.joints]
    parent = [JOINTS.index(j.rsplit("/", 1)[0]) if "/" in j else -1 for j in JOINTS]
    rest = [_gf_translate(rig.joints[i] - (rig.joints[parent[i]] if parent[i] >= 0 else 0.0)) for i in range(len(JOINTS))]
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(bind))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))
    return skel


def _define_head(stage, mesh: ObjMesh, normals: np.ndarray, rig: DerivedRig, orientation: str, flush: np.ndarray,
                 regions: dict):
    """/ICTFace/Head: the neutral mesh with its normals, UVs, display colours and the shading
    attributes the rig blends."""
    from pxr import Gf, Sdf, UsdGeom, Vt

    head = UsdGeom.Mesh.Define(stage, "/ICTFace/Head")
    pts32 = mesh.points.astype(np.float32)
    head.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts32))
    head.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(mesh.face_counts))
    head.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.face_vertex_indices))
    head.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    head.CreateOrientationAttr(orientation)
    head.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
    head.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    head.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, pts32.min(0))), Gf.Vec3f(*map(float, pts32.max(0)))]))
    st = UsdGeom.PrimvarsAPI(head).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray.FromNumpy(mesh.uv.astype(np.float32)))
    st.SetIndices(Vt.IntArray.FromNumpy(mesh.face_uv_indices))
    display_colour, display_opacity = vertex_shading(mesh, rig)
    head.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(Vt.Vec3fArray.FromNumpy(display_colour))
    head.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.vertex).Set(Vt.FloatArray.FromNumpy(display_opacity))
    UsdGeom.PrimvarsAPI(head).CreatePrimvar(ROUGHNESS_PRIMVAR, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex
                                            ).Set(Vt.FloatArray.FromNumpy(mouth_roughness(mesh, normals)))

    # Shading attributes the rig blends (rig/character.py MeshAttribute; rig/ict/blush_wrinkle.py)
    head.GetPrim().CreateAttribute("facerender:attributes", Sdf.ValueTypeNames.TokenArray,
                                   variability=Sdf.VariabilityUniform).Set(list(ATTRIBUTES))
    UsdGeom.PrimvarsAPI(head).CreatePrimvar("facerender:blush:region", Sdf.ValueTypeNames.FloatArray,
                                            UsdGeom.Tokens.vertex).Set(Vt.FloatArray.FromNumpy(flush))
    for name, region in regions.items():  # other attributes' DOF regions (pallor)
        UsdGeom.PrimvarsAPI(head).CreatePrimvar(f"facerender:{name}:region", Sdf.ValueTypeNames.FloatArray,
                                                UsdGeom.Tokens.vertex).Set(Vt.FloatArray.FromNumpy(region))
    return head


def _bind_skinning(head, skel, rig: DerivedRig, shapes: list[SparseShape]) -> None:
    """The head's UsdSkel binding: skeleton, joint influences (2 per vertex), the identity
    geomBindTransform and the blend-shape targets."""
    from pxr import Gf, Sdf, UsdSkel, Vt

    binding = UsdSkel.BindingAPI.Apply(head.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray.FromNumpy(rig.joint_indices.reshape(-1)))
    binding.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray.FromNumpy(rig.joint_weights.reshape(-1)))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    binding.CreateBlendShapesAttr([s.name for s in shapes])
    binding.CreateBlendShapeTargetsRel().SetTargets([Sdf.Path(f"/ICTFace/BlendShapes/{s.name}") for s in shapes])


def _define_blend_shapes(stage, shapes: list[SparseShape]) -> None:
    """/ICTFace/BlendShapes/<name>: offsets, normal offsets, point indices, the non-zero
    attribute offsets and each shape's customData (gaze and jaw fits)."""
    from pxr import Gf, Sdf, UsdGeom, UsdSkel, Vt

    UsdGeom.Scope.Define(stage, "/ICTFace/BlendShapes")
    for s in shapes:
        bs = UsdSkel.BlendShape.Define(stage, f"/ICTFace/BlendShapes/{s.name}")
        bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(s.offsets))
        bs.CreateNormalOffsetsAttr(Vt.Vec3fArray.FromNumpy(s.normal_offsets))
        bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(s.indices))
        for attr_name, values in s.attributes.items():
            if np.any(values):
                bs.GetPrim().CreateAttribute(f"facerender:offsets:{attr_name}", Sdf.ValueTypeNames.FloatArray
                                             ).Set(Vt.FloatArray.FromNumpy(values))
        source = s.custom.get("facerender:identityBasis", f"{s.name}.obj")
        data = {"facerender:source": source, "facerender:maxDroppedOffsetCm": s.max_dropped_cm}
        for k, v in s.custom.items():
            if k == "facerender:identityBasis":
                continue
            if k.endswith("Rotation"):
                v = Gf.Quatf(v[0], Gf.Vec3f(v[1], v[2], v[3]))
            elif k.endswith("TranslationCm"):
                v = Gf.Vec3f(*v)
            data[k] = v
        bs.GetPrim().SetCustomData(data)


def _define_materials(stage, head, mesh: ObjMesh, mtl: dict, mtl_path: Path, eye_maps: dict) -> None:
    """/ICTFace/Looks/<M_Name>: one material per OBJ group, bound to the group's GeomSubset
    of the head (a partition of its faces); the mouth's lining is split out of M_BackHead
    into M_MouthSocket, with M_BackHead's MTL values (:func:`rig.ict.mouth_look.binding_groups`);
    eye_maps: material name -> its procedural eye map's values (rig.ict.look.eye_map_recipes)."""
    from pxr import UsdGeom, UsdShade, Vt

    UsdGeom.Scope.Define(stage, "/ICTFace/Looks")
    UsdShade.MaterialBindingAPI.Apply(head.GetPrim())
    bind_api = UsdShade.MaterialBindingAPI(head.GetPrim())
    for name, faces in binding_groups(mesh).items():
        source = MTL_SOURCE.get(name, name)
        if source not in mtl:
            raise IctImportError(f"{mtl_path}: material {source!r} (used by {mesh.path.name}) is not defined")
        mat = _define_material(stage, name, mtl[source])
        if name in eye_maps:
            _author_eye_map(mat.GetPrim(), eye_maps[name])
        subset = bind_api.CreateMaterialBindSubset(name, Vt.IntArray.FromNumpy(faces), UsdGeom.Tokens.face)
        UsdShade.MaterialBindingAPI.Apply(subset.GetPrim())
        UsdShade.MaterialBindingAPI(subset.GetPrim()).Bind(mat)
    bind_api.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.partition)


def _define_material(stage, name: str, m: dict):
    """/ICTFace/Looks/<name>: a UsdPreviewSurface from the MTL values ``m`` and the LOOK; the
    eye and lash materials read their colour or opacity from primvars; skin materials get
    the procedural skin-map recipe."""
    from pxr import Gf, Sdf, UsdShade, Vt

    mat = UsdShade.Material.Define(stage, f"/ICTFace/Looks/{name}")
    shader = UsdShade.Shader.Define(stage, f"/ICTFace/Looks/{name}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    look = LOOK.get(name, {})
    kd = look.get("diffuseColor", m.get("Kd", [0.18, 0.18, 0.18])[:3])
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*kd))
    roughness = look.get("roughness", _roughness_from_ns(m.get("Ns", [18.0])[0]))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    opacity = look.get("opacity", m.get("d", [1.0])[0])
    shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(float(opacity))
    for input_name in ("ior", "clearcoat", "clearcoatRoughness"):
        if input_name in look:
            shader.CreateInput(input_name, Sdf.ValueTypeNames.Float).Set(float(look[input_name]))
    readers = list(zip(("diffuseColor", "opacity"), PRIMVAR_MATERIALS.get(name, (None, None)),
                       (Sdf.ValueTypeNames.Float3, Sdf.ValueTypeNames.Float),
                       ("UsdPrimvarReader_float3", "UsdPrimvarReader_float")))
    if name in ROUGHNESS_PRIMVAR_MATERIALS:
        readers.append(("roughness", ROUGHNESS_PRIMVAR, Sdf.ValueTypeNames.Float, "UsdPrimvarReader_float"))
    for input_name, varname, value_type, shader_id in readers:
        if varname is None:
            continue
        reader = UsdShade.Shader.Define(stage, f"/ICTFace/Looks/{name}/{varname}Reader")
        reader.CreateIdAttr(shader_id)
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(varname)
        reader.CreateInput("fallback", value_type).Set(shader.GetInput(input_name).Get())
        shader.GetInput(input_name).ConnectToSource(reader.ConnectableAPI(), "result", UsdShade.AttributeType.Output,
                                                    value_type)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    if name in TRANSLUCENT:  # a scattering volume at final quality (shading/translucency.py)
        mat.GetPrim().CreateAttribute(TRANSLUCENCY_ATTRIBUTE, Sdf.ValueTypeNames.Float3,
                                      variability=Sdf.VariabilityUniform).Set(Gf.Vec3f(*TRANSLUCENT[name]))
    if name in SKIN_GROUPS:  # a per-frame skin texture set (shading/materials.py SkinMapsSpec)
        uniform = Sdf.VariabilityUniform
        mp = mat.GetPrim()
        mp.CreateAttribute("facerender:skinMaps", Sdf.ValueTypeNames.Token, variability=uniform).Set("procedural")
        mp.CreateAttribute("facerender:skinMaps:resolution", Sdf.ValueTypeNames.Int,
                           variability=uniform).Set(SKIN_MAP_RESOLUTION)
        mp.CreateAttribute("facerender:skinMaps:seed", Sdf.ValueTypeNames.Int, variability=uniform).Set(SKIN_MAP_SEED)
        mp.CreateAttribute("facerender:skinMaps:wrinkles", Sdf.ValueTypeNames.Bool,
                           variability=uniform).Set(name == "M_Face")
    mat.GetPrim().SetCustomData({"facerender:mtl": {k: Vt.FloatArray(v) for k, v in m.items()}})
    return mat


def _author_eye_map(prim, recipe: dict) -> None:
    """``facerender:eyeMap*`` on a Material prim (schema: shading.materials.EyeMapSpec)."""
    from pxr import Gf, Sdf

    uniform = Sdf.VariabilityUniform
    types = {"kind": (Sdf.ValueTypeNames.Token, str), "center": (Sdf.ValueTypeNames.Point3f, lambda v: Gf.Vec3f(*v)),
             "axis": (Sdf.ValueTypeNames.Vector3f, lambda v: Gf.Vec3f(*v)),
             "limbusDeg": (Sdf.ValueTypeNames.Float, float), "pupilDeg": (Sdf.ValueTypeNames.Float, float),
             "resolution": (Sdf.ValueTypeNames.Int, int), "seed": (Sdf.ValueTypeNames.Int, int)}
    for key, value in recipe.items():
        value_type, convert = types[key]
        name = "facerender:eyeMap" if key == "kind" else f"facerender:eyeMap:{key}"
        prim.CreateAttribute(name, value_type, variability=uniform).Set(convert(value))


def _validate(stage, path: Path, npoints: int, nshapes: int) -> None:
    """UsdSkel must see the head as skinned with valid influences and all blend shapes."""
    from pxr import Usd, UsdGeom, UsdSkel

    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/ICTFace"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    bindings = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    targets = [q for b in bindings for q in b.GetSkinningTargets()]
    if len(targets) != 1 or targets[0].GetPrim().GetPath() != "/ICTFace/Head":
        raise IctImportError(f"{path}: UsdSkel sees skinning targets {[str(q.GetPrim().GetPath()) for q in targets]}, want /ICTFace/Head")
    q = targets[0]
    if not q.HasJointInfluences() or q.GetNumInfluencesPerComponent() > 4:
        raise IctImportError(f"{path}: /ICTFace/Head: invalid joint influences")
    ok = q.ComputeJointInfluences()
    if not ok or len(ok[0]) != npoints * q.GetNumInfluencesPerComponent():
        raise IctImportError(f"{path}: /ICTFace/Head: UsdSkel cannot compute the joint influences")
    bsq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(stage.GetPrimAtPath("/ICTFace/Head")))
    if bsq.GetNumBlendShapes() != nshapes:
        raise IctImportError(f"{path}: /ICTFace/Head: UsdSkel sees {bsq.GetNumBlendShapes()} blend shapes, want {nshapes}")
    ok, reason = UsdGeom.Mesh(stage.GetPrimAtPath("/ICTFace/Head")).ValidateTopology(
        stage.GetPrimAtPath("/ICTFace/Head").GetAttribute("faceVertexIndices").Get(),
        stage.GetPrimAtPath("/ICTFace/Head").GetAttribute("faceVertexCounts").Get(),
        npoints,
    )
    if not ok:
        raise IctImportError(f"{path}: /ICTFace/Head: invalid topology: {reason}")
