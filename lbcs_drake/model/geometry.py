"""The minimum-distance technique: closest points between the robot's bodies and obstacles.

Pure NumPy (section 5.2 and the appendix; ERRATA E6). The paper's printed closed forms for the
parameters λ and γ contain sign errors, so every closest pair is computed robustly instead:

- sphere vs platform side face: point–rectangle (only the sphere's centre matters);
- sphere vs link: point–segment;
- rod vs link: segment–segment (Ericson, *Real-Time Collision Detection*, §5.1.9);
- rod vs platform side face: segment–rectangle.

Distances are between the body and the obstacle's *axis* (the sphere's centre, the rod's
segment), not minus the radius; the caller subtracts radii. By the envelope theorem the
gradient of such a minimum distance with respect to the state is the partial derivative with
the closest-point parameters held fixed (E6). The minimum distance has kinks where a link or a
platform edge is parallel to a rod (E7); there any minimiser is returned, consistently.

Every function broadcasts over leading axes: points and vectors are arrays of shape (..., 3)
[ft], and the results have the inputs' broadcast shape. There are no Python loops over
elements, bodies or obstacles; branches are resolved with ``np.where``. Float inputs are
computed in float64; object arrays (e.g. of AutoDiffXd) are passed through unchanged.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Squared lengths at or below this are degenerate (a segment that is a point) [ft²].
_DEGENERATE = 1e-30


def _as_arrays(*arrays):
    """The inputs as arrays: float64, unless one of them is an object array."""
    arrays = [np.asarray(x) for x in arrays]
    if any(x.dtype == object for x in arrays):
        return arrays
    return [np.asarray(x, dtype=np.float64) for x in arrays]


def _dot(x, y):
    """Dot product over the last axis, broadcasting the leading ones."""
    return np.einsum("...k,...k->...", x, y)


def _clip(x, lo, hi):
    # np.minimum/np.maximum instead of np.clip: cheaper on small arrays, and they work on
    # object arrays.
    return np.minimum(np.maximum(x, lo), hi)


def _ratio(num, den, ok):
    """num / den where ok, else 0 (dividing by inf instead of a zero or tiny den)."""
    return num / np.where(ok, den, np.inf)


def _cross(x, y):
    """Cross product over the last axis (np.cross is slow on small arrays)."""
    return x.take(_NEXT, -1) * y.take(_PREV, -1) - x.take(_PREV, -1) * y.take(_NEXT, -1)


_NEXT, _PREV = [1, 2, 0], [2, 0, 1]


def closest_point_on_segment(p, a, b):
    """The point of the segment [a, b] closest to p.

    Args:
        p: the query point(s), (..., 3) [ft].
        a, b: the segment's end points, (..., 3) [ft].

    Returns:
        (point, t): point = a + t (b − a), (..., 3) [ft], and the parameter t ∈ [0, 1],
        shape (...). A degenerate segment (a == b) gives t = 0.
    """
    p, a, b = _as_arrays(p, a, b)
    d = b - a
    dd = _dot(d, d)
    t = _clip(_ratio(_dot(p - a, d), dd, dd > _DEGENERATE), 0.0, 1.0)
    return a + t[..., None] * d, t


def closest_point_on_rectangle(p, c, u, e):
    """The point of the rectangle {c + s·u + t·e : s, t ∈ [−1, 1]} closest to p.

    Args:
        p: the query point(s), (..., 3) [ft].
        c: the rectangle's centre, (..., 3) [ft].
        u, e: its half-extent vectors (not unit), mutually orthogonal, (..., 3) [ft].

    Returns:
        (point, s, t): point = c + s·u + t·e, (..., 3) [ft], and s, t ∈ [−1, 1], shape (...).
        A zero half-extent vector gives the corresponding parameter 0.
    """
    p, c, u, e = _as_arrays(p, c, u, e)
    w = p - c
    uu, ee = _dot(u, u), _dot(e, e)
    # u ⟂ e, so the projection onto the rectangle's plane separates into two clamped 1-D ones.
    s = _clip(_ratio(_dot(w, u), uu, uu > _DEGENERATE), -1.0, 1.0)
    t = _clip(_ratio(_dot(w, e), ee, ee > _DEGENERATE), -1.0, 1.0)
    return c + s[..., None] * u + t[..., None] * e, s, t


def _segment_segment(a0, d1, b0, d2):
    """Parameters (s, t) of the closest points of a0 + s·d1 and b0 + t·d2, s, t ∈ [0, 1].

    Ericson, *Real-Time Collision Detection*, §5.1.9, every branch evaluated and selected
    with np.where.
    """
    r = a0 - b0
    a, e, b = _dot(d1, d1), _dot(d2, d2), _dot(d1, d2)
    c, f = _dot(d1, r), _dot(d2, r)
    ok1, ok2 = a > _DEGENERATE, e > _DEGENERATE
    # s of the point of segment 1 closest to b0 (used when t is clamped to 0, or when
    # segment 2 is a point), and to b0 + d2 (t clamped to 1).
    s_at_t0 = _clip(_ratio(-c, a, ok1), 0.0, 1.0)
    s_at_t1 = _clip(_ratio(b - c, a, ok1), 0.0, 1.0)
    # Both segments proper: s minimises the distance between the two lines, clamped. For
    # parallel lines (denom = 0) every s does: take 0. Then t is the point of line 2 closest
    # to a0 + s·d1; where it leaves [0, 1], clamp it and recompute s for the clamped end.
    # Segment 1 a point: s = 0 and t = f/e, clamped. Segment 2 a point: t = 0, s = s_at_t0.
    # Ericson's denom = ae − b² and numerator bf − ce equal |n|² and n·(d2 × r), n = d1 × d2
    # (Lagrange's identity); the cross products keep them accurate for nearly parallel
    # segments, where ae − b² cancels catastrophically (at an angle of 1e-8 rad it is all
    # rounding error, and the returned distance was off by ~1e-8 ft, picking the wrong end).
    n = _cross(d1, d2)
    denom = _dot(n, n)
    s = _clip(_ratio(_dot(n, _cross(d2, r)), denom, ok1 & ok2 & (denom > 0.0)), 0.0, 1.0)
    t = _ratio(b * s + f, e, ok2)
    s = np.where(t < 0.0, s_at_t0, np.where(t > 1.0, s_at_t1, s))
    s = np.where(ok1, np.where(ok2, s, s_at_t0), 0.0)
    return s, _clip(t, 0.0, 1.0)


def closest_points_segment_segment(a0, a1, b0, b1):
    """Closest points between the segments [a0, a1] and [b0, b1].

    Ericson, *Real-Time Collision Detection*, §5.1.9 (ClosestPtSegmentSegment), with its
    branches evaluated for all elements and selected by ``np.where``. Parallel segments
    (including collinear overlapping ones) and degenerate segments (points) are handled; where
    the minimiser is not unique, one of them is returned, the same one for the same input.

    Args:
        a0, a1: the first segment's end points, (..., 3) [ft].
        b0, b1: the second segment's end points, (..., 3) [ft].

    Returns:
        (pa, pb, s, t): pa = a0 + s (a1 − a0) and pb = b0 + t (b1 − b0), (..., 3) [ft], with
        s, t ∈ [0, 1], shape (...).
    """
    a0, a1, b0, b1 = _as_arrays(a0, a1, b0, b1)
    d1, d2 = a1 - a0, b1 - b0
    s, t = _segment_segment(a0, d1, b0, d2)
    return a0 + s[..., None] * d1, b0 + t[..., None] * d2, s, t


#: The rectangle's four edges as c + S·u + E·e + τ·(DS·u + DE·e), τ ∈ [0, 1], on axis -2:
#: bottom (t = −1), top (t = +1), then the ends s = −1 and s = +1.
_EDGE_S = np.array([[-1.0], [-1.0], [-1.0], [1.0]])
_EDGE_E = np.array([[-1.0], [1.0], [-1.0], [-1.0]])
_EDGE_DS = np.array([[2.0], [2.0], [0.0], [0.0]])
_EDGE_DE = np.array([[0.0], [0.0], [2.0], [2.0]])


def _rectangle_edges(c, u, e):
    """Start points and direction vectors of the rectangle's four edges, (..., 4, 3) each."""
    c, u, e = c[..., None, :], u[..., None, :], e[..., None, :]
    return c + _EDGE_S * u + _EDGE_E * e, _EDGE_DS * u + _EDGE_DE * e


