"""Small UsdSkel test stages, built in memory with pxr (reused by other tests).

``full_rig_stage()`` exercises, in one SkelRoot:

* a 5-joint skeleton (non-trivial bind and rest transforms, a transformed
  Skeleton prim), ``skel:skeleton`` inherited from the SkelRoot;
* a SkelAnimation whose joint order differs from the skeleton's and covers
  only a subset (the rest keep restTransforms), with translations, rotations
  (large angles, for slerp) and non-uniform half3 scales sampled at
  irregular times, plus blendShapeWeights that go below 0 and above 1;
* ``/Char/Geo/Face`` under a translated/rotated/scaled Xform: elementSize 5
  influences (some weights not summing to 1), a per-mesh ``skel:joints``
  order, a non-identity ``skel:geomBindTransform``, vertex normals, sparse
  and dense blend shapes with normal offsets and in-betweens at weights
  -0.5, 0.4, 0.75 and 1.5, a channel the animation does not drive, UVs,
  GeomSubsets with materials;
* ``/Char/Geo/Prop``: rigid (constant) binding to two joints;
* ``/Char/Cap``: faceVarying normals, 2 influences.

``simple_rig_stage()`` is a minimal one-mesh rig for error tests to break.
Every builder returns a ``Usd.Stage``; ``save(stage, path)`` writes it.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

SKEL_JOINTS = ["Hips", "Hips/Spine", "Hips/Spine/Head", "Hips/Spine/Head/Jaw", "Hips/ArmL"]
ANIM_JOINTS = ["Hips/Spine/Head", "Hips", "Hips/Spine"]  # subset, other order
FACE_JOINT_ORDER = ["Hips/Spine/Head/Jaw", "Hips", "Hips/Spine/Head", "Hips/Spine", "Hips/ArmL"]
ANIM_TIMES = [1.0, 4.0, 10.0, 11.0]


def _quat(angle_deg, axis) -> Gf.Quatf:
    r = Gf.Rotation(Gf.Vec3d(*axis), angle_deg).GetQuat()
    return Gf.Quatf(r.GetReal(), Gf.Vec3f(r.GetImaginary()))


def _mat(t=(0, 0, 0), angle=0.0, axis=(0, 0, 1), s=(1, 1, 1)) -> Gf.Matrix4d:
    """USD row-vector matrix S·R·T (scale, then rotate, then translate)."""
    m_s = Gf.Matrix4d().SetScale(Gf.Vec3d(*s))
    m_r = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(*axis), angle))
    m_t = Gf.Matrix4d().SetTranslate(Gf.Vec3d(*t))
    return m_s * m_r * m_t


def grid(nx: int, ny: int, size=(2.0, 3.0), origin=(-1.0, 0.0, 0.0), wave=0.2):
    """A quad grid: (points (nx·ny, 3), counts, indices). Slightly wavy in z."""
    xs = np.linspace(0.0, size[0], nx) + origin[0]
    ys = np.linspace(0.0, size[1], ny) + origin[1]
    pts = np.array([(x, y, origin[2] + wave * math.sin(1.7 * x + 0.9 * y)) for y in ys for x in xs], np.float32)
    counts, idx = [], []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            counts.append(4)
            idx += [a, a + 1, a + nx + 1, a + nx]
    return pts, np.array(counts, np.int32), np.array(idx, np.int32)


def _define_mesh(stage, path, pts, counts, idx):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx))
    return mesh


def _vertex_normals(pts, counts, idx):
    n = np.zeros_like(pts, dtype=np.float64)
    k = 0
    for c in counts:
        f = idx[k:k + c]
        a, b, d = pts[f[0]], pts[f[1]], pts[f[-1]]
        fn = np.cross(b - a, d - a)
        n[f] += fn
        k += c
    return (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)


def _skeleton(stage, path, transform=True):
    skel = UsdSkel.Skeleton.Define(stage, path)
    skel.CreateJointsAttr(SKEL_JOINTS)
    rest = [
        _mat((0, 0.5, 0), 10, (0, 0, 1)),
        _mat((0, 1.0, 0), -15, (1, 0, 0)),
        _mat((0, 1.2, 0.1), 20, (0, 1, 0), (1.0, 1.1, 0.9)),
        _mat((0, -0.2, 0.3), 5, (1, 0, 0)),
        _mat((0.8, 0.4, 0), 80, (0, 0, 1)),
    ]
    parents = [-1, 0, 1, 2, 0]
    world = []
    for j, p in enumerate(parents):
        world.append(rest[j] if p < 0 else rest[j] * world[p])  # row-vector: local * parent
    # Bind pose a little different from rest (as exported rigs often are).
    bind = [w * _mat((0.01 * j, 0, 0)) for j, w in enumerate(world)]
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(bind))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))
    if transform:
        UsdGeom.Xformable(skel.GetPrim()).AddTransformOp().Set(_mat((0.3, -0.2, 0.1), 12, (0, 1, 0)))
    return skel


def _animation(stage, path, *, blend_shapes=("smile", "blink", "jawOpen")):
    anim = UsdSkel.Animation.Define(stage, path)
    anim.CreateJointsAttr(ANIM_JOINTS)
    anim.CreateBlendShapesAttr(list(blend_shapes))
    tr, ro, sc = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr()
    bw = anim.CreateBlendShapeWeightsAttr()
    for k, t in enumerate(ANIM_TIMES):
        tr.Set(Vt.Vec3fArray([Gf.Vec3f(0, 1.2 + 0.1 * k, 0.1 * k), Gf.Vec3f(0.2 * k, 0.5, 0),
                              Gf.Vec3f(0, 1.0, -0.05 * k)]), t)
        ro.Set(Vt.QuatfArray([_quat(35 * k, (0, 1, 0)), _quat(-20 + 25 * k, (1, 0.3, 0)),
                              _quat(160 * (k % 2) - 10 * k, (0.2, 0.1, 1))]), t)
        sc.Set(Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0 + 0.15 * k, 0.9), Gf.Vec3h(1.0, 1.0, 1.0),
                              Gf.Vec3h(1.0 - 0.1 * k, 1.0, 1.0 + 0.05 * k)]), t)
        weights = [(-1.0, 0.0, 0.2), (0.2, 0.5, 1.0), (0.9, 1.3, 1.8), (2.0, -0.4, -0.7)][k]
        bw.Set(Vt.FloatArray(list(weights)[:len(blend_shapes)]), t)
    return anim


def _blend_shape(stage, path, offsets, point_indices=None, normal_offsets=None, inbetweens=()):
    bs = UsdSkel.BlendShape.Define(stage, path)
    bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(offsets, np.float32)))
    if point_indices is not None:
        bs.CreatePointIndicesAttr(Vt.IntArray(list(map(int, point_indices))))
    if normal_offsets is not None:
        bs.CreateNormalOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(normal_offsets, np.float32)))
    for name, weight, off, noff in inbetweens:
        ib = bs.CreateInbetween(name)
        ib.SetWeight(weight)
        ib.SetOffsets(Vt.Vec3fArray.FromNumpy(np.asarray(off, np.float32)))
        if noff is not None:
            ib.SetNormalOffsets(Vt.Vec3fArray.FromNumpy(np.asarray(noff, np.float32)))
    return bs


def _bind(prim, indices, weights, element_size, interpolation="vertex", joints=None, gbt=None):
    api = UsdSkel.BindingAPI.Apply(prim)
    api.CreateJointIndicesPrimvar(interpolation == "constant", element_size).Set(
        Vt.IntArray(list(map(int, np.asarray(indices).reshape(-1)))))
    api.CreateJointWeightsPrimvar(interpolation == "constant", element_size).Set(
        Vt.FloatArray(list(map(float, np.asarray(weights).reshape(-1)))))
    if joints is not None:
        api.CreateJointsAttr(list(joints))
    if gbt is not None:
        api.CreateGeomBindTransformAttr(gbt)
    return api


def _material(stage, path):
    return UsdShade.Material.Define(stage, path)


def _rig_stage(name: str, held: bool) -> Usd.Stage:
    """An in-memory stage with the synthetic rigs' units, axis and animated range."""
    stage = Usd.Stage.CreateInMemory(name)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetStartTimeCode(ANIM_TIMES[0])
    stage.SetEndTimeCode(ANIM_TIMES[-1])
    if held:
        stage.SetInterpolationType(Usd.InterpolationTypeHeld)
    return stage


