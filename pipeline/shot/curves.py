"""Hair and other curves: every ``UsdGeom.BasisCurves`` of a shot, read once into plain
data (:class:`Curves`), inside the characters' SkelRoots too (a groom rides its character).

What is read: ``type`` (``linear`` | ``cubic``), ``basis`` (``bspline`` | ``catmullRom`` |
``bezier``), ``wrap`` (``nonperiodic`` | ``periodic`` | ``pinned``), ``curveVertexCounts``,
``points``, ``widths`` (constant, uniform, vertex or varying), and per-curve colour and
melanin from primvars (constant, uniform, or vertex / varying averaged over each strand:
the hair BSDF is one per strand group):

- ``primvars:facerender:eumelanin``, ``primvars:facerender:pheomelanin`` (float,
  concentrations as Mitsuba's ``hair`` BSDF takes them, Chiang et al. 2016);
- ``primvars:displayColor``: the strand's colour, when no melanin is authored;
- a bound UsdPreviewSurface material wins over both.

**Strands bound to the skin** (:mod:`rig.strands`): a curves prim with the relationship
``facerender:bindMesh`` to a Mesh of a character and, per curve (``uniform``),
``primvars:facerender:rootFace`` (int: the face of that mesh), optionally
``primvars:facerender:rootTriangle`` (int, default 0: the fan triangle of the face,
corners 0, k+1, k+2) and ``primvars:facerender:rootBarycentric`` (float2: the weights of
the triangle's second and third corners). The root is that point of the rest mesh; the
strand's points are authored at the rest pose and are carried by the triangle's tangent
frame every frame. ``facerender:hides`` (relationship to GeomSubsets) names mesh parts
the curves replace (the lash cards): not rendered while the curves are.

Spaces and units: ``points`` are curve-local (the prim's space), stage units, at the
shot's first frame, with ``world_from_curves`` (4, 4) float64 column-vector at that
frame; widths are diameters in the same units. Curves are not otherwise animated here
(time-sampled points or transforms are warned about).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom, UsdShade

from pipeline.shot.data import shot_error
from rig.transforms import from_usd_matrix

TYPES = ("linear", "cubic")
BASES = ("bspline", "catmullRom", "bezier")
WRAPS = ("nonperiodic", "periodic", "pinned")
RENDER_PURPOSES = ("default", "render")
EUMELANIN = "primvars:facerender:eumelanin"
PHEOMELANIN = "primvars:facerender:pheomelanin"
BIND_MESH = "facerender:bindMesh"
HIDES = "facerender:hides"
ROOT_FACE = "facerender:rootFace"
ROOT_TRIANGLE = "facerender:rootTriangle"
ROOT_BARYCENTRIC = "facerender:rootBarycentric"
DEFAULT_WIDTH = 1.0  # stage units, when no widths are authored (Hydra's fallback), warned about


@dataclass(frozen=True)
class RootBinding:
    """Where each strand's root sits on a character's mesh (C = the curves).

    mesh: the bound Mesh's prim path. face: (C,) int64 face index; corners: (C, 3) int64
    point indices of the root's triangle (face corners 0, k+1, k+2 for fan triangle k);
    barycentric: (C, 2) float64 weights of the second and third corner (the first's is
    1 minus their sum)."""

    mesh: str
    face: np.ndarray
    corners: np.ndarray
    barycentric: np.ndarray


@dataclass(frozen=True)
class Curves:
    """One BasisCurves prim as the renderer needs it (C curves, N points).

    curve_type, basis, wrap: as authored (basis is ignored for linear curves).
    counts: (C,) int64 curveVertexCounts. points: (N, 3) float32 curve-local, stage units.
    widths: (N,) float32 diameters per point (constant and uniform widths expanded).
    eumelanin, pheomelanin: (C,) float32 per curve, or None when not authored.
    colour: (C, 3) float32 linear displayColor per curve, or None.
    material: the bound material's prim path, or None.
    binding: the roots' :class:`RootBinding`, or None for free curves.
    hides: GeomSubset paths the curves replace while they render.
    """

    path: str
    curve_type: str
    basis: str
    wrap: str
    counts: np.ndarray
    points: np.ndarray
    widths: np.ndarray
    world_from_curves: np.ndarray
    eumelanin: np.ndarray | None = None
    pheomelanin: np.ndarray | None = None
    colour: np.ndarray | None = None
    material: str | None = None
    binding: RootBinding | None = None
    hides: tuple[str, ...] = ()

    @property
    def world_points(self) -> np.ndarray:
        """(N, 3) float64 points in world space at the shot's first frame."""
        m = self.world_from_curves
        return self.points.astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def min_points(curve_type: str, basis: str, wrap: str) -> int:
    """The fewest control points one curve of this type, basis and wrap needs."""
    if curve_type == "linear":
        return 2
    if wrap == "pinned" and basis != "bezier":
        return 2  # phantom points are added at both ends
    if wrap == "periodic":
        return 3
    return 4