def _nearest_segment_rectangle(seg_edges, rect_edges, a0, a1, c, u, e):
    """Candidates (ii) and (iii) of closest_points_segment_rectangle, and the nearest one.

    Args:
        seg_edges, rect_edges: the closest pairs of candidates (i), (..., 4, 3).
        a0, a1: the segment, of one shape, broadcastable to (..., 3).
        c, u, e: the rectangle, broadcastable to (..., 3).
    """
    shape = seg_edges.shape[:-2]
    uu, ee = _dot(u, u), _dot(e, e)
    # (ii) The two end points against the rectangle (closest_point_on_rectangle, inlined).
    seg_ends = np.concatenate([a0[..., None, :], a1[..., None, :]], axis=-2)
    c_, u_, e_ = c[..., None, :], u[..., None, :], e[..., None, :]
    w = seg_ends - c_
    s = _clip(_ratio(_dot(w, u_), uu[..., None], uu[..., None] > _DEGENERATE), -1.0, 1.0)
    t = _clip(_ratio(_dot(w, e_), ee[..., None], ee[..., None] > _DEGENERATE), -1.0, 1.0)
    rect_ends = c_ + s[..., None] * u_ + t[..., None] * e_
    # (iii) The crossing of the rectangle's plane, if the segment meets it inside the rectangle.
    h = _dot(w, _cross(u, e)[..., None, :])  # signed heights of the end points, (..., 2)
    h0, h1 = h[..., 0], h[..., 1]
    crosses = (h0 * h1 <= 0.0) & (h0 != h1)
    x = a0 + _ratio(h0, h0 - h1, crosses)[..., None] * (a1 - a0)
    w = x - c
    crosses &= (np.abs(_dot(w, u)) <= uu) & (np.abs(_dot(w, e)) <= ee)

    # The nearest of the 7 candidates; the crossing's pair is (x, x), at distance 0 if valid.
    x = np.broadcast_to(x[..., None, :], shape + (1, 3))
    seg = np.concatenate([seg_edges, np.broadcast_to(seg_ends, shape + (2, 3)), x], axis=-2)
    rect = np.concatenate([rect_edges, np.broadcast_to(rect_ends, shape + (2, 3)), x], axis=-2)
    diff = seg - rect
    dist2 = _dot(diff, diff)
    dist2[..., 6] = np.where(crosses, 0.0, np.inf)
    size = dist2[..., 0].size
    rows, k = np.arange(size), np.argmin(dist2.reshape(size, 7), axis=-1)
    return (
        seg.reshape(size, 7, 3)[rows, k].reshape(shape + (3,)),
        rect.reshape(size, 7, 3)[rows, k].reshape(shape + (3,)),
    )