def full_rig_stage(held: bool = False) -> Usd.Stage:
    """The feature-rich rig described in the module docstring."""
    rng = np.random.default_rng(7)
    stage = _rig_stage("full_rig.usda", held)
    root = UsdSkel.Root.Define(stage, "/Char")
    skel = _skeleton(stage, "/Char/Skel")
    anim = _animation(stage, "/Char/Skel/Anim")
    UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateSkeletonRel().SetTargets([skel.GetPath()])
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    m_skin = _material(stage, "/Char/Looks/Skin")
    m_lips = _material(stage, "/Char/Looks/Lips")
    m_prop = _material(stage, "/Char/Looks/Prop")

    geo = UsdGeom.Xform.Define(stage, "/Char/Geo")
    geo.AddTransformOp().Set(_mat((0.5, 0.2, -0.3), 25, (0, 0, 1), (1.1, 0.9, 1.2)))

    # --- Face: 5 influences, own joint order, geomBindTransform, vertex normals, blend shapes.
    pts, counts, idx = grid(6, 5)
    N = len(pts)
    face = _define_mesh(stage, "/Char/Geo/Face", pts, counts, idx)
    face.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(_vertex_normals(pts, counts, idx)))
    face.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    st = UsdGeom.PrimvarsAPI(face).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray.FromNumpy(pts[:, :2].copy()))
    E = 5
    jidx = np.stack([rng.permutation(5) for _ in range(N)])  # each joint once per point
    w = rng.uniform(0.0, 1.0, (N, E)).astype(np.float32)
    w[:, 3:] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    w[0] *= 0.6   # weights summing to 0.6
    w[1] *= 1.5   # ... to 1.5
    _bind(face.GetPrim(), jidx, w, E, joints=FACE_JOINT_ORDER,
          gbt=_mat((0.05, 0.1, 0.0), 7, (1, 1, 0), (1.0, 1.05, 0.95)))
    sp = np.array([0, 3, 7, 8, 12, 19, 25, 29])
    smile_off = rng.normal(0, 0.1, (len(sp), 3))
    bs_smile = _blend_shape(
        stage, "/Char/Geo/Face/Smile", smile_off, sp, normal_offsets=rng.normal(0, 0.05, (len(sp), 3)),
        inbetweens=[("mid", 0.4, 0.3 * smile_off + rng.normal(0, 0.05, (len(sp), 3)),
                     rng.normal(0, 0.05, (len(sp), 3))),
                    ("late", 0.75, 0.8 * smile_off, None),
                    ("neg", -0.5, -0.5 * smile_off + 0.02, None)])
    bs_blink = _blend_shape(stage, "/Char/Geo/Face/Blink", rng.normal(0, 0.05, (N, 3)))
    jp = np.array([1, 2, 3, 4, 5, 6])
    bs_jaw = _blend_shape(stage, "/Char/Geo/Face/JawOpen", rng.normal(0, 0.1, (len(jp), 3)), jp,
                          inbetweens=[("over", 1.5, rng.normal(0, 0.2, (len(jp), 3)), None)])
    bs_unused = _blend_shape(stage, "/Char/Geo/Face/Unused", rng.normal(0, 0.1, (2, 3)), [10, 11])
    # Shading attributes: a neutral blush and a DOF region, blush on the smile and two of
    # its in-betweens ("neg" carries none), wrinkle on the blink (dense).
    face.GetPrim().CreateAttribute("facerender:attributes", Sdf.ValueTypeNames.TokenArray,
                                   variability=Sdf.VariabilityUniform).Set(["blush", "wrinkle"])
    pv = UsdGeom.PrimvarsAPI(face)
    pv.CreatePrimvar("facerender:blush", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        Vt.FloatArray.FromNumpy(rng.uniform(0.0, 0.3, N).astype(np.float32)))
    pv.CreatePrimvar("facerender:blush:region", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        Vt.FloatArray.FromNumpy(np.linspace(0.0, 1.0, N).astype(np.float32)))
    float_array = Sdf.ValueTypeNames.FloatArray
    smile_blush = rng.uniform(0.0, 0.8, len(sp)).astype(np.float32)
    bs_smile.GetPrim().CreateAttribute("facerender:offsets:blush", float_array).Set(Vt.FloatArray.FromNumpy(smile_blush))
    bs_smile.GetPrim().CreateAttribute("facerender:inbetweens:mid:offsets:blush", float_array).Set(
        Vt.FloatArray.FromNumpy(0.3 * smile_blush))
    bs_smile.GetPrim().CreateAttribute("facerender:inbetweens:late:offsets:wrinkle", float_array).Set(
        Vt.FloatArray.FromNumpy(rng.uniform(-0.2, 0.5, len(sp)).astype(np.float32)))
    bs_blink.GetPrim().CreateAttribute("facerender:offsets:wrinkle", float_array).Set(
        Vt.FloatArray.FromNumpy(rng.uniform(0.0, 0.6, N).astype(np.float32)))
    api = UsdSkel.BindingAPI(face.GetPrim())
    # Mesh channel order differs from the animation's.
    api.CreateBlendShapesAttr(["jawOpen", "unused", "smile", "blink"])
    api.CreateBlendShapeTargetsRel().SetTargets([bs_jaw.GetPath(), bs_unused.GetPath(),
                                                 bs_smile.GetPath(), bs_blink.GetPath()])
    UsdShade.MaterialBindingAPI.Apply(face.GetPrim()).Bind(m_skin)
    lips = UsdGeom.Subset.CreateGeomSubset(face, "lips", UsdGeom.Tokens.face, Vt.IntArray([0, 1, 5]),
                                           UsdShade.Tokens.materialBind)
    UsdShade.MaterialBindingAPI.Apply(lips.GetPrim()).Bind(m_lips)
    UsdGeom.Subset.CreateGeomSubset(face, "rest", UsdGeom.Tokens.face,
                                    Vt.IntArray([i for i in range(len(counts)) if i not in (0, 1, 5)]),
                                    UsdShade.Tokens.materialBind)

    # --- Prop: rigid binding.
    ppts, pcounts, pidx = grid(3, 3, size=(0.4, 0.4), origin=(0.6, 1.5, 0.2), wave=0.0)
    prop = _define_mesh(stage, "/Char/Geo/Prop", ppts, pcounts, pidx)
    _bind(prop.GetPrim(), [2, 3], [0.7, 0.3], 2, interpolation="constant")
    UsdShade.MaterialBindingAPI.Apply(prop.GetPrim()).Bind(m_prop)

    # --- Cap: faceVarying normals, 2 influences, skeleton order.
    cpts, ccounts, cidx = grid(4, 3, size=(1.0, 0.6), origin=(-0.5, 2.5, 0.1))
    cap = _define_mesh(stage, "/Char/Cap", cpts, ccounts, cidx)
    vn = _vertex_normals(cpts, ccounts, cidx)
    fvn = vn[cidx] + rng.normal(0, 0.1, (len(cidx), 3)).astype(np.float32)
    cap.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(fvn.astype(np.float32)))
    cap.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    Nc = len(cpts)
    cj = np.stack([np.full(Nc, 2), np.full(Nc, 3)], axis=1)
    cw = np.stack([np.linspace(1, 0, Nc), np.linspace(0, 1, Nc)], axis=1)
    _bind(cap.GetPrim(), cj, cw, 2)
    return stage


