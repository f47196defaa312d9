"""The identity controls and the characterMorph DOF (rig/ict/identity_shapes.py,
rig/character_morph.py) against pxr.UsdSkel, the identity basis file and a render.

Every pose is made by our push model (DOFs → expressions → Pose) and written as a
SkelAnimation, so pxr.UsdSkel evaluates the same channel weights and joint translations:
the checks are that UsdSkel's skinning of the morph character equals UsdSkel's skinning of
each of the two characters at the ends, and that our rig equals UsdSkel on it.
Tolerance: 1e-5 × the bounding-box diagonal (tests/test_rig_vs_usdskel.py's).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdSkel, Vt

from rig.controls import load_rig
from rig.errors import RigError
from synthetic_rigs import usdskel_reference

REPO = Path(__file__).resolve().parents[1]
ICT = REPO / "scenes/assets/ict_face/ict_face.usdc"
LPS = REPO / "scenes/assets/lee_perry_smith/lee_perry_smith.usdc"
MORPH = REPO / "scenes/assets/morph/ict_to_lps.usdc"
SHOT = REPO / "scenes/morph_smile.usda"
NPZ = REPO.parent / "shared/assets/ict-facekit/identities_000-049.npz"
HEAD = "/ICTFace/Head"
REL_TOL = 1e-5
# joy with the jaw dropped (AU26 → jawOpen 0.5): expression shapes on, no joint turned
EXPRESSION = {"joy": 1.0, "AU26": 1.0}


@pytest.fixture(scope="module")
def rigs():
    for p in (ICT, LPS, MORPH):
        if not p.exists():
            pytest.skip(f"{p.relative_to(REPO)} not built (make morph)")
    return {"ict": load_rig(ICT), "lps": load_rig(LPS), "morph": load_rig(MORPH)}


def _phi(rig, **values) -> np.ndarray:
    phi = rig.dofs.defaults()[None].copy()
    for k, v in values.items():
        phi[0, rig.dofs.index(k)] = v
    return phi


def _posed_stage(asset: Path, rig, phi) -> Usd.Stage:
    """An in-memory stage over ``asset`` whose SkelAnimation is our pose for Φ (time 0)."""
    pose = rig.pose_from_dofs(phi).numpy()
    stage = Usd.Stage.CreateInMemory("posed.usda")
    stage.GetRootLayer().subLayerPaths.append(str(asset))
    anim = UsdSkel.Animation.Define(stage, "/ICTFace/Pose")
    anim.CreateJointsAttr(list(rig.joint_names))
    anim.CreateBlendShapesAttr(list(rig.blend_shape_names))
    anim.CreateTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(pose["translations"][0]))
    q = pose["rotations"][0]
    anim.CreateRotationsAttr().Set(Vt.QuatfArray.FromNumpy(np.ascontiguousarray(q[:, [1, 2, 3, 0]])))
    anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(pose["scales"][0].astype(np.float16)))
    anim.CreateBlendShapeWeightsAttr().Set(Vt.FloatArray.FromNumpy(pose["blend_shape_weights"][0]))
    skel = stage.GetPrimAtPath("/ICTFace/Skeleton")
    UsdSkel.BindingAPI.Apply(skel).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    return stage


def _usdskel(asset: Path, rig, phi):
    """(points (N, 3), normals (N, 3)) UsdSkel computes for our pose of Φ, and the stage."""
    stage = _posed_stage(asset, rig, phi)
    points, normals = usdskel_reference(stage, [0.0])[HEAD]
    return points[0], normals[0], stage


def _ours(rig, phi):
    p, n = rig.evaluate_pose(rig.pose_from_dofs(phi))[0].numpy()
    return p[0].astype(np.float64), n[0].astype(np.float64)


def _tol(points) -> float:
    return REL_TOL * float(np.linalg.norm(points.max(0) - points.min(0)))


@pytest.mark.parametrize("morph, end", [(0.0, "ict"), (1.0, "lps")])
def test_morph_ends_are_the_two_characters_in_usdskel(rigs, morph, end):
    """characterMorph = 0 / 1 with joy and a dropped jaw: UsdSkel's points of the morph
    character are UsdSkel's points of ICT's / the scanned character's with the same controls,
    and our rig's are UsdSkel's. Normals: within the morph's normal sparsity (0.01 per
    shape, a few shapes on at once)."""
    m, ref = rigs["morph"], rigs[end]
    pm, nm, _ = _usdskel(MORPH, m, _phi(m, characterMorph=morph, **EXPRESSION))
    pr, nr, _ = _usdskel(ICT if end == "ict" else LPS, ref, _phi(ref, **EXPRESSION))
    tol = _tol(pr)
    assert np.abs(pm - pr).max() <= tol
    assert np.abs(nm - nr).max() <= (0.0 + 1e-5 if morph == 0.0 else 0.05)
    ours_p, ours_n = _ours(m, _phi(m, characterMorph=morph, **EXPRESSION))
    assert np.abs(ours_p - pm).max() <= tol
    assert np.abs(ours_n - nm).max() <= 1e-5


def test_the_expression_moves_and_the_characters_differ(rigs):
    """The endpoint test is not vacuous: the expression moves the face by centimetres and
    the two characters differ by centimetres."""
    m = rigs["morph"]
    rest, _ = _ours(m, _phi(m))
    smile, _ = _ours(m, _phi(m, **EXPRESSION))
    scan, _ = _ours(m, _phi(m, characterMorph=1.0))
    assert np.linalg.norm(smile - rest, axis=1).max() > 1.0
    assert np.linalg.norm(scan - rest, axis=1).max() > 2.0


def test_joints_and_rest_at_half_morph_lie_halfway(rigs):
    """characterMorph = 0.5: UsdSkel's joint positions (skel space) are the midpoints of the two
    characters' bind positions, and the rest points the midpoints of their rest points."""
    m = rigs["morph"]
    pm, _, stage = _usdskel(MORPH, m, _phi(m, characterMorph=0.5))
    cache = UsdSkel.Cache()
    skel = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/ICTFace/Skeleton")))
    got = np.array([np.array(x)[3, :3] for x in skel.ComputeJointSkelTransforms(0.0)])

    def binds(path):
        s = Usd.Stage.Open(str(path))
        return np.array([np.array(x)[3, :3] for x in
                         UsdSkel.Skeleton(s.GetPrimAtPath("/ICTFace/Skeleton")).GetBindTransformsAttr().Get()])

    a, b = binds(ICT), binds(LPS)
    assert np.abs(b - a).max() > 0.5  # cm: the joints do move
    np.testing.assert_allclose(got, 0.5 * (a + b), atol=1e-5)
    mid = 0.5 * (rigs["ict"].meshes[0].rest_points + rigs["lps"].meshes[0].rest_points)
    assert np.abs(pm - mid).max() <= _tol(mid)


