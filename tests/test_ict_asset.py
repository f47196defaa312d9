"""The committed ICT FaceKit character (scenes/assets/ict_face) and its importer.

pxr.UsdSkel is the oracle throughout (BlendShapeQuery, SkinningQuery, SkinPointsLBS);
no facerender rig code is used. Tests that compare against the ICT OBJ sources skip
when ../shared/assets/ict-facekit is not beside the repository (a fresh clone).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdShade, UsdSkel, UsdValidation, Vt

from rig.ict import EPSILON_CM, EXPRESSIONS, IctImportError, import_ict
from rig.ict.identity_shapes import IDENTITY_COUNT

REPO = Path(__file__).resolve().parents[1]
ASSET_DIR = REPO / "scenes" / "assets" / "ict_face"
ASSET = ASSET_DIR / "ict_face.usdc"
SOURCES = Path(__file__).parents[1] / ".." / "shared" / "assets" / "ict-facekit"

N_POINTS = 26719
N_FACES = 26384
JOINTS = ["root", "root/neck", "root/neck/head", "root/neck/head/jaw",
          "root/neck/head/eye_L", "root/neck/head/eye_R"]
EYE_GROUPS = {"root/neck/head/eye_L": ("M_ScleraLeft", "M_IrisLeft"),
              "root/neck/head/eye_R": ("M_ScleraRight", "M_IrisRight")}
#: float32 storage of ~10 cm coordinates and offsets adds a few ulps (~1e-6 cm)
F32_SLACK_CM = 1e-5

needs_sources = pytest.mark.skipif(
    not (SOURCES / "generic_neutral_mesh.obj").is_file(),
    reason=f"ICT FaceKit OBJ sources not found at {SOURCES} (only present beside the repo on the dev machines)",
)


# --------------------------------------------------------------------------- helpers


def obj_points(path: Path) -> np.ndarray:
    """(N, 3) float64 'v' positions of an OBJ (independent of the importer's parser)."""
    rows = [ln.split()[1:4] for ln in path.read_text().splitlines() if ln.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)


@pytest.fixture(scope="module")
def stage():
    assert ASSET.is_file(), f"committed asset missing: {ASSET}"
    return Usd.Stage.Open(str(ASSET))


@pytest.fixture(scope="module")
def head(stage):
    return UsdGeom.Mesh(stage.GetPrimAtPath("/ICTFace/Head"))


@pytest.fixture(scope="module")
def skinning(stage):
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/ICTFace"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    (query,) = binding.GetSkinningTargets()
    return binding, query


def subset_vertices(head, names) -> np.ndarray:
    counts = np.asarray(head.GetFaceVertexCountsAttr().Get())
    fvi = np.asarray(head.GetFaceVertexIndicesAttr().Get())
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = []
    for name in names:
        faces = np.asarray(UsdGeom.Subset(head.GetPrim().GetChild(name)).GetIndicesAttr().Get())
        out += [fvi[starts[f]:starts[f] + counts[f]] for f in faces]
    return np.unique(np.concatenate(out))


def joint_weights(query) -> np.ndarray:
    """(N, J) dense weights from UsdSkel's view of the influences."""
    idx, wgt = query.ComputeJointInfluences()
    k = query.GetNumInfluencesPerComponent()
    idx = np.asarray(idx).reshape(-1, k)
    wgt = np.asarray(wgt).reshape(-1, k)
    dense = np.zeros((len(idx), len(JOINTS)))
    for c in range(k):
        np.add.at(dense, (np.arange(len(idx)), idx[:, c]), wgt[:, c])
    return dense


def bind_positions(stage) -> np.ndarray:
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/ICTFace/Skeleton"))
    return np.array([np.array(m)[3, :3] for m in skel.GetBindTransformsAttr().Get()])


def fit_sphere(p: np.ndarray) -> tuple[np.ndarray, float]:
    a = np.c_[2.0 * p, np.ones(len(p))]
    x, *_ = np.linalg.lstsq(a, (p * p).sum(1), rcond=None)
    return x[:3], float(np.sqrt(x[3] + x[:3] @ x[:3]))


def blend(stage, weights: dict[str, float]) -> np.ndarray:
    """Neutral points deformed by UsdSkel.BlendShapeQuery with the given shape weights."""
    prim = stage.GetPrimAtPath("/ICTFace/Head")
    binding = UsdSkel.BindingAPI(prim)
    query = UsdSkel.BlendShapeQuery(binding)
    order = list(binding.GetBlendShapesAttr().Get())
    w = np.zeros(len(order), dtype=np.float32)
    for name, value in weights.items():
        w[order.index(name)] = value
    sub_w, bs_idx, sub_idx = query.ComputeSubShapeWeights(Vt.FloatArray.FromNumpy(w))
    pts = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    ok = query.ComputeDeformedPoints(sub_w, bs_idx, sub_idx, query.ComputeBlendShapePointIndices(),
                                     query.ComputeSubShapePointOffsets(), pts)
    assert ok
    return np.asarray(pts, dtype=np.float64)


def skin_with_eye_rotation(stage, skinning, joint: str, quat: Gf.Quatf, points) -> np.ndarray:
    """Skin ``points`` with every joint at rest except ``joint`` turned by ``quat`` (UsdSkel LBS)."""
    _, query = skinning
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/ICTFace/Skeleton"))
    topo = UsdSkel.Topology(skel.GetJointsAttr().Get())
    rest = list(skel.GetRestTransformsAttr().Get())
    j = JOINTS.index(joint)
    t = rest[j].ExtractTranslation()
    rest[j] = UsdSkel.MakeTransform(Gf.Vec3f(t), quat, Gf.Vec3h(1, 1, 1))
    skel_xf = UsdSkel.ConcatJointTransforms(topo, Vt.Matrix4dArray(rest))
    bind = skel.GetBindTransformsAttr().Get()
    skin_xf = Vt.Matrix4dArray([bind[i].GetInverse() * skel_xf[i] for i in range(len(JOINTS))])
    idx, wgt = query.ComputeJointInfluences()
    pts = Vt.Vec3fArray(points)
    ok = UsdSkel.SkinPointsLBS(query.GetGeomBindTransform(), skin_xf, idx, wgt,
                               query.GetNumInfluencesPerComponent(), pts)
    assert ok
    return np.asarray(pts, dtype=np.float64)


# --------------------------------------------------------------------------- the committed asset


def test_asset_files_and_stage_metadata(stage):
    size = ASSET.stat().st_size
    assert size <= 20 * 2**20, f"{ASSET} is {size / 2**20:.1f} MiB, over the 20 MB budget"
    lic = (ASSET_DIR / "LICENSE").read_text()
    assert "MIT License" in lic and "USC Institute for Creative Technologies" in lic
    if (SOURCES / "LICENSE").is_file():
        assert (ASSET_DIR / "LICENSE").read_bytes() == (SOURCES / "LICENSE").read_bytes()
    assert "ICT-FaceKit, USC ICT" in (ASSET_DIR / "ATTRIBUTION.md").read_text()
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    root = stage.GetDefaultPrim()
    assert root.GetPath() == "/ICTFace" and root.IsA(UsdSkel.Root)
    assert Usd.ModelAPI(root).GetKind() == "component"
    # OpenUSD's own validators (UsdSkel binding, material binding, subsets, metadata)
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert not errors, [f"{e.GetName()}: {e.GetMessage()}" for e in errors]


def test_head_mesh(head):
    pts = np.asarray(head.GetPointsAttr().Get())
    counts = np.asarray(head.GetFaceVertexCountsAttr().Get())
    fvi = np.asarray(head.GetFaceVertexIndicesAttr().Get())
    assert pts.shape == (N_POINTS, 3)
    assert len(counts) == N_FACES and set(np.unique(counts)) <= {3, 4} and (counts == 4).sum() > 25000
    assert fvi.min() == 0 and fvi.max() == N_POINTS - 1 and len(fvi) == counts.sum()
    assert head.GetSubdivisionSchemeAttr().Get() == "none"
    ext = np.asarray(head.GetExtentAttr().Get())
    np.testing.assert_allclose(ext, [pts.min(0), pts.max(0)])
    # st: faceVarying, indexed per face-vertex, ICT's 0..7 tiles in u
    st = UsdGeom.PrimvarsAPI(head).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying and st.IsIndexed()
    assert len(st.GetIndices()) == len(fvi) and len(st.Get()) == 28911
    uv = np.asarray(st.Get())
    assert uv.min() >= 0.0 and uv[:, 0].max() < 7.0 and uv[:, 1].max() <= 1.0
    # normals: per vertex, unit, pointing out of the face
    assert head.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    nrm = np.asarray(head.GetNormalsAttr().Get())
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    assert head.GetOrientationAttr().Get() == UsdGeom.Tokens.rightHanded
    nose = np.argmax(pts[:, 2])
    assert nrm[nose, 2] > 0.9, f"nose tip normal {nrm[nose]} should face +Z"
    top = np.argmax(pts[:, 1])
    assert nrm[top, 1] > 0.9, f"crown normal {nrm[top]} should face +Y"


def test_material_subsets_partition_the_faces(head, stage):
    subsets = UsdGeom.Subset.GetGeomSubsets(head, UsdGeom.Tokens.face, "materialBind")
    assert len(subsets) == 13  # the OBJ's 12 groups, the mouth's lining split out of M_BackHead
    ok, reason = UsdGeom.Subset.ValidateFamily(head, UsdGeom.Tokens.face, "materialBind")
    assert ok, reason
    hits = np.zeros(N_FACES, dtype=int)
    for s in subsets:
        np.add.at(hits, np.asarray(s.GetIndicesAttr().Get()), 1)
        mat, _ = UsdShade.MaterialBindingAPI(s.GetPrim()).ComputeBoundMaterial()
        assert mat and mat.GetPath() == f"/ICTFace/Looks/{s.GetPrim().GetName()}"
        shader = mat.ComputeSurfaceSource()[0]
        assert shader.GetIdAttr().Get() == "UsdPreviewSurface"
        opacity = shader.GetInput("opacity").Get()
        thin = s.GetPrim().GetName() in ("M_LacrimalFluid", "M_EyeBlend", "M_EyeOcclusion", "M_EyeLashes")
        assert (opacity < 1.0) == thin, (s.GetPrim().GetName(), opacity)
        assert 0.0 < shader.GetInput("roughness").Get() < 1.0
    assert (hits == 1).all(), f"{(hits != 1).sum()} faces not covered exactly once"


def test_skeleton_and_influences(stage, head, skinning):
    _, query = skinning
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/ICTFace/Skeleton"))
    assert list(skel.GetJointsAttr().Get()) == JOINTS
    topo = UsdSkel.Topology(skel.GetJointsAttr().Get())
    assert topo.Validate()[0]
    # restTransforms (local) concatenate to bindTransforms (skel space)
    concat = UsdSkel.ConcatJointTransforms(topo, skel.GetRestTransformsAttr().Get())
    np.testing.assert_allclose(np.array(concat), np.array(skel.GetBindTransformsAttr().Get()), atol=1e-6)
    assert query.GetPrim().GetPath() == "/ICTFace/Head" and query.HasJointInfluences()
    assert query.GetInterpolation() == UsdGeom.Tokens.vertex
    assert query.GetNumInfluencesPerComponent() <= 4
    assert np.allclose(np.array(query.GetGeomBindTransform()), np.eye(4))
    w = joint_weights(query)
    assert w.shape == (N_POINTS, len(JOINTS))
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    assert w.min() >= 0.0
    for joint, groups in EYE_GROUPS.items():  # eyeballs rigid to their eye
        verts = subset_vertices(head, groups)
        assert len(verts) == 1570
        np.testing.assert_array_equal(w[verts, JOINTS.index(joint)], 1.0)
    jaw = w[:, JOINTS.index("root/neck/head/jaw")]
    lower_teeth = np.arange(19247, 21451)  # ICT's documented lower-teeth range
    np.testing.assert_array_equal(jaw[lower_teeth], 1.0)
    assert (jaw[np.arange(17039, 19247)] == 0.0).all(), "upper teeth must stay on the head"
    assert set(np.unique(jaw)) == {0.0, 1.0}, "jaw vertices are rigid"
    # the face (in front of the jaw hinge, above the chin) is rigid with the head; the
    # neck base with the root
    face = subset_vertices(head, ("M_Face",))
    pts = np.asarray(head.GetPointsAttr().Get())
    hinge = dict(zip(JOINTS, bind_positions(stage)))["root/neck/head/jaw"]
    above_chin = face[(pts[face, 1] > -7.0) & (pts[face, 2] > hinge[2])]
    np.testing.assert_array_equal(w[above_chin, JOINTS.index("root/neck/head")], 1.0)
    lowest = np.argmin(pts[:, 1])
    assert w[lowest, 0] > 0.99
    assert 0.0 < w[:, 1].max() <= 1.0 and (w[:, 1] > 0.5).sum() > 100, "the neck joint drives part of the neck"


def test_joint_placement(stage, head):
    jp = dict(zip(JOINTS, bind_positions(stage)))
    pts = np.asarray(head.GetPointsAttr().Get(), dtype=np.float64)
    for joint, groups in EYE_GROUPS.items():
        sclera = subset_vertices(head, groups[:1])
        centre, radius = fit_sphere(pts[sclera])
        assert np.linalg.norm(jp[joint] - centre) < 0.1, f"{joint} {jp[joint]} is not at the sclera centre {centre}"
        assert 1.2 < radius < 2.0, radius
    eye_l, eye_r = jp["root/neck/head/eye_L"], jp["root/neck/head/eye_R"]
    assert eye_l[0] > 2.0 and eye_r[0] < -2.0, "eye_L is the character's left: +X"
    np.testing.assert_allclose(eye_l * [-1, 1, 1], eye_r, atol=1e-4)  # mirror symmetric
    for name in ("root", "root/neck", "root/neck/head", "root/neck/head/jaw"):
        assert abs(jp[name][0]) < 1e-4, f"{name} off the mid-plane: {jp[name]}"
    teeth = np.arange(19247, 21451)
    jaw = jp["root/neck/head/jaw"]
    assert jaw[2] < pts[teeth, 2].min() - 2.0, "jaw hinge behind the lower teeth"
    assert pts[teeth, 1].max() < jaw[1] < eye_l[1], "jaw hinge above the teeth, below the eyes"
    headj, neck, root = jp["root/neck/head"], jp["root/neck"], jp["root"]
    assert root[1] < neck[1] < headj[1] < jaw[1], "root, neck, head go up the neck, head below the jaw hinge"
    assert headj[2] < jaw[2] - 1.0, "skull base behind the jaw hinge"
    # every joint inside the body: between the back and front skin on the mid-plane
    mid = pts[np.abs(pts[:, 0]) < 1e-3]
    for name in ("root/neck", "root/neck/head"):
        near = mid[np.abs(mid[:, 1] - jp[name][1]) < 0.6]
        assert near[:, 2].min() + 2.0 < jp[name][2] < near[:, 2].max() - 2.0, name


def test_blend_shapes_structure(stage):
    prim = stage.GetPrimAtPath("/ICTFace/Head")
    binding = UsdSkel.BindingAPI(prim)
    query = UsdSkel.BlendShapeQuery(binding)
    identities = [f"identity{i:03d}" for i in range(IDENTITY_COUNT)]  # rig/ict/identity_shapes.py
    assert query.GetNumBlendShapes() == 57 + IDENTITY_COUNT
    assert list(binding.GetBlendShapesAttr().Get()) == list(EXPRESSIONS) + identities
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert [t.name for t in targets] == list(EXPRESSIONS) + identities
    normals = np.asarray(UsdGeom.Mesh(prim).GetNormalsAttr().Get(), dtype=np.float64)
    sizes = []
    for t in targets:
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(t))
        idx = np.asarray(bs.GetPointIndicesAttr().Get())
        off = np.asarray(bs.GetOffsetsAttr().Get())
        noff = np.asarray(bs.GetNormalOffsetsAttr().Get(), dtype=np.float64)
        assert len(idx) == len(off) == len(noff) > 0
        # at weight 1 a shape's normals are its OBJ's unit normals (none collapses to 0)
        np.testing.assert_allclose(np.linalg.norm(normals[idx] + noff, axis=1), 1.0, atol=1e-5, err_msg=t.name)
        assert (np.diff(idx) > 0).all() and idx.max() < N_POINTS
        assert UsdSkel.BlendShape.ValidatePointIndices(bs.GetPointIndicesAttr().Get(), N_POINTS)[0]
        sizes.append(len(idx))
    assert max(sizes[:len(EXPRESSIONS)]) < 0.7 * N_POINTS, "expression shapes must be sparse (the identity basis is dense)"
    # gaze lives in the eye joints: no eyeball vertex in an eyeLook* shape
    eyeballs = np.arange(21451, 24591)
    for name in EXPRESSIONS:
        if name.startswith("eyeLook"):
            bs = stage.GetPrimAtPath(f"/ICTFace/BlendShapes/{name}")
            assert not np.isin(np.asarray(bs.GetAttribute("pointIndices").Get()), eyeballs).any()
            data = bs.GetCustomData()
            assert data["facerender:eyeJoint"] == f"root/neck/head/eye_{name[-1]}"
            assert isinstance(data["facerender:eyeRotation"], Gf.Quatf)