def read_curves(path, stage: Usd.Stage, times: np.ndarray) -> tuple[Curves, ...]:
    """Every renderable BasisCurves prim of ``stage`` (active, visible at the first frame,
    purpose default or render), in stage order. ``times``: (F,) the shot's time codes.
    Raises ShotError naming the file, the prim and the value; warns, naming the prim,
    about what it cannot render (an unknown type, basis or wrap: the prim is skipped)."""
    t0 = float(np.asarray(times, np.float64)[0])
    cache = UsdGeom.XformCache(t0)
    out = []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
    for prim in it:
        if not prim.IsA(UsdGeom.Imageable):
            continue
        imageable = UsdGeom.Imageable(prim)
        if imageable.ComputePurpose() not in RENDER_PURPOSES:
            it.PruneChildren()
            continue
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        if imageable.ComputeVisibility(t0) == UsdGeom.Tokens.invisible:
            continue
        curves = _read_prim(path, stage, UsdGeom.BasisCurves(prim), t0, cache)
        if curves is not None:
            out.append(curves)
    return tuple(out)


def _read_prim(path, stage, curves, t0: float, cache) -> Curves | None:
    prim = curves.GetPrim()
    where = prim.GetPath()
    curve_type = str(curves.GetTypeAttr().Get(t0))
    basis = str(curves.GetBasisAttr().Get(t0))
    wrap = str(curves.GetWrapAttr().Get(t0))
    for name, value, allowed in (("type", curve_type, TYPES), ("basis", basis, BASES), ("wrap", wrap, WRAPS)):
        if value not in allowed and not (name == "basis" and curve_type == "linear"):
            warnings.warn(f"{path}: {where}: BasisCurves {name} {value!r} is not supported (one of "
                          f"{', '.join(allowed)}); the curves are not rendered")
            return None
    counts = np.asarray(curves.GetCurveVertexCountsAttr().Get(t0) or [], np.int64)
    points = np.asarray(curves.GetPointsAttr().Get(t0) or [], np.float32).reshape(-1, 3)
    if len(counts) == 0:
        warnings.warn(f"{path}: {where}: BasisCurves has no curves (curveVertexCounts is empty); skipped")
        return None
    if counts.sum() != len(points):
        raise shot_error(path, where, f"curveVertexCounts sum to {int(counts.sum())} but points has "
                         f"{len(points)} entries")
    _check_counts(path, where, counts, curve_type, basis, wrap)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise shot_error(path, where, f"points[{k}] = {points[k].tolist()} is not finite")
    for attr in (curves.GetPointsAttr(), curves.GetCurveVertexCountsAttr()):
        if attr.ValueMightBeTimeVarying():
            warnings.warn(f"{path}: {where}: {attr.GetName()} is time-sampled; curves are rendered as at the "
                          "first frame (bind them to the skin to animate them)")
    if curves.GetNormalsAttr().HasAuthoredValue():
        warnings.warn(f"{path}: {where}: curve normals (oriented ribbons) are not supported; rendered as "
                      "round tubes")
    world = from_usd_matrix(cache.GetLocalToWorldTransform(prim))
    widths = _widths(path, curves, counts, curve_type, basis, wrap, t0)
    eu, pheo = (_per_curve(path, prim, name, counts, t0, 1) for name in (EUMELANIN, PHEOMELANIN))
    colour = _per_curve(path, prim, "primvars:displayColor", counts, t0, 3)
    for name, values in ((EUMELANIN, eu), (PHEOMELANIN, pheo)):
        if values is not None and not (np.isfinite(values).all() and (values >= 0).all()):
            k = int(np.flatnonzero(~(np.isfinite(values) & (values >= 0)))[0])
            raise shot_error(path, where, f"{name} of curve {k} is {float(values[k])}: melanin must be finite "
                             "and not negative")
    material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    return Curves(str(where), curve_type, basis, wrap, counts, points, widths, world,
                  None if eu is None else eu[:, 0], None if pheo is None else pheo[:, 0], colour,
                  str(material.GetPath()) if material else None,
                  _binding(path, stage, prim, counts, t0), _hides(path, stage, prim))