def closest_points_segment_rectangle(a0, a1, c, u, e):
    """Closest points between the segment [a0, a1] and the rectangle (c, u, e).

    The rectangle is {c + s·u + t·e : s, t ∈ [−1, 1]} with u ⟂ e. The candidates are (i) the
    segment against each of the rectangle's four edges, (ii) each end point against the
    rectangle, and (iii) the segment crossing the rectangle's interior (distance 0, both points
    the crossing point). They contain a global minimiser: at a minimiser with both points
    interior to their sets the segment is parallel to the rectangle, and sliding along it
    keeps the distance until an end point or an edge is reached. The nearest candidate is
    returned (the first of equally near ones, in the order above).

    Args:
        a0, a1: the segment's end points, (..., 3) [ft].
        c: the rectangle's centre, (..., 3) [ft].
        u, e: its orthogonal half-extent vectors, (..., 3) [ft].

    Returns:
        (p_seg, p_rect): the closest point on the segment and on the rectangle, (..., 3) [ft].
    """
    a0, a1, c, u, e = _as_arrays(a0, a1, c, u, e)
    a0, a1 = np.broadcast_arrays(a0, a1)
    shape = np.broadcast_shapes(a0.shape, c.shape, u.shape, e.shape)[:-1]
    # (i) The segment against the four edges, stacked on a new axis -2.
    edge_starts, edge_dirs = _rectangle_edges(c, u, e)
    a0_, d = a0[..., None, :], (a1 - a0)[..., None, :]
    s, t = _segment_segment(a0_, d, edge_starts, edge_dirs)
    seg_edges = np.broadcast_to(a0_ + s[..., None] * d, shape + (4, 3))
    rect_edges = np.broadcast_to(edge_starts + t[..., None] * edge_dirs, shape + (4, 3))
    return _nearest_segment_rectangle(seg_edges, rect_edges, a0, a1, c, u, e)