@needs_sources
@pytest.mark.parametrize("name", ["jawOpen", "eyeBlink_L", "mouthSmile_R", "PupilDilate_L", "eyeLookUp_R"])
def test_blend_shape_reproduces_obj(stage, head, name):
    got = blend(stage, {name: 1.0})
    want = obj_points(SOURCES / f"{name}.obj")
    err = np.linalg.norm(got - want, axis=1)
    if name.startswith("eyeLook"):  # the eyeballs are turned by the eye joint instead
        err[np.arange(21451, 24591)] = 0.0
    assert err.max() <= EPSILON_CM + F32_SLACK_CM, f"{name}: max error {err.max():.3g} cm at vertex {err.argmax()}"
    # and the neutral is the neutral OBJ
    neutral = np.asarray(head.GetPointsAttr().Get(), dtype=np.float64)
    np.testing.assert_allclose(neutral, obj_points(SOURCES / "generic_neutral_mesh.obj"), atol=F32_SLACK_CM)


def test_eye_joint_turns_the_eyeball_rigidly(stage, head, skinning):
    """LBS with an eye joint turned 20 deg moves that eyeball rigidly about its centre, nothing else."""
    joint = "root/neck/head/eye_L"
    centre = dict(zip(JOINTS, bind_positions(stage)))[joint]
    rot = Gf.Rotation(Gf.Vec3d(1, 0, 0), -20.0)  # look up: the front of the eye rises
    q = Gf.Quatf(rot.GetQuat())
    pts = head.GetPointsAttr().Get()
    out = skin_with_eye_rotation(stage, skinning, joint, q, pts)
    src = np.asarray(pts, dtype=np.float64)
    verts = subset_vertices(head, EYE_GROUPS[joint])
    r = np.array(Gf.Matrix3d(rot)).T  # column-vector form
    want = (src[verts] - centre) @ r.T + centre
    np.testing.assert_allclose(out[verts], want, atol=1e-4)
    assert out[verts, 1].mean() > src[verts, 1].mean()
    others = np.setdiff1d(np.arange(N_POINTS), verts)
    np.testing.assert_allclose(out[others], src[others], atol=1e-5)  # rest pose, float32 round-off