def _check_counts(path, where, counts, curve_type, basis, wrap) -> None:
    """ShotError for a curve with fewer control points than its basis needs, or a Bézier
    curve whose count does not step by 3."""
    need = min_points(curve_type, basis, wrap)
    short = np.flatnonzero(counts < need)
    if short.size:
        k = int(short[0])
        raise shot_error(path, where, f"curve {k} has {int(counts[k])} control points; a {wrap} {curve_type} "
                         f"{basis + ' ' if curve_type == 'cubic' else ''}curve needs at least {need}")
    if curve_type == "cubic" and basis == "bezier":
        off = (counts % 3 != 0) if wrap == "periodic" else ((counts - 4) % 3 != 0)
        if off.any():
            k = int(np.flatnonzero(off)[0])
            rule = "a multiple of 3" if wrap == "periodic" else "4 + 3k"
            raise shot_error(path, where, f"curve {k} has {int(counts[k])} control points; a {wrap} bezier "
                             f"curve needs {rule}")


def segment_counts(counts: np.ndarray, curve_type: str, basis: str, wrap: str) -> np.ndarray:
    """(C,) int64 segments of each curve (USD's rules; pinned adds a phantom point at each end)."""
    counts = np.asarray(counts, np.int64)
    if curve_type == "linear":
        return counts if wrap == "periodic" else counts - 1
    if basis == "bezier":
        return counts // 3 if wrap == "periodic" else (counts - 1) // 3
    if wrap == "periodic":
        return counts
    return counts - 1 if wrap == "pinned" else counts - 3


