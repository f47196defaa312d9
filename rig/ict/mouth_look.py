"""The mouth's foundation look, a choice and not data: teeth, gums, tongue and the mouth's
lining, coloured per vertex at import (ICT ships no textures).

Regions (all from the neutral mesh, OBJ space, cm; the face looks down +Z)
    - ``M_Teeth``: 32 closed shells, one per tooth. Along each crown, from its biting edge
      (the lowest point of an upper tooth, the highest of a lower one) to the gum line
      (where the tooth enters the gums), the colour runs from a grey-blue, translucent-
      looking incisal third through a brighter body to a more chromatic, yellower cervical
      third: enamel thins towards the gum, so dentin shows through it there, while the
      edge is enamel alone, with the dark mouth behind it (what dental shade guides
      describe: the cervical third most chromatic, the incisal third most translucent);
      the grey edge is the front teeth's (incisors, canines), not the back teeth's cusps.
    - ``M_GumsTongue``: one shell in UV islands. An island that wraps the teeth's roots
      (the median distance of its vertices to the nearest tooth is under
      ``GUM_ISLAND_CM``) is gum; the rest — the tongue, the floor of the mouth, the back
      of the throat and the uvula — is "tongue" here (redder mucosa; gums and tongue share
      one material, so one roughness and one clear coat of saliva). Gum within
      ``GUM_MARGIN_CM`` of a tooth darkens into the margin's colour (the free gingiva and
      its sulcus, where the gum meets the tooth).
    - ``M_MouthSocket``: ICT models the mouth's lining (cheeks inside, palate, throat) as
      one UV island of ``M_BackHead``, the skin of the back of the head; it is split out
      into its own subset and material (mucosa, not skin: no skin maps; at final its own
      scattering volume, see ``TRANSLUCENT``).
    - A cavity term darkens all three towards the throat: the colour is scaled by
      1 − (1 − ``CAVITY_FLOOR``) · S(depth) where depth is the distance behind the front of
      the front teeth along the mouth's axis (−Z) and S ramps over ``CAVITY_DEPTH_CM``.
      It stands in for the occlusion a baked ambient-occlusion pass would add to what the
      path tracer finds (light reaches the back of the mouth only through the lips), and
      is kept mild: the teeth and the front of the tongue (less than 3 cm in) are not
      darkened, the throat at most to half. A stronger term (to 0.3 from 1.5 cm in)
      rendered the close-up's tongue a quarter darker than the flat albedo before it, and
      the open mouth read as a hole (scenes/mouth_closeup.usda, frame 26).

Colours are linear Rec.709, converted once from the CIELAB values in the comments
(D65, 2°; colour-science), chosen within the ranges reported for natural teeth and oral
mucosa, not measured. Materials: enamel's ior 1.63 (hydroxyapatite) sets the teeth's
specular reflectance; wet mucosa has water's sheen (ior 1.37, a clear coat of saliva over
a rougher tissue lobe).
"""

from __future__ import annotations

import numpy as np

from .facekit import IctImportError
from .geometry import linked_groups, ramp
from .obj import ObjMesh, group_vertices

TEETH, GUMS_TONGUE, SKIN_BACK = "M_Teeth", "M_GumsTongue", "M_BackHead"
#: The mouth's lining, split out of ``M_BackHead`` (whose MTL entry it keeps).
MOUTH_SOCKET = "M_MouthSocket"
MTL_SOURCE = {MOUTH_SOCKET: SKIN_BACK}

