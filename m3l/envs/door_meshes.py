"""Low-poly visual meshes for the door's picture (``DoorEnv(meshes="low_poly")``).

Why: the door's 64 x 64 frame draws about 175k mesh triangles (the Panda's link shells 12-22k
each, the mount's pedestal 33k), and a software rasteriser (Mesa llvmpipe) is vertex-bound on
them: most of a frame's cost is triangles that a 64 x 64 image cannot resolve. Two cheaper
geometries were ruled out: robosuite's collision meshes (one per link where the visual has up to
17 parts, each with its material; link1's is as dense as its visual; the pedestal collides as a
cylinder), and convex hulls of the visual parts (the pedestal's feet and the arm's concave shells
filled in: 20 grey levels per pixel off the release's frame).

So each visual part keeps its geom and material and its mesh is simplified by vertex clustering:
vertices in one :data:`CELL` (2 cm, about one pixel of the 64 x 64 ``agentview`` at the robot)
merge into their mean, and triangles that collapse are dropped. Shapes, concavities included,
stay within a cell. A part that would collapse below a solid (fewer than 4 vertices) keeps its
mesh. Only visual geoms (no contacts, no mass) change: collision geoms, masses, inertias and the
geom order are the release meshes' (docs/fidelity.md#door-rendering).
"""

from __future__ import annotations

import mujoco
import numpy as np

MESHES = ("release", "low_poly")
CELL = 0.02  # m, in the mesh frame
_MESH = mujoco.mjtGeom.mjGEOM_MESH


def visual_mesh_geoms(model: mujoco.MjModel) -> list[int]:
    """Ids of the geoms that only draw a mesh: no contacts (contype = conaffinity = 0)."""
    return [
        g for g in range(model.ngeom)
        if model.geom_type[g] == _MESH and not (model.geom_contype[g] or model.geom_conaffinity[g])
    ]  # fmt: skip


def cluster(
    vertices: np.ndarray, faces: np.ndarray, cell: float = CELL
) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: one vertex (the mean) per occupied cell, collapsed triangles dropped."""
    _, inverse = np.unique(np.floor(vertices / cell).astype(np.int64), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    count = np.bincount(inverse)
    points = np.zeros((len(count), 3))
    np.add.at(points, inverse, vertices)
    points /= count[:, None]
    tri = inverse[faces]
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    _, first = np.unique(np.sort(tri, axis=1), axis=0, return_index=True)  # one of each duplicate
    tri = tri[np.sort(first)]
    used = np.unique(tri)
    return points[used], np.searchsorted(used, tri)


def use_low_poly_visuals(spec: mujoco.MjSpec, model: mujoco.MjModel) -> int:
    """Point every visual-only mesh geom of ``spec`` at a clustered copy of its mesh.

    ``model`` is ``spec`` compiled. Its mesh vertices are in the frame MuJoCo chose for the mesh
    (centred, on its principal axes) and its geom poses place that frame, so the copy is built in
    that frame and the geom given that pose: MuJoCo re-centres the copy and composes the offset.
    Returns the number of geoms changed.
    """
    by_id = {geom.id: geom for geom in spec.geoms}
    copies: dict[int, str | None] = {}  # one copy per mesh: the two fingers share theirs
    changed = 0
    for g in visual_mesh_geoms(model):
        mesh = int(model.geom_dataid[g])
        if mesh not in copies:
            copies[mesh] = _add_clustered_copy(spec, model, mesh)
        if copies[mesh] is None:
            continue
        geom = by_id[g]
        if geom.frame is not None:
            raise ValueError(f"geom {geom.name!r} sits in a frame: its compiled pose cannot be set")
        geom.meshname = copies[mesh]
        geom.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
        geom.pos, geom.quat = model.geom_pos[g].tolist(), model.geom_quat[g].tolist()
        changed += 1
    return changed


def _add_clustered_copy(spec: mujoco.MjSpec, model: mujoco.MjModel, mesh: int) -> str | None:
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    first, faces = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    points, tri = cluster(
        model.mesh_vert[start : start + count].astype(np.float64),
        model.mesh_face[first : first + faces],
    )
    if len(points) < 4:  # a part smaller than a cell: MuJoCo needs a solid, and it is cheap anyway
        return None
    name = f"{model.mesh(mesh).name}_lowpoly"
    spec.add_mesh(name=name, uservert=points.ravel().tolist(), userface=tri.ravel().tolist())
    return name


def scene_mesh_faces(scene: mujoco.MjvScene, model: mujoco.MjModel) -> int:
    """Mesh triangles the renderer will draw for ``scene``: what a frame's cost follows here."""
    faces = 0
    for geom in scene.geoms[: scene.ngeom]:
        if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM and model.geom_type[geom.objid] == _MESH:
            faces += int(model.mesh_facenum[model.geom_dataid[geom.objid]])
    return faces
