"""The thrust-ball polytope of the QPs, the vertices of each rotor's QP set, and the support
functions over them (docs/allocation.md, "The thrust polytope and what it costs").

The QPs replace the ball ||f_i|| <= T_max,i by the polytope P_i = {n_k . f_i <= rho T_max,i,
k = 1..K} (with z >= 0): K unit normals n_k in rings over the upper hemisphere
(`ball_polytope`), rho chosen so that every vertex of P_i lies on the sphere ||f|| = T_max,i.
So P_i is inside the ball and contains the ball of radius rho T_max,i.

A rotor's QP set is P_i with its tilt half-spaces and z >= T_min (`rotor_vertices`). The
attainable set of the QPs is the image of their product under the linear wrench map, so its
support function in a direction d is separable (`support_in_directions`,
`support_of_points`):

    h(d) = sum over healthy rotors i of  max over the vertices v of rotor i's QP set of
           d . (M_i v),

M_i rotor i's block of a linear map (A_tau for torques, A for wrenches, the arm rotation R_i
for body-frame forces). A demand with d . w > h(d) for some d is out of the QPs' reach.

The vertices of a set of half-spaces are enumerated directly (`halfspace_vertices`: every
three planes that meet in one point inside all the others); the sets here have at most a
hundred planes, so this takes milliseconds and needs no convex-hull library.
"""

from __future__ import annotations

import math

import numpy as np

# Polytope designs inside the thrust ball: rings of facet normals over the upper hemisphere,
# (normals per ring, polar angle of each ring in deg; the first ring is the top facet). Polar
# angles were optimised (Nelder-Mead) for the largest inscribed-to-circumscribed ratio rho; rho
# itself is recomputed from the vertices at construction.
BALL_DESIGNS: dict[int, tuple[tuple[int, ...], tuple[float, ...]]] = {
    19: ((1, 6, 12), (0.0, 40.232, 72.460)),
    37: ((1, 6, 12, 18), (0.0, 28.569, 50.494, 76.956)),
    61: ((1, 6, 12, 18, 24), (0.0, 22.172, 38.878, 58.736, 79.664)),
    87: ((1, 6, 12, 18, 23, 27), (0.0, 17.447, 32.506, 49.084, 64.743, 81.507)),
}


#: Vertex sets already enumerated in this process, by their half-spaces' bytes (every
#: allocator of a vehicle asks for the same few; campaigns build one per run). Read-only.
_VERTICES: dict[bytes, np.ndarray] = {}
_VERTICES_KEPT = 64


def halfspace_vertices(halfspaces: np.ndarray) -> np.ndarray:
    """The vertices of the bounded polytope {x : A x + b <= 0} in 3-D, halfspaces = [A | b]
    (H, 4) (the convention of scipy's HalfspaceIntersection), each once, in no particular
    order: shape (V, 3).

    Every vertex ends an edge, and every edge lies on the line where two planes meet: for each
    pair of planes with independent normals, the line p0 + t d is clipped by all the other
    half-spaces, and the ends of a non-empty piece are vertices. Points within 1e-9 of the
    problem's scale are one vertex (where more than three planes meet, the pairs give it to
    round-off)."""
    hs = np.ascontiguousarray(halfspaces, dtype=float)
    key = hs.tobytes() + bytes(str(hs.shape), "ascii")
    known = _VERTICES.get(key)
    if known is not None:
        return known
    vertices = _enumerate_vertices(hs)
    vertices.setflags(write=False)
    if len(_VERTICES) >= _VERTICES_KEPT:
        _VERTICES.clear()
    _VERTICES[key] = vertices
    return vertices


def _enumerate_vertices(hs: np.ndarray) -> np.ndarray:
    """`halfspace_vertices` without the memo."""
    a, b = hs[:, :3], hs[:, 3]
    h = hs.shape[0]
    scale = 1.0 + float(np.abs(b).max())
    tol = 1e-9 * scale
    i, j = np.triu_indices(h, 1)
    d = np.cross(a[i], a[j])
    size = np.linalg.norm(d, axis=1)
    keep = size > 1e-9 * np.linalg.norm(a[i], axis=1) * np.linalg.norm(a[j], axis=1)
    i, j, d = i[keep], j[keep], d[keep] / size[keep, None]
    # p0: on both planes, nearest the origin along d (d . p0 = 0).
    m = np.stack([a[i], a[j], d], axis=1)
    rhs = np.stack([-b[i], -b[j], np.zeros(i.size)], axis=1)
    p0 = np.linalg.solve(m, rhs[..., None])[..., 0]
    nd = d @ a.T  # (pairs, H): n_k . d
    r = -(b[None, :] + p0 @ a.T)  # n_k . (p0 + t d) + b_k <= 0  <=>  t n_k . d <= r_k
    own = np.zeros_like(nd, dtype=bool)
    own[np.arange(i.size), i] = own[np.arange(i.size), j] = True
    along = np.abs(nd) > 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        t = r / nd
    hi = np.where(along & (nd > 0) & ~own, t, np.inf).min(axis=1)
    lo = np.where(along & (nd < 0) & ~own, t, -np.inf).max(axis=1)
    parallel_ok = np.where(~along & ~own, r >= -tol, True).all(axis=1)
    ok = parallel_ok & np.isfinite(lo) & np.isfinite(hi) & (lo <= hi + tol)
    ends = np.concatenate([p0[ok] + lo[ok, None] * d[ok], p0[ok] + hi[ok, None] * d[ok]])
    if ends.shape[0] == 0:
        raise ValueError("the half-spaces bound no polytope with vertices")
    # One point per cell of a tol grid first (cheap), then merge what straddles cells.
    _, first = np.unique(np.round(ends / tol), axis=0, return_index=True)
    kept = [ends[k] for k in np.sort(first)][:1]
    for q in ends[np.sort(first)][1:]:
        if np.abs(np.array(kept) - q).max(axis=1).min() > tol:
            kept.append(q)
    return np.array(kept)