def test_identity_dof_is_the_basis_delta_and_usdskel_agrees(rigs):
    """identity003 = 1 on the ICT character moves the neutral by the npz's delta (within the
    importer's 1e-3 cm sparsity), and UsdSkel evaluates the same."""
    if not NPZ.exists():
        pytest.skip("../shared is not there (a fresh clone)")
    ict = rigs["ict"]
    assert ict.dofs["identity003"].minimum == -3.0 and ict.dofs["identity009"].maximum == 3.0
    with np.load(NPZ) as z:
        delta = z["deltas"][3].astype(np.float64)
    ours, _ = _ours(ict, _phi(ict, identity003=1.0))
    rest = ict.meshes[0].rest_points.astype(np.float64)
    assert np.abs((ours - rest) - delta).max() <= 1e-3 + 1e-5
    assert np.abs(delta).max() > 0.1
    pxr_points, _, _ = _usdskel(ICT, ict, _phi(ict, identity003=1.0, **EXPRESSION))
    ours_expr, _ = _ours(ict, _phi(ict, identity003=1.0, **EXPRESSION))
    assert np.abs(ours_expr - pxr_points).max() <= _tol(pxr_points)


def test_bad_morph_values_are_errors_naming_the_dof(rigs, tmp_path):
    """A NaN or out-of-range key of characterMorph is a RigError naming it."""
    m = rigs["morph"]
    with pytest.raises(RigError, match="characterMorph"):
        m.evaluate_dofs(_phi(m, characterMorph=float("nan")))
    for value in (1.5, -0.25):
        shot = tmp_path / f"bad_{value}.usda"
        stage = Usd.Stage.CreateNew(str(shot))
        stage.DefinePrim("/ICTFace").GetReferences().AddReference(str(MORPH))
        stage.SetDefaultPrim(stage.GetPrimAtPath("/ICTFace"))
        ctl = stage.OverridePrim("/ICTFace/Controls")
        attr = ctl.CreateAttribute("facerender:dof:characterMorph", Sdf.ValueTypeNames.Float)
        attr.Set(0.0, 1.0)
        attr.Set(value, 2.0)
        stage.Save()
        with pytest.raises(RigError, match=rf"characterMorph.*{value:g}.*outside"):
            load_rig(shot)