def simple_rig_stage() -> Usd.Stage:
    """A minimal rig: 5 joints, one 12-point mesh with 2 influences and one
    sparse blend shape, animated over 3 samples. For error tests to break."""
    stage = Usd.Stage.CreateInMemory("simple_rig.usda")
    root = UsdSkel.Root.Define(stage, "/Rig")
    skel = _skeleton(stage, "/Rig/Skel", transform=False)
    anim = _animation(stage, "/Rig/Skel/Anim", blend_shapes=("smile",))
    UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateSkeletonRel().SetTargets([skel.GetPath()])
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    pts, counts, idx = grid(4, 3)
    mesh = _define_mesh(stage, "/Rig/Mesh", pts, counts, idx)
    n = len(pts)
    _bind(mesh.GetPrim(), np.stack([np.zeros(n, int), np.full(n, 2)], 1),
          np.stack([np.full(n, 0.25), np.full(n, 0.75)], 1), 2)
    bs = _blend_shape(stage, "/Rig/Mesh/Smile", [(0.1, 0, 0), (0, 0.2, 0)], [1, 5])
    api = UsdSkel.BindingAPI(mesh.GetPrim())
    api.CreateBlendShapesAttr(["smile"])
    api.CreateBlendShapeTargetsRel().SetTargets([bs.GetPath()])
    return stage