@dataclasses.dataclass
class ClosestPoints:
    """Closest pairs between every robot body and every obstacle.

    The bodies (rows) are the platform's four side faces in ``kinematics.SIDE_NAMES`` order
    (front, rear, right, left), then links 1..n: B = 4 + n. The obstacles are the columns.

    Attributes:
        body_points: (B, N, 3) the closest point on each body [ft].
        obstacle_points: (B, N, 3) the closest point on the obstacle's axis: the sphere's
            centre, or the point of the rod's segment [ft].
        distance: (B, N) the distance between them, not minus the radius [ft].
    """

    body_points: np.ndarray
    obstacle_points: np.ndarray
    distance: np.ndarray


def _check_rows(name, x, rows=None):
    """x as a (rows, 3) array (float64 unless an object array), or a ValueError."""
    (x,) = _as_arrays(x)
    if x.ndim != 2 or x.shape[1] != 3 or (rows is not None and x.shape[0] != rows):
        want = f"({rows}, 3)" if rows is not None else "(k, 3)"
        raise ValueError(f"{name} must have shape {want}, got {x.shape}")
    return x


def _bodies(side_centers, side_u, side_e, link_starts, link_ends):
    sides = [
        _check_rows(name, x, 4)
        for name, x in (("side_centers", side_centers), ("side_u", side_u), ("side_e", side_e))
    ]
    starts = _check_rows("link_starts", link_starts)
    ends = _check_rows("link_ends", link_ends, len(starts))
    return (*sides, starts, ends)


def _result(side_body, side_obstacle, link_body, link_obstacle):
    body = np.concatenate([side_body, link_body], axis=0)
    obstacle = np.concatenate([side_obstacle, link_obstacle], axis=0)
    diff = body - obstacle
    dist2 = _dot(diff, diff)
    # np.sqrt of an object array calls each element's .sqrt(), which floats lack.
    distance = np.sqrt(dist2) if dist2.dtype != object else dist2**0.5
    return ClosestPoints(body, obstacle, distance)


def closest_points_to_spheres(side_centers, side_u, side_e, link_starts, link_ends, centers):
    """Closest points between the robot's bodies and spheres' centres (E6).

    Args:
        side_centers, side_u, side_e: the platform's side faces, (4, 3) each [ft], as returned
            by ``kinematics.platform_sides``.
        link_starts, link_ends: the links' end points, (n, 3) each [ft]; from
            ``kinematics.joint_positions`` J, ``J[:-1]`` and ``J[1:]``.
        centers: the spheres' centres, (q, 3) [ft]; q may be 0.

    Returns:
        ClosestPoints with B = 4 + n rows and N = q columns.
    """
    sc, su, se, ls, le = _bodies(side_centers, side_u, side_e, link_starts, link_ends)
    o = _check_rows("centers", centers)[None, :, :]
    on_side, _, _ = closest_point_on_rectangle(o, sc[:, None], su[:, None], se[:, None])
    on_link, _ = closest_point_on_segment(o, ls[:, None], le[:, None])
    return _result(
        on_side, np.broadcast_to(o, on_side.shape), on_link, np.broadcast_to(o, on_link.shape)
    )


def closest_points_to_rods(
    side_centers, side_u, side_e, link_starts, link_ends, rod_starts, rod_ends
):
    """Closest points between the robot's bodies and rods' axes (E6).

    Args:
        side_centers, side_u, side_e: the platform's side faces, (4, 3) each [ft].
        link_starts, link_ends: the links' end points, (n, 3) each [ft].
        rod_starts, rod_ends: the rods' axis end points, (m, 3) each [ft]; m may be 0.

    Returns:
        ClosestPoints with B = 4 + n rows and N = m columns.
    """
    sc, su, se, ls, le = _bodies(side_centers, side_u, side_e, link_starts, link_ends)
    n = len(ls)
    p = _check_rows("rod_starts", rod_starts)
    q = _check_rows("rod_ends", rod_ends, len(p))
    # One segment–segment problem for all pairs: each rod (columns) against the links and
    # the sides' 16 edges (rows), candidates (i) of closest_points_segment_rectangle.
    edge_starts, edge_dirs = _rectangle_edges(sc, su, se)  # (4, 4, 3)
    starts = np.concatenate([ls, edge_starts.reshape(16, 3)])[:, None, :]  # (n + 16, 1, 3)
    dirs = np.concatenate([le - ls, edge_dirs.reshape(16, 3)])[:, None, :]
    p_, d = p[None, :, :], (q - p)[None, :, :]
    s, t = _segment_segment(p_, d, starts, dirs)  # (n + 16, m)
    on_rod = p_ + s[..., None] * d  # (n + 16, m, 3)
    on_body = starts + t[..., None] * dirs
    # The sides: (4, 4 edges, m, 3) -> (4, m, 4 edges, 3), then candidates (ii) and (iii).
    m = len(p)
    rod_edges = on_rod[n:].reshape(4, 4, m, 3).transpose(0, 2, 1, 3)
    side_edges = on_body[n:].reshape(4, 4, m, 3).transpose(0, 2, 1, 3)
    rod_on_side, side = _nearest_segment_rectangle(
        rod_edges, side_edges, p_, q[None], sc[:, None], su[:, None], se[:, None]
    )
    return _result(side, rod_on_side, on_body[:n], on_rod[:n])