def test_morph_render_face_colour_is_between_the_two(rigs):
    """The shot at 64², 4 spp, one seed: the face's mean chromaticity (g / r) at morph 0, 0.5 and
    1 (frames 12, 26, 40) runs monotonically from ICT's procedural skin to the scan's maps."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer

    renderer = ShotRenderer(SHOT, RenderOptions(width=64, height=64, spp=4, texture_resolution=128, progress=False,
                                                aovs=("materialId",)))
    frames = [12, 26, 40]
    renderer._ensure_scene(frames)
    handle = renderer._handle
    geometry = renderer._rig.evaluate(renderer.shot.time_codes(frames), space="world")
    ids = {name: i for i, name in handle.material_names.items()}
    ratios = []
    for i, frame in enumerate(frames):
        handle.set_frame(geometry, i, frame - renderer.shot.frame_start)
        rgba, layers = handle.render_layers(3, ("materialId",))
        face = np.rint(layers["materialId"][..., 0]) == ids["/Shot/Character/Looks/M_Face"]
        assert face.sum() > 300
        r, g = rgba[face, 0].mean(), rgba[face, 1].mean()
        ratios.append(g / r)
    assert ratios[0] > ratios[1] > ratios[2], ratios
    assert ratios[0] - ratios[2] > 0.02, ratios


def test_info_lists_the_identity_family_and_the_morph(rigs):
    """``facerender info`` collapses identity000…009 into one line and names the morph's DOFs."""
    from rig.describe import describe

    text = describe(MORPH)
    assert "identity000…009  10 blendShape DOFs  [-3, 3]" in text
    assert "morph_<shape> for 57 shapes" in text
    assert "characterMorph -> shapes: characterMorphRest" in text
    assert "material Looks/M_Face (under /ICTFace): blend with Looks/M_Face_morphTarget <- characterMorphMaps" in text
    assert "identity004 " not in text  # not listed one by one


def test_no_kernel_compiled_after_the_first_frame_while_morphing(rigs):
    """bench render's counter over frames 24-26 of the shot (the morph, its shapes, joints and
    the maps' blend weight change every frame): the first frame's kernels serve the rest."""
    from pipeline.bench import bench_render

    r = bench_render.measure(SHOT, "24-26", "preview", width=48, height=48, spp=1, texture_resolution=64)
    assert r["kernels_launched_after_first"] > 0
    assert r["kernels_compiled_after_first"] == 0, r["new_kernels"]
    assert r["kernels_new_after_first"] == 0, r["new_kernels"]