def save(stage: Usd.Stage, path) -> str:
    """Write ``stage`` (flattened) to ``path``; return the path as str."""
    stage.Flatten().Export(str(path))
    return str(path)


def _gf_normal_matrix(m4: Gf.Matrix4d) -> Gf.Matrix3d:
    return m4.ExtractRotationMatrix().GetInverse().GetTranspose()


def usdskel_reference(stage: Usd.Stage, times, skel_root: str | None = None, space: str = "mesh") -> dict:
    """The oracle: what pxr.UsdSkel computes, frame by frame (slow, C++ per frame).

    For every skinned Mesh of the SkelRoot: blend shapes with
    ``UsdSkel.BlendShapeQuery`` (sub-shape weights, deformed points), LBS with
    ``UsdSkelSkinningQuery.ComputeSkinnedPoints``; normals get pxr's sub-shape
    weights with the shapes' authored normal offsets, then
    ``UsdSkel.SkinNormalsLBS`` with inverse-transposed 3×3 skinning transforms
    (UsdSkel's rule), faceVarying normals through their point's influences.
    Results are in the space ``UsdSkel.BakeSkinning`` writes (mesh-local:
    skeleton-to-world, then inverse mesh-to-world), or (space="world") the
    world. The local-to-world transforms are per time code (one
    ``UsdGeom.XformCache(t)`` per time), so animated transforms count.

    Returns {mesh path: (points (F, N, 3) float64, normals (F, M, 3) or None)}.
    """
    if skel_root is None:
        root_prim = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Root))
    else:
        root_prim = stage.GetPrimAtPath(skel_root)
    root = UsdSkel.Root(root_prim)
    cache = UsdSkel.Cache()
    pred = Usd.TraverseInstanceProxies()
    cache.Populate(root, pred)
    out: dict = {}
    for t in np.atleast_1d(np.asarray(times, np.float64)):
        t = float(t)
        xform_cache = UsdGeom.XformCache(t)
        for b in cache.ComputeSkelBindings(root, pred):
            sk = cache.GetSkelQuery(b.GetSkeleton())
            xf = sk.ComputeSkinningTransforms(t)
            aq = sk.GetAnimQuery()
            w_anim = aq.ComputeBlendShapeWeights(t) if aq else None
            world_skel = xform_cache.GetLocalToWorldTransform(sk.GetPrim())
            for sq in b.GetSkinningTargets():
                prim = sq.GetPrim()
                mesh = UsdGeom.Mesh(prim)
                pts = mesh.GetPointsAttr().Get(t)
                nrm = mesh.GetNormalsAttr().Get(t)
                n_interp = mesh.GetNormalsInterpolation()
                if sq.HasBlendShapes() and w_anim:
                    bq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
                    w = sq.GetBlendShapeMapper().Remap(w_anim)
                    sw, bi, si = bq.ComputeSubShapeWeights(w)
                    pidx = bq.ComputeBlendShapePointIndices()
                    assert bq.ComputeDeformedPoints(sw, bi, si, pidx, bq.ComputeSubShapePointOffsets(), pts)
                    if nrm is not None:
                        if n_interp == UsdGeom.Tokens.faceVarying:
                            raise NotImplementedError("oracle: faceVarying normals with blend shapes")
                        acc = np.array(nrm, np.float64)
                        for weight, bsi, ssi in zip(sw, bi, si):
                            ib = bq.GetInbetween(ssi)
                            if ib and ib.IsDefined():
                                off = ib.GetNormalOffsets()
                            else:
                                off = bq.GetBlendShape(bsi).GetNormalOffsetsAttr().Get()
                            if not off:
                                continue
                            ind = np.asarray(pidx[bsi]) if len(pidx[bsi]) else np.arange(len(acc))
                            np.add.at(acc, ind, weight * np.asarray(off, np.float64))
                        nrm = Vt.Vec3fArray.FromNumpy(acc.astype(np.float32))
                assert sq.ComputeSkinnedPoints(xf, pts, t), prim.GetPath()
                if nrm is not None:
                    ordered = sq.GetJointMapper().Remap(xf) if sq.GetJointMapper() else xf
                    n3 = Vt.Matrix3dArray([_gf_normal_matrix(m) for m in ordered])
                    ji, jw = sq.ComputeVaryingJointInfluences(len(pts), t)
                    if n_interp == UsdGeom.Tokens.faceVarying:
                        E = sq.GetNumInfluencesPerComponent()
                        fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
                        sel = (fvi[:, None] * E + np.arange(E)).reshape(-1)
                        ji = Vt.IntArray.FromNumpy(np.asarray(ji)[sel].astype(np.int32))
                        jw = Vt.FloatArray.FromNumpy(np.asarray(jw)[sel].astype(np.float32))
                    g3 = _gf_normal_matrix(sq.GetGeomBindTransform(t))
                    assert UsdSkel.SkinNormals(sq.GetSkinningMethod(), g3, n3, ji, jw,
                                               sq.GetNumInfluencesPerComponent(), nrm)
                m = world_skel
                if space == "mesh":
                    m = world_skel * xform_cache.GetLocalToWorldTransform(prim).GetInverse()
                m_rows = np.array(m)  # row-vector: p' = p · M
                p = np.asarray(pts, np.float64) @ m_rows[:3, :3] + m_rows[3, :3]
                n = None
                if nrm is not None:
                    n = np.asarray(nrm, np.float64) @ np.array(_gf_normal_matrix(m))
                    n /= np.linalg.norm(n, axis=1, keepdims=True)
                out.setdefault(str(prim.GetPath()), []).append((p, n))
    return {k: (np.stack([a for a, _ in v]), None if v[0][1] is None else np.stack([b for _, b in v]))
            for k, v in out.items()}