def _widths(path, curves, counts, curve_type, basis, wrap, t0) -> np.ndarray:
    """(N,) float32 per-point diameters, checked finite and not negative."""
    where = curves.GetPrim().GetPath()
    raw = curves.GetWidthsAttr().Get(t0)
    n = int(counts.sum())
    if raw is None or len(raw) == 0:
        warnings.warn(f"{path}: {where}: BasisCurves has no widths; rendered {DEFAULT_WIDTH:g} unit wide")
        return np.full(n, DEFAULT_WIDTH, np.float32)
    widths = np.asarray(raw, np.float32)
    bad = ~(np.isfinite(widths) & (widths >= 0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise shot_error(path, where, f"widths[{k}] = {float(widths[k])}: widths must be finite and not negative")
    interp = str(curves.GetWidthsInterpolation())
    varying = int((segment_counts(counts, curve_type, basis, wrap) + (wrap != "periodic")).sum())
    expected = {"constant": 1, "uniform": len(counts), "vertex": n, "varying": varying}
    if interp not in expected or len(widths) != expected[interp]:
        raise shot_error(path, where, f"widths has {len(widths)} entries for interpolation {interp!r} "
                         f"(expected {expected.get(interp, 'one of ' + ', '.join(expected))})")
    if interp == "constant":
        return np.full(n, widths[0], np.float32)
    if interp == "uniform":
        return np.repeat(widths, counts).astype(np.float32)
    if interp == "varying" and varying != n:  # segment ends spread evenly over each curve's points
        ends = segment_counts(counts, curve_type, basis, wrap) + (wrap != "periodic")
        out, start = [], 0
        for c, m in zip(counts, ends):
            out.append(np.interp(np.linspace(0, 1, c), np.linspace(0, 1, m), widths[start:start + m]))
            start += m
        return np.concatenate(out).astype(np.float32)
    return widths


def _per_curve(path, prim, name: str, counts, t0, channels: int) -> np.ndarray | None:
    """(C, channels) float32 per-curve values of primvar ``name`` (constant broadcast; vertex
    and varying averaged over each curve), or None when it is not authored."""
    primvar = UsdGeom.Primvar(prim.GetAttribute(name)) if prim.HasAttribute(name) else None
    if primvar is None or not primvar.HasAuthoredValue():
        return None
    values = np.asarray(primvar.ComputeFlattened(t0), np.float32).reshape(-1, channels)
    interp = primvar.GetInterpolation()
    c, n = len(counts), int(counts.sum())
    if interp == "constant" and len(values) >= 1:
        return np.repeat(values[:1], c, axis=0)
    if interp == "uniform" and len(values) == c:
        return values
    if interp in ("vertex", "varying") and len(values) == n:
        warnings.warn(f"{path}: {prim.GetPath()}: {name} varies along the strands; each strand renders with "
                      "its mean (the hair BSDF is one per strand)")
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        return (np.add.reduceat(values, starts, axis=0) / counts[:, None]).astype(np.float32)
    raise shot_error(path, prim.GetPath(), f"{name} has {len(values)} values for interpolation {interp!r} "
                     f"over {c} curves of {n} points")


def _binding(path, stage, prim, counts, t0) -> RootBinding | None:
    """The strands' :class:`RootBinding`, or None when the prim has no ``facerender:bindMesh``.
    A target that is not a Mesh, a face or fan triangle that does not exist, a barycentric
    outside the triangle or primvars of the wrong length are ShotErrors naming the prim."""
    rel = prim.GetRelationship(BIND_MESH)
    if not rel or not rel.GetTargets():
        return None
    where = prim.GetPath()
    targets = rel.GetForwardedTargets()
    mesh_prim = stage.GetPrimAtPath(targets[0]) if targets else None
    if not mesh_prim or not mesh_prim.IsA(UsdGeom.Mesh):
        raise shot_error(path, where, f"{BIND_MESH} targets {targets[0] if targets else rel.GetTargets()[0]}, "
                         "which is not a Mesh of the stage")
    mesh = UsdGeom.Mesh(mesh_prim)
    fvc = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
    fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
    c = len(counts)
    api = UsdGeom.PrimvarsAPI(prim)

    def uniform(name, width, default=None):
        pv = api.GetPrimvar(name)
        if not pv or not pv.HasAuthoredValue():
            if default is None:
                raise shot_error(path, where, f"{BIND_MESH} is set but primvars:{name} is not authored")
            return np.full((c, width), default)
        values = np.asarray(pv.ComputeFlattened(t0), np.float64).reshape(-1, width)
        if len(values) != c:
            raise shot_error(path, where, f"primvars:{name} has {len(values)} values for {c} curves "
                             "(one per curve, uniform)")
        return values

    face = uniform(ROOT_FACE, 1)[:, 0]
    tri = uniform(ROOT_TRIANGLE, 1, 0)[:, 0]
    bary = uniform(ROOT_BARYCENTRIC, 2)
    bad = np.flatnonzero((face < 0) | (face >= len(fvc)) | (face != np.round(face)))
    if bad.size:
        k = int(bad[0])
        raise shot_error(path, where, f"primvars:{ROOT_FACE}[{k}] = {face[k]:g} is not a face of "
                         f"{mesh_prim.GetPath()} (it has {len(fvc)} faces)")
    face = face.astype(np.int64)
    bad = np.flatnonzero((tri < 0) | (tri > fvc[face] - 3) | (tri != np.round(tri)))
    if bad.size:
        k = int(bad[0])
        raise shot_error(path, where, f"primvars:{ROOT_TRIANGLE}[{k}] = {tri[k]:g}: face {face[k]} of "
                         f"{mesh_prim.GetPath()} has {int(fvc[face[k]]) - 2} fan triangles")
    inside = np.isfinite(bary).all(axis=1) & (bary >= -1e-6).all(axis=1) & (bary.sum(axis=1) <= 1 + 1e-6)
    if not inside.all():
        k = int(np.flatnonzero(~inside)[0])
        raise shot_error(path, where, f"primvars:{ROOT_BARYCENTRIC}[{k}] = [{bary[k, 0]:g}, {bary[k, 1]:g}] is "
                         "not inside its triangle (both >= 0, sum <= 1)")
    first = np.concatenate([[0], np.cumsum(fvc)[:-1]])[face]
    tri = tri.astype(np.int64)
    corners = np.stack([fvi[first], fvi[first + tri + 1], fvi[first + tri + 2]], axis=1)
    return RootBinding(str(mesh_prim.GetPath()), face, corners, bary)


def _hides(path, stage, prim) -> tuple[str, ...]:
    rel = prim.GetRelationship(HIDES)
    if not rel:
        return ()
    out = []
    for target in rel.GetForwardedTargets():
        if not stage.GetPrimAtPath(target).IsA(UsdGeom.Subset):
            warnings.warn(f"{path}: {prim.GetPath()}: {HIDES} targets {target}, which is not a GeomSubset; "
                          "ignored")
            continue
        out.append(str(target))
    return tuple(out)


__all__ = ["Curves", "RootBinding", "read_curves", "segment_counts", "min_points", "TYPES", "BASES", "WRAPS"]
