"""Procedural peg and hole geometry for the insertion task, from 2-D polygons (millimetres).

Nothing here reads a mesh file: every prism is extruded from a polygon, and every non-convex
solid is split into convex prisms, because MuJoCo collides a mesh through its convex hull (a
V-shaped peg given as one mesh would collide like a filled triangle).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, box

# Cross-sections in mm, centred on the peg axis. The six training shapes and the rectangle follow
# the authors' assets (docs/fidelity.md#insertion); the V-shape has no released asset and is our
# design: a chevron 40 mm wide and 40 mm deep whose two arms are 8.9 mm thick (area 600 mm^2),
# pointing towards -y, its notch vertex on the peg axis.
PEG_SECTIONS: dict[str, list[tuple[float, float]]] = {
    "square": [(-15, -15), (15, -15), (15, 15), (-15, 15)],
    "triangle": [(-15, -8.66), (15, -8.66), (0, 17.32)],
    "horizontal": [(-30, -10), (30, -10), (30, 10), (-30, 10)],
    "vertical": [(-10, -25), (10, -25), (10, 25), (-10, 25)],
    "trapezoidal": [(-20, -6.5), (20, -6.5), (12.5, 6.5), (-12.5, 6.5)],
    "rhombus": [(0, -25), (15, 0), (0, 25), (-15, 0)],
    "rectangle": [(-10, -5), (10, -5), (10, 5), (-10, 5)],
    "v_shape": [(-20, 20), (-10, 20), (0, 0), (10, 20), (20, 20), (0, -20)],
}


def _is_convex(poly: Polygon, tol: float = 1e-6) -> bool:
    return poly.convex_hull.area - poly.area <= tol * max(poly.area, 1.0)


def convex_pieces(region: Polygon | MultiPolygon) -> list[Polygon]:
    """Split a polygon (holes allowed) into few convex pieces.

    Constrained Delaunay triangles are merged greedily while the union stays convex
    (Hertel-Mehlhorn in spirit): fewer pieces mean fewer collision pairs per step.
    """
    pieces = [t for t in shapely.constrained_delaunay_triangles(region).geoms if t.area > 1e-9]
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                if pieces[i].intersection(pieces[j]).length <= 1e-9:
                    continue  # not sharing an edge
                union = pieces[i].union(pieces[j])
                if isinstance(union, Polygon) and _is_convex(union):
                    pieces[i] = shapely.normalize(union.simplify(0))
                    del pieces[j]
                    merged = True
                    break
            if merged:
                break
    return pieces


def polygon_vertices(poly: Polygon) -> np.ndarray:
    """Exterior vertices without the closing repeat, (N, 2)."""
    return np.asarray(poly.exterior.coords)[:-1]


def prism(vertices_2d: np.ndarray, z0: float, z1: float, scale: float = 1e-3) -> np.ndarray:
    """Vertices (2N, 3) of a vertical prism in metres; MuJoCo computes the hull faces itself."""
    v = np.asarray(vertices_2d, dtype=float) * scale
    bottom = np.column_stack([v, np.full(len(v), z0)])
    top = np.column_stack([v, np.full(len(v), z1)])
    return np.vstack([bottom, top])


def peg_pieces(name: str) -> list[np.ndarray]:
    """Convex 2-D pieces (mm) of a peg cross-section."""
    return [polygon_vertices(p) for p in convex_pieces(Polygon(PEG_SECTIONS[name]))]


def hole_wall_pieces(name: str, clearance: float = 1.25, margin: float = 15.0) -> list[np.ndarray]:
    """Convex 2-D pieces (mm) of a square slab with the peg's cross-section cut out.

    The cut is the section grown by ``clearance`` on every side with mitred corners, so a
    polygonal peg meets straight walls everywhere, as the authors' 1.25 mm slabs do.
    """
    hole = Polygon(PEG_SECTIONS[name]).buffer(clearance, join_style="mitre", mitre_limit=20.0)
    minx, miny, maxx, maxy = hole.bounds
    slab = box(minx - margin, miny - margin, maxx + margin, maxy + margin)
    return [polygon_vertices(p) for p in convex_pieces(slab.difference(hole))]


def section_area(name: str) -> float:
    return Polygon(PEG_SECTIONS[name]).area


def min_clearance(name: str, clearance: float = 1.25) -> float:
    """Smallest distance (mm) between the peg section and the hole walls (a geometry check)."""
    peg = Polygon(PEG_SECTIONS[name])
    walls = [Polygon(p) for p in hole_wall_pieces(name, clearance)]
    return min(peg.distance(w) for w in walls)


def covers_without_overlap(pieces: Sequence[np.ndarray], region: Polygon) -> bool:
    """The pieces tile the region exactly (used by the tests)."""
    polys = [Polygon(p) for p in pieces]
    union = shapely.union_all(polys)
    total = sum(p.area for p in polys)
    return abs(union.area - region.area) < 1e-6 * region.area and abs(total - union.area) < 1e-6 * total