def closest_points_coplanar_rectangles(c_a, u_a, e_a, c_b, u_b, e_b):
    """Closest points between two rectangles that lie in one plane.

    Each rectangle is {c + s·u + t·e : s, t ∈ [−1, 1]} with u ⟂ e, and both lie in the same
    plane (e.g. two platforms' footprints on the ground). The candidates are (i) each of the
    first rectangle's four edges against each of the second's, and (ii) a centre inside the
    other rectangle (distance 0, both points that centre). They contain a global minimiser:
    two disjoint convex polygons are nearest on their boundaries; two that meet either cross
    at their edges (an edge pair at distance 0) or one holds the other, and then its centre.
    The nearest candidate is returned (the first of equally near ones, in the order above).

    Args:
        c_a, u_a, e_a: the first rectangle's centre and half-extent vectors, (..., 3) [ft].
        c_b, u_b, e_b: the second's, (..., 3) [ft], in the first one's plane.

    Returns:
        (p_a, p_b): the closest point on each rectangle, (..., 3) [ft].
    """
    c_a, u_a, e_a, c_b, u_b, e_b = _as_arrays(c_a, u_a, e_a, c_b, u_b, e_b)
    shape = np.broadcast_shapes(c_a.shape, u_a.shape, e_a.shape, c_b.shape, u_b.shape,
                                e_b.shape)[:-1]
    # (i) 4 × 4 edge pairs on a new axis -2: edge k of a against edge l of b at 4k + l.
    starts_a, dirs_a = _rectangle_edges(c_a, u_a, e_a)  # (..., 4, 3)
    starts_b, dirs_b = _rectangle_edges(c_b, u_b, e_b)
    sa, da = starts_a[..., :, None, :], dirs_a[..., :, None, :]
    sb, db = starts_b[..., None, :, :], dirs_b[..., None, :, :]
    s, t = _segment_segment(sa, da, sb, db)  # (..., 4, 4)
    on_a = np.broadcast_to(sa + s[..., None] * da, shape + (4, 4, 3)).reshape(shape + (16, 3))
    on_b = np.broadcast_to(sb + t[..., None] * db, shape + (4, 4, 3)).reshape(shape + (16, 3))

    # (ii) the centre of b inside a, and the centre of a inside b.
    def inside(p, c, u, e):
        w = p - c
        return (np.abs(_dot(w, u)) <= _dot(u, u)) & (np.abs(_dot(w, e)) <= _dot(e, e))

    centres = np.broadcast_to(np.stack(np.broadcast_arrays(c_b, c_a), axis=-2), shape + (2, 3))
    held = np.stack(np.broadcast_arrays(inside(c_b, c_a, u_a, e_a),
                                        inside(c_a, c_b, u_b, e_b)), axis=-1)

    p_a = np.concatenate([on_a, centres], axis=-2)
    p_b = np.concatenate([on_b, centres], axis=-2)
    diff = p_a - p_b
    dist2 = _dot(diff, diff)
    dist2[..., 16:] = np.where(held, 0.0, np.inf)
    size = dist2[..., 0].size
    rows, k = np.arange(size), np.argmin(dist2.reshape(size, 18), axis=-1)
    return (
        p_a.reshape(size, 18, 3)[rows, k].reshape(shape + (3,)),
        p_b.reshape(size, 18, 3)[rows, k].reshape(shape + (3,)),
    )