ANIMATED_XFORM_TIMES = [0.0, 5.0, 10.0, 15.0]


def animated_xform_stage(held: bool = False) -> Usd.Stage:
    """:func:`full_rig_stage`'s character as /World/Char under an Xform /World that
    translates and rotates over time; the Skeleton prim gets an animated transform of
    its own (after its static one) and so does the Face mesh (a turn about Y)."""
    base = full_rig_stage(held=held)
    stage = _rig_stage("animated_xform.usda", held)
    stage.GetRootLayer().subLayerPaths.append(base.GetRootLayer().identifier)
    world = UsdGeom.Xform.Define(stage, "/World")
    move, turn = world.AddTranslateOp(), world.AddRotateXYZOp()
    for k, t in enumerate(ANIMATED_XFORM_TIMES):
        move.Set(Gf.Vec3d(1.5 * k, 0.4 * k * k, -0.7 * k), t)
        turn.Set(Gf.Vec3f(10.0 * k, -25.0 * k, 5.0 * k), t)
    char = stage.DefinePrim("/World/Char")
    char.GetReferences().AddInternalReference("/Char")
    skel = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Char/Skel"))
    lift = skel.AddTranslateOp(opSuffix="anim")
    face = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Char/Geo/Face"))
    spin = face.AddRotateYOp(opSuffix="anim")
    for k, t in enumerate(ANIMATED_XFORM_TIMES):
        lift.Set(Gf.Vec3d(0.0, 0.3 * k, 0.2 * (k % 2)), t)
        spin.Set(15.0 * k, t)
    # Flattened (one self-contained layer), without the original /Char: /World/Char is the character.
    flat = stage.Flatten()
    del flat.pseudoRoot.nameChildren["Char"]
    return Usd.Stage.Open(flat)