@needs_sources
def test_recorded_gaze_reproduces_obj_eyeballs(stage, head, skinning):
    """The eye rotation recorded on an eyeLook* shape, applied to the joint, gives the OBJ's eyeballs.

    ICT's eyeLook* OBJs leave the eyeballs where the neutral has them, so the recorded
    rotation is the identity here; test_reimport_is_deterministic_and_fits_gaze covers
    a source that does turn them.
    """
    for name in ("eyeLookUp_L", "eyeLookOut_R"):
        data = stage.GetPrimAtPath(f"/ICTFace/BlendShapes/{name}").GetCustomData()
        joint = data["facerender:eyeJoint"]
        out = skin_with_eye_rotation(stage, skinning, joint, data["facerender:eyeRotation"],
                                     head.GetPointsAttr().Get())
        verts = subset_vertices(head, EYE_GROUPS[joint])
        want = obj_points(SOURCES / f"{name}.obj")[verts]
        assert np.linalg.norm(out[verts] - want, axis=1).max() < 1e-3, name


# --------------------------------------------------------------------------- the importer


def _source_copy(tmp_path: Path, replace: dict[str, bytes] | None = None, drop: tuple[str, ...] = ()) -> Path:
    """A source folder of symlinks to the shared OBJs, with some files replaced or left out."""
    src = tmp_path / "src"
    src.mkdir()
    for f in SOURCES.iterdir():
        if f.name in drop:
            continue
        if replace and f.name in replace:
            (src / f.name).write_bytes(replace[f.name])
        else:
            os.symlink(f.resolve(), src / f.name)
    return src