def ball_polytope(facets: int) -> tuple[np.ndarray, float]:
    """Unit facet normals of a polytope inside the unit half-ball, and its ratio rho.

    The polytope is {f : n_k . f <= rho, z >= 0}: its vertices lie on the unit sphere (so it is
    inside the ball) and it contains the half-ball of radius rho.

    Args:
        facets: number of facets K, one of 19, 37, 61, 87.

    Returns:
        normals, shape (K, 3), and rho (dimensionless, < 1).

    Raises:
        ValueError: no design with that many facets.
    """
    if facets not in BALL_DESIGNS:
        raise ValueError(f"ball_facets must be one of {sorted(BALL_DESIGNS)}, got {facets!r}")
    counts, polar_deg = BALL_DESIGNS[facets]
    normals = []
    for ring, (count, polar) in enumerate(zip(counts, polar_deg, strict=True)):
        theta = math.radians(polar)
        for j in range(count):
            azimuth = 2 * math.pi * (j + 0.5 * (ring % 2)) / count
            normals.append(
                [math.sin(theta) * math.cos(azimuth), math.sin(theta) * math.sin(azimuth),
                 math.cos(theta)]
            )
    normals_arr = np.array(normals)
    halfspaces = np.vstack([np.hstack([normals_arr, -np.ones((facets, 1))]), [0.0, 0.0, -1.0, 0.0]])
    vertices = halfspace_vertices(halfspaces)
    rho = 1.0 / float(np.linalg.norm(vertices, axis=1).max())
    return normals_arr, rho


def rotor_vertices(
    face_normals: np.ndarray, ball_normals: np.ndarray, ball_ratio: float, tmax: float,
    thrust_min: float,
) -> np.ndarray:
    """Vertices of one rotor's QP set: the polytope n_k . f <= rho T_max, the tilt half-spaces
    g . f <= 0 and f_z >= T_min.

    Args:
        face_normals: the rotor's tilt half-space normals g, shape (faces, 3).
        ball_normals: the polytope's normals n_k, shape (K, 3); ball_ratio: rho.
        tmax: the rotor's T_max, N; thrust_min: T_min, N.

    Returns:
        The vertices, shape (V, 3), N (arm frame).
    """
    halfspaces = [[*g, 0.0] for g in face_normals]
    halfspaces += [[*g, -ball_ratio * tmax] for g in ball_normals]
    halfspaces.append([0.0, 0.0, -1.0, thrust_min])
    return halfspace_vertices(np.array(halfspaces))


def sphere_directions(count: int) -> np.ndarray:
    """Nearly uniform unit vectors on the sphere (Fibonacci lattice), shape (count, 3)."""
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    r = np.sqrt(1 - z * z)
    phi = math.pi * (3 - math.sqrt(5)) * k
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def support_in_directions(
    directions: np.ndarray, blocks: list[np.ndarray], vertices: list[np.ndarray]
) -> np.ndarray:
    """h(d) in each of the directions (module docstring).

    Args:
        directions: unit vectors d, shape (M, m).
        blocks: per healthy rotor its block M_i of the map, shape (m, 3).
        vertices: per healthy rotor the vertices of its QP set, shape (V_i, 3).

    Returns:
        h, shape (M,).
    """
    support = np.zeros(len(directions))
    for block, rotor in zip(blocks, vertices, strict=True):
        image = block @ rotor.T  # (m, vertices)
        support += (directions @ image).max(axis=1)
    return support


def stacked_points(
    blocks: list[np.ndarray], vertices: list[np.ndarray], width: int
) -> tuple[np.ndarray, tuple[int, int]]:
    """The images M_i v of every rotor's vertices as rows, grouped by rotor and padded to the
    same count per rotor (repeating a vertex), for `support_of_points`.

    Args:
        blocks, vertices: as `support_in_directions`; width: m (rows of each block).

    Returns:
        points, shape (n_h * count, m), and (n_h, count).
    """
    points = [(block @ rotor.T).T for block, rotor in zip(blocks, vertices, strict=True)]
    count = max((len(p) for p in points), default=0)
    stacked = np.vstack(
        [np.vstack([p, np.repeat(p[:1], count - len(p), axis=0)]) for p in points]
    ) if points else np.zeros((0, width))
    return stacked, (len(points), count)


def support_of_points(points: np.ndarray, shape: tuple[int, int], d: np.ndarray) -> float:
    """h(d) in one direction d (shape (m,)) from `stacked_points`' rows and shape."""
    values = points @ d
    values.shape = shape
    return float(values.max(axis=1).sum())