def with_random_animation(source, times=(0.0, 1.0), seed: int = 0, skel_root: str | None = None,
                          weight_range=(-0.25, 1.25), max_angle: float = 25.0) -> Usd.Stage:
    """An in-memory stage over ``source`` (a path or a stage; the asset itself is
    untouched, it is a sublayer) that adds a SkelAnimation driving every joint
    of the (first) skeleton with random rotations and translations and every
    blend-shape channel of its meshes with random weights in ``weight_range``,
    sampled at ``times``; bound through ``skel:animationSource``."""
    rng = np.random.default_rng(seed)
    stage = Usd.Stage.CreateInMemory("random_anim.usda")
    src = source.GetRootLayer().identifier if isinstance(source, Usd.Stage) else str(source)
    stage.GetRootLayer().subLayerPaths.append(src)
    root = (stage.GetPrimAtPath(skel_root) if skel_root else
            next(p for p in stage.Traverse() if p.IsA(UsdSkel.Root)))
    skel = next(UsdSkel.Skeleton(p) for p in Usd.PrimRange(root) if p.IsA(UsdSkel.Skeleton))
    joints = list(skel.GetJointsAttr().Get())
    rest = skel.GetRestTransformsAttr().Get()
    channels = []
    for p in Usd.PrimRange(root):
        if p.IsA(UsdGeom.Mesh):
            for c in (UsdSkel.BindingAPI(p).GetBlendShapesAttr().Get() or []):
                if c not in channels:
                    channels.append(c)
    anim = UsdSkel.Animation.Define(stage, root.GetPath().AppendChild("RandomAnim"))
    anim.CreateJointsAttr(joints)
    anim.CreateBlendShapesAttr(channels)
    for t in times:
        tr, ro, sc = [], [], []
        for j in range(len(joints)):
            m = rest[j] if rest else Gf.Matrix4d(1)
            tr.append(Gf.Vec3f(m.ExtractTranslation() + Gf.Vec3d(*rng.normal(0, 0.2, 3))))
            q = (Gf.Rotation(Gf.Vec3d(*rng.normal(0, 1, 3)), float(rng.uniform(-max_angle, max_angle)))
                 * m.ExtractRotation()).GetQuat()
            ro.append(Gf.Quatf(q.GetReal(), Gf.Vec3f(q.GetImaginary())))
            sc.append(Gf.Vec3h(1.0, 1.0, 1.0))
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray(tr), t)
        anim.CreateRotationsAttr().Set(Vt.QuatfArray(ro), t)
        anim.CreateScalesAttr().Set(Vt.Vec3hArray(sc), t)
        anim.CreateBlendShapeWeightsAttr().Set(
            Vt.FloatArray.FromNumpy(rng.uniform(*weight_range, len(channels)).astype(np.float32)), t)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    return stage