@needs_sources
def test_error_missing_expression(tmp_path):
    src = _source_copy(tmp_path, drop=("mouthPucker.obj",))
    out = tmp_path / "out"
    with pytest.raises(IctImportError, match=r"mouthPucker\.obj: file not found"):
        import_ict(src, out, progress=False)
    assert not out.exists() or not any(out.iterdir())


@needs_sources
def test_error_vertex_count_mismatch(tmp_path):
    lines = (SOURCES / "jawOpen.obj").read_bytes().split(b"\n")
    last_v = max(i for i, ln in enumerate(lines) if ln.startswith(b"v "))
    truncated = b"\n".join(lines[:last_v] + lines[last_v + 1:])
    src = _source_copy(tmp_path, replace={"jawOpen.obj": truncated})
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(IctImportError, match=r"jawOpen\.obj: has 26718 vertices, the neutral generic_neutral_mesh\.obj has 26719"):
        import_ict(src, out, progress=False)
    assert list(out.iterdir()) == [], "nothing half-written"


@needs_sources
def test_error_unparsable_line(tmp_path):
    lines = (SOURCES / "browDown_L.obj").read_bytes().split(b"\n")
    first_v = next(i for i, ln in enumerate(lines) if ln.startswith(b"v "))
    lines[first_v + 5] = b"v 1.0 oops 2.0"
    src = _source_copy(tmp_path, replace={"browDown_L.obj": b"\n".join(lines)})
    with pytest.raises(IctImportError, match=rf"browDown_L\.obj:{first_v + 6}: cannot parse 'v' line .*'v 1\.0 oops 2\.0'"):
        import_ict(src, tmp_path / "out", progress=False)


