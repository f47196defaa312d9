"""ICT's identity basis as blend shapes and controls: ``identity000`` … on the character.

ICT ships 50 PCA identity shapes beside the expressions (repacked as
``identities_000-049.npz``: ``deltas`` (50, N, 3) float32 cm from the neutral; the shared
folder's SOURCE.md). The importer writes the first :data:`IDENTITY_COUNT` as sparse
UsdSkel blend shapes (``/ICTFace/BlendShapes/identity000`` …, offsets and normal offsets
in skin space, cm) when the file is in the source folder, and a ``blendShape`` DOF per
shape in the ``facs`` and ``shapes`` rigs, range ±:data:`IDENTITY_RANGE` (the scan fit's
prior is a unit Gaussian per coefficient, so ±3 is three standard deviations).

How many: the basis is dense (every one of the 26,719 points moves in every shape: the
eyeballs, teeth and lashes too), so each shape costs 26,719 × 24 bytes (offsets and normal
offsets) ≈ 0.64 MB in the asset. The first 10 hold 89 % of the basis's energy (Σ|δ|²;
20: 96 %, 50: 100 %), so the asset carries 10 (+6.4 MB) and not 50 (+32 MB).

Eyes and teeth: the identity deltas move the eyeball, teeth and lash vertices with the
head (the basis was built from whole heads), but a blend shape cannot move a joint: the
eye joints stay at the neutral's eye centres, so a gaze turn pivots about a point up to
the eyeball's identity offset (≈ 0.2 cm per unit of identity000) away from the shifted
eyeball's centre. Harmless at rest; at large coefficients and large gaze angles the
eyeball slides against its lids by about offset × sin(angle).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .blend_shapes import SparseShape, make_shape

IDENTITY_NPZ = "identities_000-049.npz"
IDENTITY_COUNT = 10
IDENTITY_RANGE = 3.0
IDENTITY_PREFIX = "identity"


def is_identity(name: str) -> bool:
    """True for an identity channel name (``identity`` + three digits)."""
    return name.startswith(IDENTITY_PREFIX) and name[len(IDENTITY_PREFIX):].isdigit()


def read_identity_deltas(src: Path, num_points: int, count: int = IDENTITY_COUNT):
    """(names, (count, N, 3) float64 deltas, cm) from ``src``/IDENTITY_NPZ, or None when absent.
    IctImportError naming the file when its shape does not match the neutral's N points."""
    from .facekit import IctImportError

    path = Path(src) / IDENTITY_NPZ
    if not path.is_file() or count <= 0:
        return None
    with np.load(path) as z:
        deltas, names = z["deltas"], [str(n) for n in z["names"]]
    if deltas.ndim != 3 or deltas.shape[1:] != (num_points, 3) or len(names) != len(deltas):
        raise IctImportError(f"{path}: deltas have shape {deltas.shape} ({len(names)} names); "
                             f"want (K, {num_points}, 3) for the neutral's {num_points} points")
    if count > len(deltas):
        import warnings

        warnings.warn(f"{path}: {count} identity shapes asked for, the file has {len(deltas)}: writing those")
    count = min(count, len(deltas))
    for n in names[:count]:
        if not is_identity(n):
            raise IctImportError(f"{path}: identity name {n!r} is not identity<digits>")
    return names[:count], deltas[:count].astype(np.float64)


def identity_shapes(src: Path, neutral_pts: np.ndarray, neutral_nrm: np.ndarray, normals_of, sign: float,
                    rig, epsilon: float, all_eyeballs, lid_layers, count: int = IDENTITY_COUNT) -> list[SparseShape]:
    """The identity blend shapes on the (possibly reshaped) neutral ``neutral_pts`` (N, 3) cm:
    neutral + delta, sparse as every expression shape (:func:`rig.ict.blend_shapes.make_shape`);
    [] when the source has no identity file. ``sign`` flips the normals of a left-handed mesh."""
    read = read_identity_deltas(src, len(neutral_pts), count)
    if read is None:
        return []
    names, deltas = read
    path = Path(src) / IDENTITY_NPZ
    shapes = []
    for name, delta in zip(names, deltas):
        pts = neutral_pts + delta
        nrm = sign * normals_of(pts, sign * neutral_nrm)
        shape, _ = make_shape(name, path, pts, nrm, neutral_pts, neutral_nrm, rig, epsilon, all_eyeballs, lid_layers)
        shapes.append(SparseShape(shape.name, shape.indices, shape.offsets, shape.normal_offsets,
                                  shape.max_dropped_cm, {"facerender:identityBasis": f"{IDENTITY_NPZ}:{name}"}))
    return shapes


def with_identity_dofs(table, rigs, names):
    """(table, rigs) with a ``blendShape`` DOF per identity channel ``names`` (range
    ±IDENTITY_RANGE, clamped) appended to the DOF table and to every rig (RigSpecs)."""
    from ..controls import RigSpec
    from ..dof import Dof, DofTable

    names = list(names)
    extra = [Dof(n, "blendShape", 0.0, -IDENTITY_RANGE, IDENTITY_RANGE, True, target=n,
                 doc=f"ICT identity basis shape {n} (PCA coefficient; the fit's prior is N(0, 1))") for n in names]
    return (DofTable(tuple(table) + tuple(extra)),
            [RigSpec(r.name, r.dofs + tuple(names), r.expressions, r.doc) for r in rigs])


def add_identity_dofs(stage, skel_root: str, names) -> None:
    """:func:`with_identity_dofs` on ``<skel_root>/Controls`` (rewritten in the stage's edit target)."""
    from ..controls import read_controls, write_controls

    names = list(names)
    if not names:
        return
    controls = read_controls(stage, skel_root)
    table, rigs = with_identity_dofs(controls.table, controls.rigs.values(), names)
    write_controls(stage, skel_root, table, rigs, groups=list(controls.groups.values()))