STAGES = {"full": full_rig_stage, "full_held": lambda: full_rig_stage(held=True), "simple": simple_rig_stage}

__all__ = ["full_rig_stage", "simple_rig_stage", "save", "usdskel_reference", "with_random_animation", "grid", "STAGES", "SKEL_JOINTS", "ANIM_JOINTS",
           "ANIM_TIMES", "FACE_JOINT_ORDER"]


def attribute_reference(stage: Usd.Stage, times, dof_values: dict | None = None) -> dict:
    """The shading attributes computed from pxr's own sub-shape weights (the oracle for
    rig.attributes): per mesh that declares ``facerender:attributes``,
    ``clamp(rest + Σ_k w_k Δ_k + dof · region, 0, 1)`` with ``w_k`` from
    ``UsdSkel.BlendShapeQuery.ComputeSubShapeWeights`` and Δ_k read straight from
    the BlendShape prims' ``facerender:offsets:<name>`` /
    ``facerender:inbetweens:<ib>:offsets:<name>``.

    Returns {mesh path: {name: (unclamped (F, N) float64, clamped (F, N))}}."""
    root = UsdSkel.Root(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Root)))
    cache = UsdSkel.Cache()
    pred = Usd.TraverseInstanceProxies()
    cache.Populate(root, pred)
    times = np.atleast_1d(np.asarray(times, np.float64))
    out: dict = {}
    for b in cache.ComputeSkelBindings(root, pred):
        aq = cache.GetSkelQuery(b.GetSkeleton()).GetAnimQuery()
        for sq in b.GetSkinningTargets():
            prim = sq.GetPrim()
            decl = prim.GetAttribute("facerender:attributes")
            if not decl or not decl.Get():
                continue
            N = len(UsdGeom.Mesh(prim).GetPointsAttr().Get())
            pv = UsdGeom.PrimvarsAPI(prim)
            res = {}
            for name in decl.Get():
                rest = pv.GetPrimvar(f"facerender:{name}")
                region = pv.GetPrimvar(f"facerender:{name}:region")
                rest = np.asarray(rest.Get(), np.float64) if rest and rest.HasValue() else np.zeros(N)
                region = np.asarray(region.Get(), np.float64) if region and region.HasValue() else np.ones(N)
                acc = np.zeros((len(times), N))
                for f, t in enumerate(times):
                    acc[f] = rest
                    if dof_values and name in dof_values:
                        acc[f] += float(np.asarray(dof_values[name]).reshape(-1)[f]) * region
                    if not (sq.HasBlendShapes() and aq):
                        continue
                    bq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
                    w = sq.GetBlendShapeMapper().Remap(aq.ComputeBlendShapeWeights(float(t)))
                    sw, bi, si = bq.ComputeSubShapeWeights(w)
                    pidx = bq.ComputeBlendShapePointIndices()
                    for weight, bsi, ssi in zip(sw, bi, si):
                        shape_prim = bq.GetBlendShape(bsi).GetPrim()
                        ib = bq.GetInbetween(ssi)
                        if ib and ib.IsDefined():
                            ib_name = ib.GetAttr().GetName().split(":", 1)[1]
                            attr = shape_prim.GetAttribute(f"facerender:inbetweens:{ib_name}:offsets:{name}")
                        else:
                            attr = shape_prim.GetAttribute(f"facerender:offsets:{name}")
                        if not attr or attr.Get() is None:
                            continue
                        ind = np.asarray(pidx[bsi]) if len(pidx[bsi]) else np.arange(N)
                        np.add.at(acc[f], ind, weight * np.asarray(attr.Get(), np.float64))
                res[str(name)] = (acc, np.clip(acc, 0.0, 1.0))
            out[str(prim.GetPath())] = res
    return out