# Teeth, along the crown (t = 0 at the biting edge, 1 at the gum line)
TOOTH_INCISAL = (0.361, 0.383, 0.398)   # L* 68, a* -1, b* -2: enamel alone, the mouth behind it
TOOTH_BODY = (0.604, 0.524, 0.406)      # L* 78, a* 1, b* 12
TOOTH_CERVICAL = (0.568, 0.435, 0.274)  # L* 73, a* 3, b* 20: dentin through thin enamel
INCISAL_T = (0.08, 0.35)  # incisal -> body (front teeth only: a molar's cusps stay body-coloured)
FRONT_TEETH_CM = (1.4, 2.2)  # a tooth whose centroid is this far behind the front: front -> back
CERVICAL_T = (0.55, 1.0)  # body -> cervical
#: Tooth vertices this close (cm) to a gum vertex mark the gum line.
GUM_LINE_CM = 0.06
# Gums and tongue
GUM_ALBEDO = (0.474, 0.176, 0.170)      # L* 56, a* 26, b* 12: attached gingiva, coral pink
GUM_MARGIN = (0.344, 0.083, 0.085)      # L* 44, a* 32, b* 14: the margin at the teeth
TONGUE_ALBEDO = (0.460, 0.131, 0.136)   # L* 52, a* 32, b* 13: redder than the gums
SOCKET_ALBEDO = (0.458, 0.155, 0.155)   # L* 54, a* 28, b* 12: cheeks, palate, throat
GUM_ISLAND_CM = 0.4
GUM_MARGIN_CM = (0.03, 0.15)  # gum at the first distance from a tooth is all margin, from the second none
# The cavity's falloff along the mouth's axis
CAVITY_DEPTH_CM = (3.0, 9.0)
CAVITY_FLOOR = 0.5

#: UsdPreviewSurface inputs of the mouth's materials (merged into look.LOOK); their
#: diffuseColor is the fallback of the displayColor primvar they read.
MOUTH_LOOK = {
    GUMS_TONGUE: {"diffuseColor": GUM_ALBEDO, "roughness": 0.45, "ior": 1.37,
                  "clearcoat": 0.35, "clearcoatRoughness": 0.2},
    TEETH: {"diffuseColor": TOOTH_BODY, "roughness": 0.3, "ior": 1.63,
            "clearcoat": 0.5, "clearcoatRoughness": 0.12},
    MOUTH_SOCKET: {"diffuseColor": SOCKET_ALBEDO, "roughness": 0.45, "ior": 1.37,
                   "clearcoat": 0.3, "clearcoatRoughness": 0.2},
}
MOUTH_PRIMVAR_MATERIALS = {name: ("displayColor", None) for name in MOUTH_LOOK}
#: Roughness per vertex (``primvars:roughness``), read by these materials: the gums and the
#: lining one wet value; the tongue glossy on its wet sides, tip and underside and matte on
#: its top, where the filiform papillae stand (by how much the vertex's normal faces up).
ROUGHNESS_PRIMVAR = "roughness"
ROUGHNESS_PRIMVAR_MATERIALS = (GUMS_TONGUE, MOUTH_SOCKET)
GUM_ROUGHNESS = SOCKET_ROUGHNESS = 0.4
TONGUE_ROUGHNESS = (0.3, 0.65)  # sides and underside -> top
TONGUE_TOP_NY = (0.2, 0.7)      # the normal's +Y component over which the top takes over
#: Final quality renders these closed sides as scattering volumes (shading/translucency.py,
#: which reads this attribute of the Material prim and gives the references): diffuse mean
#: free paths R, G, B, mm. Teeth: about 1 mm, between enamel's and dentin's, shorter in
#: blue. The mouth's lining: skin's (Jensen et al. 2001, shading.materials'
#: SKIN_MEAN_FREE_PATH_CM), so light that crosses the cheeks still reaches the mouth red, as
#: it did while the lining was skin (an opaque lining rendered the final close-up's tongue
#: half as bright as that).
TRANSLUCENCY_ATTRIBUTE = "facerender:translucency:meanFreePathMm"
TRANSLUCENT = {TEETH: (1.2, 0.9, 0.7), MOUTH_SOCKET: (3.67, 1.37, 0.68)}


def _group_faces(mesh: ObjMesh, name: str) -> np.ndarray:
    if name not in mesh.groups:
        raise IctImportError(f"{mesh.path}: material group {name!r} not found (groups: {', '.join(mesh.groups)})")
    return mesh.groups[name]


def _face_starts(mesh: ObjMesh) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(mesh.face_counts)[:-1]])


