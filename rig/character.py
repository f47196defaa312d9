"""A UsdSkel character resolved into plain numpy arrays (no pxr objects).

Produced once by :func:`rig.usd_import.load_character`; consumed by
:class:`rig.rig.Rig`, which precomputes its kernel layouts from it. All
matrices are column-vector float64 (see :mod:`rig.transforms`), named
``a_from_b``. Units are the stage's (``metersPerUnit``; cm for our assets).

Spaces (the UsdSkel glossary; :mod:`rig.rig` gives the order of operations):

* *mesh-local / rest space*: where a mesh's ``points`` are authored.
* *skeleton space*: the Skeleton prim's local space; bind transforms and the
  skinned result live here. ``skel_from_mesh_bind`` = ``skel:geomBindTransform``.
* *joint space*: a joint's local frame; ``parent_from_joint`` are the
  joint-local transforms (animation / rest), ``skel_from_joint`` their chain.
* *world*: ``world_from_skel`` / ``world_from_mesh`` at the default time;
  where a transform animates (:attr:`Character.animated_transforms`), per
  time through :class:`WorldTransforms`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class MeshTopology:
    """Everything the renderer needs about one mesh that does not change per frame.

    path: the Mesh prim path. face_vertex_counts: (P,) int32.
    face_vertex_indices: (sum(counts),) int32 point indices.
    rest_points: (N, 3) float32, mesh-local rest space, stage units.
    rest_normals: (N, 3) float32 for "vertex"/"varying", (sum(counts), 3) for
    "faceVarying", None when unauthored; mesh-local rest space, not normalised.
    normals_interpolation: "vertex" | "varying" | "faceVarying" | None.
    st: (M, 2) float32 UVs or None; st_indices: (K,) int32 or None (indexed
    primvar); st_interpolation: "vertex" | "faceVarying" | ... | None.
    subsets: GeomSubset name -> face indices (int32, sorted as authored).
    subset_materials: subset name -> bound material prim path (UsdShade
    computed binding, purpose "allPurpose") or None.
    material: material bound to the whole mesh, or None.
    world_from_mesh: (4, 4) float64 column-vector at the default time.
    vertex_primvars: name -> (N,) or (N, k) float32 for every numeric primvar
    with vertex/varying interpolation other than normals, UVs and ``skel:*``
    (e.g. ``displayColor``, ``displayOpacity``), flattened if indexed; static
    (read at the default time), not deformed by the rig.
    subdivision_scheme: ``subdivisionScheme`` (``catmullClark``, USD's fallback, ``loop``,
    ``bilinear`` or ``none``); refined at render time to the shot's level
    (:mod:`rig.subdivision`). subdivision_tags: the authored crease/corner attributes
    that refinement does not apply (their names), for a warning.
    """

    path: str
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    rest_points: np.ndarray
    rest_normals: np.ndarray | None
    normals_interpolation: str | None
    st: np.ndarray | None
    st_indices: np.ndarray | None
    st_interpolation: str | None
    subsets: dict[str, np.ndarray]
    subset_materials: dict[str, str | None]
    material: str | None
    world_from_mesh: np.ndarray
    orientation: str = "rightHanded"
    vertex_primvars: dict[str, np.ndarray] = field(default_factory=dict)
    subdivision_scheme: str = "catmullClark"
    subdivision_tags: tuple[str, ...] = ()

    @property
    def num_points(self) -> int:
        return int(self.rest_points.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.face_vertex_counts.shape[0])


@dataclass(frozen=True)
class Skeleton:
    """A UsdSkel Skeleton.

    path: prim path. joints: (J,) joint path tokens, the skeleton's order.
    parents: (J,) int32, parents before children, -1 for roots.
    skel_from_joint_bind: (J, 4, 4) float64, ``bindTransforms`` (UsdSkel uses
    them as skeleton-space bind transforms).
    parent_from_joint_rest: (J, 4, 4) float64, ``restTransforms`` (joint-local);
    used for joints the animation does not drive.
    world_from_skel: (4, 4) float64 at the default time.
    """

    path: str
    joints: tuple[str, ...]
    parents: np.ndarray
    skel_from_joint_bind: np.ndarray
    parent_from_joint_rest: np.ndarray
    world_from_skel: np.ndarray

    @property
    def num_joints(self) -> int:
        return len(self.joints)


@dataclass(frozen=True)
class InbetweenShape:
    """One in-between of a blend shape: ``inbetweens:<name>``.

    weight: the blend-shape weight at which it is fully on (not 0 or 1).
    offsets: (M, 3) float32, mesh rest space, for the blend shape's points.
    normal_offsets: (M, 3) float32 or None.
    attribute_offsets: attribute name -> (M,) float32 (see :class:`MeshAttribute`).
    """

    name: str
    weight: float
    offsets: np.ndarray
    normal_offsets: np.ndarray | None
    attribute_offsets: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class BlendShape:
    """A UsdSkel BlendShape target.

    path: prim path. channel: the name it answers to (the mesh's
    ``skel:blendShapes`` entry). point_indices: (M,) int32 or None (dense:
    M == N). offsets: (M, 3) float32 and normal_offsets (M, 3) float32 or None,
    mesh rest space. inbetweens: sorted by weight. attribute_offsets:
    attribute name -> (M,) float32 deltas of the mesh's shading attributes
    (``facerender:offsets:<name>``, see :class:`MeshAttribute`).
    """

    path: str
    channel: str
    point_indices: np.ndarray | None
    offsets: np.ndarray
    normal_offsets: np.ndarray | None
    inbetweens: tuple[InbetweenShape, ...] = ()
    attribute_offsets: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class MeshAttribute:
    """A per-point shading attribute that the rig blends like positions (blush, wrinkle).

    Declared on the Mesh by ``uniform token[] facerender:attributes``.
    name: the attribute. rest: (N,) float32 neutral values in [0, 1]
    (``primvars:facerender:<name>``, 0 where unauthored). region: (N,) float32
    weight of an ``attribute`` DOF's value at each point
    (``primvars:facerender:<name>:region``, 1 where unauthored). Per frame:
    ``clamp(rest + Σ_k w_k Δ_k + dof · region, 0, 1)``, Δ_k the sub-shapes'
    ``facerender:offsets:<name>`` (:mod:`rig.attributes`).
    """

    name: str
    rest: np.ndarray
    region: np.ndarray


@dataclass(frozen=True)
class SkinnedMesh:
    """A mesh bound to the character's skeleton.

    topology: see :class:`MeshTopology`.
    skel_from_mesh_bind: (4, 4) float64, ``skel:geomBindTransform``.
    joint_indices: (N, E) int32, indices into the **skeleton's** joint order
    (a per-mesh ``skel:joints`` order is remapped at load time). E is the
    primvar's elementSize; constant (rigid) influences are expanded to N rows.
    joint_weights: (N, E) float32, as authored (UsdSkel's LBS uses them as is;
    see :mod:`rig.skinning`).
    rigid: True when the influences were ``constant`` interpolation.
    blend_shapes: the mesh's targets in ``skel:blendShapeTargets`` order.
    skinned: False for a mesh with no joint influences (blend shapes only): it
    is morphed but not skinned and stays in its own space, as UsdSkel does
    (joint_indices / joint_weights are then (N, 1) zeros, unused).
    attributes: the shading attributes it declares (:class:`MeshAttribute`).
    skinning_method: the :data:`rig.skinning.SKINNING` key of the mesh's
    ``primvars:skel:skinningMethod``: "lbs" (``classicLinear``, the fallback)
    or "dqs" (``dualQuaternion``).
    skinning_joints: (K,) int32 skeleton indices of the mesh's joint order
    (``skel:joints``, else every skeleton joint): the joints UsdSkel's DQS
    looks at when it decides per frame whether any joint scales.
    """

    topology: MeshTopology
    skel_from_mesh_bind: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    rigid: bool
    blend_shapes: tuple[BlendShape, ...]
    skinned: bool = True
    attributes: tuple[MeshAttribute, ...] = ()
    skinning_method: str = "lbs"
    skinning_joints: np.ndarray | None = None

    @property
    def path(self) -> str:
        return self.topology.path

    @property
    def influences_per_point(self) -> int:
        return int(self.joint_indices.shape[1])


@dataclass(frozen=True)
class Track:
    """Time samples of one animation attribute, read once.

    times: (T,) float64 stage time codes, increasing; T == 0 means the
    attribute only has a default value (constant), held in values[0].
    values: (max(T, 1), ...) float32 (quaternions float32 (real, i, j, k)).
    """

    times: np.ndarray
    values: np.ndarray


@dataclass(frozen=True)
class Animation:
    """A UsdSkel SkelAnimation.

    path: prim path. joints: the animation's joint order (may be a subset of,
    and ordered differently from, the skeleton's). translations (J_a, 3),
    rotations (J_a, 4) quats real first, scales (J_a, 3) tracks, or None when
    unauthored. blend_shapes: channel names; blend_shape_weights: (S_a,) track
    or None. held: the stage's interpolation type is "held".
    """

    path: str
    joints: tuple[str, ...]
    translations: Track | None
    rotations: Track | None
    scales: Track | None
    blend_shapes: tuple[str, ...]
    blend_shape_weights: Track | None
    held: bool = False


@dataclass(frozen=True)
class WorldTransforms:
    """Local-to-world transforms sampled at some time codes (the animated-transform case).

    times: (T,) float64 stage time codes. world_from_skel: (T, 4, 4) float64.
    world_from_mesh: mesh prim path -> (T, 4, 4) float64. Checked finite and
    invertible when sampled (:func:`rig.usd_import.sample_world_transforms`).
    """

    times: np.ndarray
    world_from_skel: np.ndarray
    world_from_mesh: dict[str, np.ndarray]


@dataclass(frozen=True)
class Character:
    """One SkelRoot: a skeleton, its skinned meshes and its animation.

    source: the file it came from (or "<in-memory stage>").
    skel_root: the SkelRoot prim path. animation: None when not animated.
    meters_per_unit / time_codes_per_second / frames_per_second: from the stage (frame f
    is at time code f · time_codes_per_second / frames_per_second, as ``facerender render``
    numbers frames; :meth:`frame_of` the other way, for errors).
    animated_transforms: the prims (the Skeleton, the meshes or an ancestor of
    theirs) whose transform might be time-varying; () for a static character,
    whose ``world_from_*`` fields are then all there is.
    sample_transforms: for an animated character, ``times -> WorldTransforms``
    (the one hook back into the stage; it keeps the stage open); None otherwise.
    """

    source: str
    skel_root: str
    skeleton: Skeleton
    meshes: tuple[SkinnedMesh, ...]
    animation: Animation | None
    meters_per_unit: float = 0.01
    time_codes_per_second: float = 24.0
    frames_per_second: float = 24.0
    extra: dict = field(default_factory=dict)
    animated_transforms: tuple[str, ...] = ()
    sample_transforms: Callable[[np.ndarray], WorldTransforms] | None = field(default=None, repr=False,
                                                                              compare=False)
    def frames_of(self, times) -> np.ndarray:
        """(F,) float64 shot frames of stage time codes ``times`` (the class docstring)."""
        return np.asarray(times, np.float64) * (self.frames_per_second / self.time_codes_per_second)

    def frame_of(self, t: float) -> str:
        """How an error names time code ``t``: "frame 12", with "(time code 24)" after it
        where the stage's time codes are not its frames."""
        frame = float(self.frames_of(t))
        return f"frame {frame:g}" if frame == float(t) else f"frame {frame:g} (time code {float(t):g})"


__all__ = [
    "MeshTopology", "Skeleton", "InbetweenShape", "BlendShape", "MeshAttribute", "SkinnedMesh", "Track",
    "Animation", "WorldTransforms", "Character",
]