def pose_oracle_stage(stage: Usd.Stage, skel_root: str, times, weights: dict, rotations: dict) -> Usd.Stage:
    """A stage over ``stage`` whose Skeleton under ``skel_root`` plays a new SkelAnimation:
    at each time the joint-local transforms UsdSkel computes (animation or rest), with
    ``rotations[joint]`` ((F,) degrees about a unit axis: a list of (axis, degrees (F,)))
    composed after each joint's rotation (Gf, in the joint's frame), and ``weights[channel]``
    ((F,)) added to the animation's weight of that channel (a channel it lacks starts at 0).
    What the DOF push model promises, computed by pxr, for :func:`usdskel_reference`."""
    oracle = Usd.Stage.CreateInMemory("pose_oracle.usda")
    oracle.GetRootLayer().subLayerPaths.append(stage.GetRootLayer().identifier)
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(skel_root))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    binding = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)[0]
    skel = binding.GetSkeleton()
    sq = cache.GetSkelQuery(skel)
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    aq = sq.GetAnimQuery()
    anim_channels = [str(c) for c in aq.GetBlendShapeOrder()] if aq else []
    channels = anim_channels + [c for c in weights if c not in anim_channels]
    anim = UsdSkel.Animation.Define(oracle, f"{skel_root}/OracleAnim")
    anim.CreateJointsAttr(joints)
    anim.CreateBlendShapesAttr(channels)
    for k, t in enumerate(np.atleast_1d(np.asarray(times, np.float64))):
        t = float(t)
        tr, ro, sc = [], [], []
        for name, m in zip(joints, sq.ComputeJointLocalTransforms(t)):
            tt, rr, ss = UsdSkel.DecomposeTransform(m)
            q = Gf.Quatd(rr)
            for axis, deg in rotations.get(name, []):
                q = q * Gf.Rotation(Gf.Vec3d(*map(float, axis)), float(deg[k])).GetQuat()
            tr.append(Gf.Vec3f(tt))
            ro.append(Gf.Quatf(q))
            sc.append(Gf.Vec3h(ss))
        w = list(aq.ComputeBlendShapeWeights(t)) if anim_channels else []
        w += [0.0] * (len(channels) - len(w))
        for c, v in weights.items():
            w[channels.index(c)] += float(v[k])
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray(tr), t)
        anim.CreateRotationsAttr().Set(Vt.QuatfArray(ro), t)
        anim.CreateScalesAttr().Set(Vt.Vec3hArray(sc), t)
        anim.CreateBlendShapeWeightsAttr().Set(Vt.FloatArray(w), t)
    UsdSkel.BindingAPI.Apply(oracle.GetPrimAtPath(str(skel.GetPrim().GetPath()))).CreateAnimationSourceRel().SetTargets(
        [anim.GetPath()])
    return oracle


def assert_matches_usdskel(rig, oracle, times, skel_root):
    """``rig``'s meshes at ``times`` equal what pxr.UsdSkel computes on ``oracle``: points to
    1e-5 × the bounding-box diagonal, normals to 2e-5; returns the rig's frames by mesh path."""
    want = usdskel_reference(oracle, times, skel_root)
    got = {m.path: m.numpy() for m in rig.evaluate(times, space="mesh")}
    assert set(got) == set(want)
    for path, (wp, wn) in want.items():
        gp, gn = got[path]
        diag = float(np.linalg.norm(wp.reshape(-1, 3).max(0) - wp.reshape(-1, 3).min(0)))
        assert np.abs(gp - wp).max() <= 1e-5 * diag, path
        if wn is not None:
            assert np.abs(gn - wn).max() <= 2e-5, path
    return got


def rotation(axis, degrees: float) -> np.ndarray:
    """(3, 3) rotation by ``degrees`` about ``axis`` (Rodrigues), for synthetic motions."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(degrees)
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k