def _rotate_eyeball_obj(path: Path, verts: np.ndarray, centre: np.ndarray, r: np.ndarray) -> bytes:
    lines = path.read_text().split("\n")
    v_lines = [i for i, ln in enumerate(lines) if ln.startswith("v ")]
    p = obj_points(path)
    q = (p[verts] - centre) @ r.T + centre
    for k, v in zip(verts, q):
        lines[v_lines[k]] = f"v {v[0]:.7f} {v[1]:.7f} {v[2]:.7f}"
    return "\n".join(lines).encode()


def _arrays(stage) -> dict[str, np.ndarray]:
    out = {}
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            value = attr.Get()
            if value is not None and hasattr(value, "__len__") and not isinstance(value, str):
                out[f"{prim.GetPath()}.{attr.GetName()}"] = np.asarray(value)
        if prim.IsA(UsdGeom.Mesh):
            out[f"{prim.GetPath()}.st:indices"] = np.asarray(UsdGeom.PrimvarsAPI(prim).GetPrimvar("st").GetIndices())
    return out


def _assert_same_data(want, got, where: str) -> None:
    """customData equal, except fitted floats (residuals, rotations) to 1e-9: see above."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and want.keys() == got.keys(), where
        for key in want:
            _assert_same_data(want[key], got[key], f"{where}:{key}")
    elif isinstance(want, (float, Gf.Quatf, Gf.Quatd, Gf.Vec3f, Gf.Vec3d)):
        assert type(got) is type(want), where
        flat = (lambda v: [v.GetReal(), *v.GetImaginary()]) if isinstance(want, (Gf.Quatf, Gf.Quatd)) else np.ravel
        np.testing.assert_allclose(flat(got), flat(want), rtol=0, atol=1e-9, err_msg=where)
    else:
        assert got == want, where


@needs_sources
def test_reimport_is_deterministic_and_fits_gaze(tmp_path, stage, head, skinning):
    """One import from the shared sources reproduces the committed arrays.

    The copy's eyeLookUp_L.obj has its left eyeball turned 12 deg up about the eye joint,
    as other ICT versions do: the importer must strip those vertices from the shape
    (so the arrays still equal the committed ones) and record that rotation, which
    UsdSkel's LBS then turns back into the OBJ's eyeball.
    """
    joint = "root/neck/head/eye_L"
    centre = dict(zip(JOINTS, bind_positions(stage)))[joint].astype(np.float64)
    verts = subset_vertices(head, EYE_GROUPS[joint])
    axis = np.array([1.0, 0.0, 0.0])
    ang = math.radians(-12.0)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    r = np.eye(3) + math.sin(ang) * k + (1 - math.cos(ang)) * k @ k
    turned = _rotate_eyeball_obj(SOURCES / "eyeLookUp_L.obj", verts, centre, r)
    src = _source_copy(tmp_path, replace={"eyeLookUp_L.obj": turned})
    out = import_ict(src, tmp_path / "out", progress=False)
    assert out == tmp_path / "out" / "ict_face.usdc"
    assert (tmp_path / "out" / "LICENSE").read_bytes() == (SOURCES / "LICENSE").read_bytes()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["ATTRIBUTION.md", "LICENSE", "ict_face.usdc"]

    new = Usd.Stage.Open(str(out))
    a, b = _arrays(stage), _arrays(new)
    assert a.keys() == b.keys()
    for key in a:
        if a[key].dtype == np.float64:
            # The joint fits are float64 least squares through OpenBLAS, which picks its
            # kernels per CPU: another machine's sums differ in the last bits (1e-14 cm).
            np.testing.assert_allclose(b[key], a[key], rtol=0, atol=1e-12, err_msg=key)
        else:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for prim in stage.Traverse():
        other = new.GetPrimAtPath(prim.GetPath())
        if prim.GetName() != "eyeLookUp_L":
            _assert_same_data(prim.GetCustomData(), other.GetCustomData(), str(prim.GetPath()))

    data = new.GetPrimAtPath("/ICTFace/BlendShapes/eyeLookUp_L").GetCustomData()
    assert data["facerender:eyeballVerticesMoved"] == len(verts)
    assert data["facerender:eyeRotationDegrees"] == pytest.approx(12.0, abs=0.01)
    q = data["facerender:eyeRotation"]
    qr = np.array(Gf.Matrix3d(Gf.Rotation(Gf.Quatd(q)))).T
    np.testing.assert_allclose(qr, r, atol=1e-5)
    # the new asset's skeleton and weights equal the committed ones (checked above)
    got = skin_with_eye_rotation(stage, skinning, joint, q, head.GetPointsAttr().Get())
    want = obj_points(src / "eyeLookUp_L.obj")
    assert np.linalg.norm(got[verts] - want[verts], axis=1).max() < 1e-4