def _components(mesh: ObjMesh, faces: np.ndarray, indices: np.ndarray) -> list[np.ndarray]:
    """Face sets of ``faces`` connected through shared entries of ``indices`` (the
    face-vertex or face-UV index array), largest first."""
    starts = _face_starts(mesh)
    first = {int(f): int(indices[starts[f]]) for f in faces}  # a face stands for its first entry
    links = [(first[int(f)], int(k)) for f in faces for k in indices[starts[f]:starts[f] + mesh.face_counts[f]]]
    of_entry = {x: root for root, members in linked_groups(links).items() for x in members}
    comps: dict[int, list[int]] = {}
    for f in faces:
        comps.setdefault(of_entry[first[int(f)]], []).append(int(f))
    return sorted((np.array(c, np.int64) for c in comps.values()), key=len, reverse=True)


def _face_points(mesh: ObjMesh, faces: np.ndarray) -> np.ndarray:
    """(K,) sorted unique vertex indices of ``faces``."""
    starts = _face_starts(mesh)
    return np.unique(np.concatenate([mesh.face_vertex_indices[starts[f]:starts[f] + mesh.face_counts[f]]
                                     for f in faces]))


def nearest_distance(a: np.ndarray, b: np.ndarray, chunk: int = 256) -> np.ndarray:
    """(len(a),) distance (cm) from each point of ``a`` (A, 3) to the nearest of ``b`` (B, 3)."""
    out = np.empty(len(a))
    for s in range(0, len(a), chunk):
        d2 = ((a[s:s + chunk, None, :] - b[None, :, :]) ** 2).sum(axis=2)
        out[s:s + chunk] = np.sqrt(d2.min(axis=1))
    return out


def mouth_socket_faces(mesh: ObjMesh) -> np.ndarray:
    """(K,) faces of ``M_BackHead``'s UV island that lines the mouth: the island holding the
    back-of-head vertex nearest the gums' centroid."""
    gums = mesh.points[group_vertices(mesh, (GUMS_TONGUE,))].mean(axis=0)
    islands = _components(mesh, _group_faces(mesh, SKIN_BACK), mesh.face_uv_indices)
    nearest = [np.linalg.norm(mesh.points[_face_points(mesh, faces)] - gums, axis=1).min() for faces in islands]
    return np.sort(islands[int(np.argmin(nearest))])


def binding_groups(mesh: ObjMesh) -> dict[str, np.ndarray]:
    """The material subsets to bind: the OBJ's groups with the mouth's lining split out of
    ``M_BackHead`` into ``M_MouthSocket`` (listed after it); still a partition of the faces."""
    socket = mouth_socket_faces(mesh)
    out = {}
    for name, faces in mesh.groups.items():
        if name == SKIN_BACK:
            out[name] = np.setdiff1d(faces, socket).astype(faces.dtype)
            out[MOUTH_SOCKET] = socket.astype(faces.dtype)
        else:
            out[name] = faces
    return out


def gum_vertices(mesh: ObjMesh) -> np.ndarray:
    """(K,) sorted vertex indices of ``M_GumsTongue``'s gum islands (see the module doc)."""
    teeth = mesh.points[group_vertices(mesh, (TEETH,))]
    gums = []
    for faces in _components(mesh, _group_faces(mesh, GUMS_TONGUE), mesh.face_uv_indices):
        ids = _face_points(mesh, faces)
        if np.median(nearest_distance(mesh.points[ids], teeth)) < GUM_ISLAND_CM:
            gums.append(ids)
    return np.unique(np.concatenate(gums)) if gums else np.zeros(0, np.int64)


def cavity(points: np.ndarray, front_z: float) -> np.ndarray:
    """(K,) the cavity term (1 at the front teeth, ``CAVITY_FLOOR`` deep in the throat) of
    ``points`` (K, 3), cm; ``front_z``: the front of the front teeth."""
    return 1.0 - (1.0 - CAVITY_FLOOR) * ramp(front_z - points[:, 2], *CAVITY_DEPTH_CM)


def _mix(a, b, t: np.ndarray) -> np.ndarray:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return a + (b - a) * t[:, None]


def tooth_crown_position(mesh: ObjMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(teeth vertex indices (K,), t (K,), front (K,)): each tooth vertex's place along its
    crown, 0 at the biting edge, 1 at the gum line (above 1: under the gums), and how much
    its tooth is a front tooth (1: incisors and canines, 0 from the second premolar back;
    by the tooth's centroid, ``FRONT_TEETH_CM`` behind the front of the front teeth)."""
    gum_points = mesh.points[group_vertices(mesh, (GUMS_TONGUE,))]
    teeth = [_face_points(mesh, faces) for faces in _components(mesh, _group_faces(mesh, TEETH), mesh.face_vertex_indices)]
    centre_y = np.array([mesh.points[ids, 1].mean() for ids in teeth])
    occlusal_y = centre_y.mean()  # 16 upper and 16 lower teeth: their mean lies between the rows
    front_z = max(mesh.points[ids, 2].max() for ids in teeth)
    ids_all, t_all, front_all = [], [], []
    for ids, cy in zip(teeth, centre_y):
        y = mesh.points[ids, 1]
        height = y.max() - y if cy < occlusal_y else y - y.min()  # from the biting edge
        at_gum = nearest_distance(mesh.points[ids], gum_points) < GUM_LINE_CM
        crown = np.median(height[at_gum]) if at_gum.any() else height.max()
        ids_all.append(ids)
        t_all.append(height / max(crown, 1e-6))
        behind = front_z - mesh.points[ids, 2].mean()
        front_all.append(np.full(len(ids), 1.0 - ramp(np.array([behind]), *FRONT_TEETH_CM)[0]))
    return np.concatenate(ids_all), np.concatenate(t_all), np.concatenate(front_all)


def mouth_colours(mesh: ObjMesh, colour: np.ndarray) -> None:
    """Write the mouth's per-vertex albedo into ``colour`` (N, 3), linear Rec.709: teeth,
    gums and tongue, the mouth's lining, each darkened by the cavity term."""
    teeth_ids, t, front = tooth_crown_position(mesh)
    front_z = mesh.points[teeth_ids, 2].max()
    tooth = _mix(TOOTH_INCISAL, TOOTH_BODY, 1.0 - front * (1.0 - ramp(t, *INCISAL_T)))
    tooth = _mix(tooth, TOOTH_CERVICAL, ramp(t, *CERVICAL_T))
    colour[teeth_ids] = tooth * cavity(mesh.points[teeth_ids], front_z)[:, None]

    inside = group_vertices(mesh, (GUMS_TONGUE,))
    gums = gum_vertices(mesh)
    is_gum = np.isin(inside, gums)
    base = np.tile(np.asarray(TONGUE_ALBEDO, np.float64), (len(inside), 1))
    to_tooth = nearest_distance(mesh.points[inside[is_gum]], mesh.points[teeth_ids])
    base[is_gum] = _mix(GUM_MARGIN, GUM_ALBEDO, ramp(to_tooth, *GUM_MARGIN_CM))
    colour[inside] = base * cavity(mesh.points[inside], front_z)[:, None]

    socket = _face_points(mesh, mouth_socket_faces(mesh))  # (the lips' seam too: the skin reads its maps)
    colour[socket] = np.asarray(SOCKET_ALBEDO) * cavity(mesh.points[socket], front_z)[:, None]


def mouth_roughness(mesh: ObjMesh, normals: np.ndarray) -> np.ndarray:
    """(N,) float32 ``primvars:roughness`` (UsdPreviewSurface's perceptual roughness) of the
    mouth's mucosa (see ``ROUGHNESS_PRIMVAR``); 0.5 on the vertices no material reads it on.
    normals: (N, 3) unit outward vertex normals of the neutral, OBJ space."""
    out = np.full(len(mesh.points), 0.5)
    out[_face_points(mesh, mouth_socket_faces(mesh))] = SOCKET_ROUGHNESS
    inside = group_vertices(mesh, (GUMS_TONGUE,))
    lo, hi = TONGUE_ROUGHNESS
    out[inside] = lo + (hi - lo) * ramp(normals[inside, 1], *TONGUE_TOP_NY)
    out[np.intersect1d(inside, gum_vertices(mesh))] = GUM_ROUGHNESS
    return out.astype(np.float32)
