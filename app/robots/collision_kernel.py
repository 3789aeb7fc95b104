"""Compiled distances between the arm's capsules, to the workcell's objects, along a step, and the tool
Jacobian's condition number: what `app.robots.collision_guard` runs on every command.

Array layouts (from `CollisionModel.packed` and `app.robots.workcell.pack`):

- chain (n, 13): per joint `[parent, R (9, row-major), p (3)]`, its placement in its parent joint's frame;
  every joint turns about its local z axis.
- frames (n + 1, 12): per joint, base (0) first, `[R (9), p (3)]` in the base frame.
- capsules (m, 8): `[joint, a (3), b (3), radius]`, the segment in the joint's frame.
- hull vertices (h, 3) and hull ranges (m, 2) `[start, count]`: per capsule, the vertices (in its joint's frame)
  of the convex hull of the mesh vertices it contains (count 0: none), a tighter shape for the scene checks.
- objects (o, OBJECT_COLS): `[kind, R (9), c (3), size (3)]`: the object's frame in the base frame and its
  size: a box's half extents, a sphere's radius, a cylinder's radius and half length (along its z), nothing
  for a plane (the solid half-space below its frame's xy plane).

Self pairs are capsule against capsule. A scene entry (capsule `c`, object) is the larger of two lower bounds
on the distance from the mesh vertices inside `c` to the object: the capsule's distance, and, once that is
below `HULL_NEAR`, the hull's separation along a few directions (`hull_object_bound`: the object's axes, then
from the object's nearest point to the capsule's segment and to the hull's lowest vertex along the previous
direction; exact for a plane and for a box face the hull lies over). The capsules overshoot the flat ends of the actuator housings by several
centimetres; their hulls do not.

Distances are signed (negative: overlapping by that much) and exact for capsule-capsule, capsule-sphere and
capsule-plane; capsule-box and capsule-cylinder minimise the object's signed distance field (convex along a
segment) by golden-section search and subtract the search's remaining interval times the segment's length, so
the value is a lower bound within 1e-5 m. A pair whose cheap lower bound (endpoints and the Lipschitz
bound of the field) already exceeds `FAR` keeps that bound: nothing downstream needs more than "far".

Swept check (`segment_clear`): a joint step `dq` moves a point of capsule `c` by at most
`sum_j |dq_j| reach[c, j]`, so along the straight joint-space step from `q0` to `q1` a pair's distance is at
least `(d0 + d1 - motion) / 2`; where that does not prove the pair clear the step is bisected (bounded).
"""

from __future__ import annotations

import math

import numpy as np

from app.core.jit import kernel

BOX, SPHERE, CYLINDER, PLANE = 0, 1, 2, 3
OBJECT_COLS = 16
#: m; beyond this a pair is "far" and its distance may be a lower bound only
FAR = 0.1
_GOLD = 0.6180339887498949
_GOLDEN_STEPS = 60
#: m; the golden-section search stops once its interval spans this much of the segment (then subtracted)
_SEARCH_TOL = 1e-5
#: m; a scene entry whose capsule distance is below this is refined by its hull (every threshold is below it)
HULL_NEAR = FAR / 2
#: m; subtracted from a hull's bound: the stored vertices are rounded to 1e-5 m
HULL_MARGIN = 1e-5


@kernel("void(float64[:, ::1], float64[::1], float64[:, ::1])")
def joint_frames(chain: np.ndarray, q: np.ndarray, frames: np.ndarray) -> None:
    """Every joint's frame in the base frame for configuration `q` (rad) into `frames` (layout: module doc)."""
    frames[0, :] = 0.0
    frames[0, 0] = 1.0
    frames[0, 4] = 1.0
    frames[0, 8] = 1.0
    n = chain.shape[0]
    for i in range(n):
        par = int(chain[i, 0])
        c = math.cos(q[i])
        s = math.sin(q[i])
        # placement rotation times Rz(q): columns 0, 1 mixed, column 2 kept
        m = chain[i]
        a00 = c * m[1] + s * m[2]
        a01 = -s * m[1] + c * m[2]
        a02 = m[3]
        a10 = c * m[4] + s * m[5]
        a11 = -s * m[4] + c * m[5]
        a12 = m[6]
        a20 = c * m[7] + s * m[8]
        a21 = -s * m[7] + c * m[8]
        a22 = m[9]
        f = frames[par]
        out = frames[i + 1]
        for r in range(3):
            f0, f1, f2 = f[3 * r], f[3 * r + 1], f[3 * r + 2]
            out[3 * r] = f0 * a00 + f1 * a10 + f2 * a20
            out[3 * r + 1] = f0 * a01 + f1 * a11 + f2 * a21
            out[3 * r + 2] = f0 * a02 + f1 * a12 + f2 * a22
            out[9 + r] = f[9 + r] + f0 * m[10] + f1 * m[11] + f2 * m[12]


@kernel("void(float64[:, ::1], float64[:, ::1], float64[:, ::1])")
def place_capsules(frames: np.ndarray, capsules: np.ndarray, world: np.ndarray) -> None:
    """The capsules' segments in the base frame: `world[c] = [a (3), b (3)]`."""
    for k in range(capsules.shape[0]):
        f = frames[int(capsules[k, 0])]
        for e in range(2):
            x, y, z = capsules[k, 1 + 3 * e], capsules[k, 2 + 3 * e], capsules[k, 3 + 3 * e]
            for r in range(3):
                world[k, 3 * e + r] = f[9 + r] + f[3 * r] * x + f[3 * r + 1] * y + f[3 * r + 2] * z


@kernel("float64(float64[::1], float64[::1])")
def segment_distance(s: np.ndarray, t: np.ndarray) -> float:
    """The distance between segments `s[:6]` and `t[:6]` (each `[a (3), b (3)]`), Ericson's closest points."""
    d1x, d1y, d1z = s[3] - s[0], s[4] - s[1], s[5] - s[2]
    d2x, d2y, d2z = t[3] - t[0], t[4] - t[1], t[5] - t[2]
    rx, ry, rz = s[0] - t[0], s[1] - t[1], s[2] - t[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-18
    if a <= eps and e <= eps:
        u = 0.0
        v = 0.0
    elif a <= eps:
        u = 0.0
        v = min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            v = 0.0
            u = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            u = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps * a * e else 0.0
            v = (b * u + f) / e
            if v < 0.0:
                v = 0.0
                u = min(max(-c / a, 0.0), 1.0)
            elif v > 1.0:
                v = 1.0
                u = min(max((b - c) / a, 0.0), 1.0)
    px = s[0] + d1x * u - (t[0] + d2x * v)
    py = s[1] + d1y * u - (t[1] + d2y * v)
    pz = s[2] + d1z * u - (t[2] + d2z * v)
    return math.sqrt(px * px + py * py + pz * pz)


@kernel("float64(float64[::1], float64, float64, float64)")
def object_sdf(obj: np.ndarray, x: float, y: float, z: float) -> float:
    """The signed distance (m) from the point to the object (negative inside)."""
    dx, dy, dz = x - obj[10], y - obj[11], z - obj[12]
    # into the object's frame: R^T (p - c)
    lx = obj[1] * dx + obj[4] * dy + obj[7] * dz
    ly = obj[2] * dx + obj[5] * dy + obj[8] * dz
    lz = obj[3] * dx + obj[6] * dy + obj[9] * dz
    kind = int(obj[0])
    if kind == BOX:
        qx, qy, qz = abs(lx) - obj[13], abs(ly) - obj[14], abs(lz) - obj[15]
        ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
        return math.sqrt(ox * ox + oy * oy + oz * oz) + min(max(qx, max(qy, qz)), 0.0)
    if kind == SPHERE:
        return math.sqrt(lx * lx + ly * ly + lz * lz) - obj[13]
    if kind == CYLINDER:
        qr = math.sqrt(lx * lx + ly * ly) - obj[13]
        qz = abs(lz) - obj[14]
        orr, oz = max(qr, 0.0), max(qz, 0.0)
        return math.sqrt(orr * orr + oz * oz) + min(max(qr, qz), 0.0)
    return lz  # PLANE: the half-space below the frame's xy plane


@kernel("float64(float64[::1], float64[::1], float64)")
def capsule_object_distance(obj: np.ndarray, seg: np.ndarray, radius: float) -> float:
    """Signed distance from the capsule (`seg` = [a, b], `radius`) to the object: exact or a lower bound within
    1e-5 m (module doc); at least `FAR` when the pair is far apart."""
    ax, ay, az = seg[0], seg[1], seg[2]
    ux, uy, uz = seg[3] - ax, seg[4] - ay, seg[5] - az
    length = math.sqrt(ux * ux + uy * uy + uz * uz)
    f0 = object_sdf(obj, ax, ay, az)
    f1 = object_sdf(obj, seg[3], seg[4], seg[5])
    kind = int(obj[0])
    if kind == PLANE:
        return min(f0, f1) - radius
    if kind == SPHERE:  # the distance from the centre to the segment
        cx, cy, cz = obj[10] - ax, obj[11] - ay, obj[12] - az
        uu = ux * ux + uy * uy + uz * uz
        t = min(max((cx * ux + cy * uy + cz * uz) / uu, 0.0), 1.0) if uu > 1e-18 else 0.0
        px, py, pz = cx - t * ux, cy - t * uy, cz - t * uz
        return math.sqrt(px * px + py * py + pz * pz) - obj[13] - radius
    bound = 0.5 * (f0 + f1 - length)  # the field is 1-Lipschitz: nowhere on the segment below this
    if bound - radius >= FAR:
        return bound - radius
    lo, hi = 0.0, 1.0
    x1 = hi - _GOLD * (hi - lo)
    x2 = lo + _GOLD * (hi - lo)
    g1 = object_sdf(obj, ax + x1 * ux, ay + x1 * uy, az + x1 * uz)
    g2 = object_sdf(obj, ax + x2 * ux, ay + x2 * uy, az + x2 * uz)
    for _ in range(_GOLDEN_STEPS):
        if (hi - lo) * length <= _SEARCH_TOL:
            break
        if g1 < g2:
            hi = x2
            x2, g2 = x1, g1
            x1 = hi - _GOLD * (hi - lo)
            g1 = object_sdf(obj, ax + x1 * ux, ay + x1 * uy, az + x1 * uz)
        else:
            lo = x1
            x1, g1 = x2, g2
            x2 = lo + _GOLD * (hi - lo)
            g2 = object_sdf(obj, ax + x2 * ux, ay + x2 * uy, az + x2 * uz)
    best = min(min(f0, f1), min(g1, g2))
    return best - (hi - lo) * length - radius


@kernel("UniTuple(float64, 2)(float64[::1], float64[:, ::1], int64, int64, float64, float64, float64)")
def hull_extent(frame: np.ndarray, verts: np.ndarray, start: int, count: int, nx: float, ny: float,
                nz: float) -> tuple[float, float]:
    """The least and the greatest of `n . x` over the hull's vertices `verts[start:start + count]` (in the frame
    `frame`, layout of `joint_frames`), for the base-frame direction `n`."""
    m0 = frame[0] * nx + frame[3] * ny + frame[6] * nz  # R^T n
    m1 = frame[1] * nx + frame[4] * ny + frame[7] * nz
    m2 = frame[2] * nx + frame[5] * ny + frame[8] * nz
    off = frame[9] * nx + frame[10] * ny + frame[11] * nz
    lo = math.inf
    hi = -math.inf
    for k in range(start, start + count):
        d = m0 * verts[k, 0] + m1 * verts[k, 1] + m2 * verts[k, 2]
        lo = min(lo, d)
        hi = max(hi, d)
    return lo + off, hi + off


@kernel("UniTuple(float64, 4)(float64[::1], float64[:, ::1], int64, int64, float64, float64, float64)")
def hull_lowest(frame: np.ndarray, verts: np.ndarray, start: int, count: int, nx: float, ny: float,
                nz: float) -> tuple[float, float, float, float]:
    """The least `n . x` over the hull's vertices (layout of `hull_extent`) and the vertex that gives it (base
    frame)."""
    m0 = frame[0] * nx + frame[3] * ny + frame[6] * nz
    m1 = frame[1] * nx + frame[4] * ny + frame[7] * nz
    m2 = frame[2] * nx + frame[5] * ny + frame[8] * nz
    lo = math.inf
    best = start
    for k in range(start, start + count):
        d = m0 * verts[k, 0] + m1 * verts[k, 1] + m2 * verts[k, 2]
        if d < lo:
            lo = d
            best = k
    x, y, z = verts[best, 0], verts[best, 1], verts[best, 2]
    px = frame[9] + frame[0] * x + frame[1] * y + frame[2] * z
    py = frame[10] + frame[3] * x + frame[4] * y + frame[5] * z
    pz = frame[11] + frame[6] * x + frame[7] * y + frame[8] * z
    return lo + frame[9] * nx + frame[10] * ny + frame[11] * nz, px, py, pz


@kernel("UniTuple(float64, 3)(float64[::1], float64, float64, float64)")
def object_closest_point(obj: np.ndarray, x: float, y: float, z: float) -> tuple[float, float, float]:
    """The point of a box, sphere or cylinder nearest to the point (the point itself when inside)."""
    dx, dy, dz = x - obj[10], y - obj[11], z - obj[12]
    lx = obj[1] * dx + obj[4] * dy + obj[7] * dz
    ly = obj[2] * dx + obj[5] * dy + obj[8] * dz
    lz = obj[3] * dx + obj[6] * dy + obj[9] * dz
    kind = int(obj[0])
    if kind == BOX:
        lx = min(max(lx, -obj[13]), obj[13])
        ly = min(max(ly, -obj[14]), obj[14])
        lz = min(max(lz, -obj[15]), obj[15])
    elif kind == SPHERE:
        norm = math.sqrt(lx * lx + ly * ly + lz * lz)
        if norm > obj[13]:
            lx, ly, lz = lx * obj[13] / norm, ly * obj[13] / norm, lz * obj[13] / norm
    else:  # CYLINDER
        radial = math.sqrt(lx * lx + ly * ly)
        if radial > obj[13]:
            lx, ly = lx * obj[13] / radial, ly * obj[13] / radial
        lz = min(max(lz, -obj[14]), obj[14])
    return (obj[10] + obj[1] * lx + obj[2] * ly + obj[3] * lz,
            obj[11] + obj[4] * lx + obj[5] * ly + obj[6] * lz,
            obj[12] + obj[7] * lx + obj[8] * ly + obj[9] * lz)


@kernel("float64(float64[::1], float64, float64, float64)")
def object_support(obj: np.ndarray, nx: float, ny: float, nz: float) -> float:
    """The greatest `n . x` over a box, sphere or cylinder (`n` a unit vector)."""
    c = nx * obj[10] + ny * obj[11] + nz * obj[12]
    kind = int(obj[0])
    if kind == SPHERE:
        return c + obj[13]
    u0 = nx * obj[1] + ny * obj[4] + nz * obj[7]  # n along the object's axes
    u1 = nx * obj[2] + ny * obj[5] + nz * obj[8]
    u2 = nx * obj[3] + ny * obj[6] + nz * obj[9]
    if kind == BOX:
        return c + obj[13] * abs(u0) + obj[14] * abs(u1) + obj[15] * abs(u2)
    return c + obj[13] * math.sqrt(max(0.0, 1.0 - u2 * u2)) + obj[14] * abs(u2)  # CYLINDER


#: directions `hull_object_bound` tries after the object's axes, each from the last one's lowest hull vertex
_HULL_REFINEMENTS = 4


@kernel("float64(float64[::1], float64[::1], float64[:, ::1], int64, int64, float64[::1])")
def hull_object_bound(obj: np.ndarray, frame: np.ndarray, verts: np.ndarray, start: int, count: int,
                      seg: np.ndarray) -> float:
    """A lower bound on the signed distance from the hull (`verts[start:start + count]` in `frame`) to the
    object: the largest gap between the two along the directions tried (any unit direction's gap, the hull's
    least extent minus the object's greatest, is a lower bound; module doc). `seg`: the capsule's segment in
    the base frame (where the search for a direction starts)."""
    kind = int(obj[0])
    cx, cy, cz = obj[10], obj[11], obj[12]
    best = -math.inf
    for i in range(3):
        if kind == SPHERE or (kind != BOX and i < 2):
            continue  # a box: its three axes; a cylinder and a plane: their z axis
        nx, ny, nz = obj[1 + i], obj[4 + i], obj[7 + i]
        lo, hi = hull_extent(frame, verts, start, count, nx, ny, nz)
        nc = nx * cx + ny * cy + nz * cz
        if kind == PLANE:
            best = max(best, lo - nc)  # the solid half-space below
            continue
        half = obj[13 + i] if kind == BOX else obj[14]
        best = max(best, lo - (nc + half), (nc - half) - hi)
    if kind == PLANE:
        return best - HULL_MARGIN
    # from the segment's point nearest the object's centre (or, where that is inside the object, the hull's
    # lowest vertex in the direction from the centre to it), then from the hull's lowest vertex along the last
    # direction: the direction from the object's nearest point, which approaches the hull's nearest point
    ux, uy, uz = seg[3] - seg[0], seg[4] - seg[1], seg[5] - seg[2]
    wx, wy, wz = cx - seg[0], cy - seg[1], cz - seg[2]
    uu = ux * ux + uy * uy + uz * uz
    t = min(max((wx * ux + wy * uy + wz * uz) / uu, 0.0), 1.0) if uu > 1e-18 else 0.0
    px, py, pz = seg[0] + t * ux, seg[1] + t * uy, seg[2] + t * uz
    if object_sdf(obj, px, py, pz) <= 0.0:
        nx, ny, nz = px - cx, py - cy, pz - cz
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        if norm <= 1e-12:
            return best - HULL_MARGIN
        nx, ny, nz = nx / norm, ny / norm, nz / norm
        lo, px, py, pz = hull_lowest(frame, verts, start, count, nx, ny, nz)
        best = max(best, lo - object_support(obj, nx, ny, nz))
    for _ in range(_HULL_REFINEMENTS):
        qx, qy, qz = object_closest_point(obj, px, py, pz)
        nx, ny, nz = px - qx, py - qy, pz - qz
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        if norm <= 1e-12:
            break  # the point is inside the object
        nx, ny, nz = nx / norm, ny / norm, nz / norm
        lo, px, py, pz = hull_lowest(frame, verts, start, count, nx, ny, nz)
        best = max(best, lo - object_support(obj, nx, ny, nz))
    return best - HULL_MARGIN


_DIST_SIG = ("void(float64[:, ::1], float64[:, ::1], float64[:, ::1], int64[:, ::1], int64[:, ::1], int64[::1], "
             "float64[:, ::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[::1])")


@kernel(_DIST_SIG)
def distances(chain: np.ndarray, capsules: np.ndarray, hulls: np.ndarray, hull_ranges: np.ndarray, pairs: np.ndarray,
              scene: np.ndarray, objects: np.ndarray, q: np.ndarray, frames: np.ndarray, world: np.ndarray,
              out: np.ndarray) -> None:
    """Signed distances at `q`: `out[:k]` the self pairs, then `out[k + s * o + i]` scene capsule `s` against
    object `i`, refined by its hull when near (`frames`, `world`: scratch arrays of shapes (n + 1, 12) and
    (m, 6))."""
    joint_frames(chain, q, frames)
    place_capsules(frames, capsules, world)
    k = pairs.shape[0]
    for p in range(k):
        i, j = pairs[p, 0], pairs[p, 1]
        out[p] = segment_distance(world[i], world[j]) - capsules[i, 7] - capsules[j, 7]
    n_obj = objects.shape[0]
    for s in range(scene.shape[0]):
        c = scene[s]
        frame = frames[int(capsules[c, 0])]
        for o in range(n_obj):
            d = capsule_object_distance(objects[o], world[c], capsules[c, 7])
            if d < HULL_NEAR and hull_ranges[c, 1] > 0:
                d = max(d, hull_object_bound(objects[o], frame, hulls, hull_ranges[c, 0], hull_ranges[c, 1],
                                             world[c]))
            out[k + s * n_obj + o] = d


@kernel("void(float64[:, ::1], int64[:, ::1], int64[::1], int64, float64[::1], float64[::1])")
def motion_bounds(reach: np.ndarray, pairs: np.ndarray, scene: np.ndarray, n_obj: int, dq: np.ndarray,
                  out: np.ndarray) -> None:
    """Per distance entry (layout of `distances`), how far the step `dq` can change it at most (m)."""
    m = reach.shape[0]
    moves = np.empty(m)
    for c in range(m):
        total = 0.0
        for j in range(dq.shape[0]):
            total += abs(dq[j]) * reach[c, j + 1]
        moves[c] = total
    k = pairs.shape[0]
    for p in range(k):
        out[p] = moves[pairs[p, 0]] + moves[pairs[p, 1]]
    for s in range(scene.shape[0]):
        for o in range(n_obj):
            out[k + s * n_obj + o] = moves[scene[s]]


_CLEAR_SIG = ("int64(float64[:, ::1], float64[:, ::1], float64[:, ::1], int64[:, ::1], int64[:, ::1], int64[::1], "
              "float64[:, ::1], float64[:, ::1], "
              "float64[::1], float64[::1], float64[::1], float64[::1], float64, int64, float64[:, ::1], "
              "float64[:, ::1], float64[:, ::1], float64[::1])")


@kernel(_CLEAR_SIG)
def segment_clear(chain: np.ndarray, capsules: np.ndarray, hulls: np.ndarray, hull_ranges: np.ndarray,
                  pairs: np.ndarray, scene: np.ndarray, objects: np.ndarray, reach: np.ndarray, q0: np.ndarray, q1: np.ndarray, d0: np.ndarray,
                  d1: np.ndarray, stop: float, max_evals: int, frames: np.ndarray, world: np.ndarray,
                  stack_d: np.ndarray, bound: np.ndarray) -> int:
    """Whether every entry stays above `stop` along the joint-space segment `q0 -> q1`, given the distances
    at both ends (`d0`, `d1`). An entry already at or below `stop` at `q0` only has to not come closer
    (`d1 >= d0`), so leaving a contact is possible. Returns 1 (proven clear), 0 (an evaluated point is at or
    below `stop`, or an entry gets closer from contact), -1 (not proven within `max_evals` evaluations: treat
    as not clear). `stack_d`: scratch of shape (max_evals + 2, len(d0)); `bound`: scratch like `d0`."""
    n = q0.shape[0]
    e = d0.shape[0]
    dq = np.empty(n)
    for j in range(n):
        dq[j] = q1[j] - q0[j]
    motion_bounds(reach, pairs, scene, objects.shape[0], dq, bound)
    for i in range(e):
        if d0[i] <= stop and d1[i] < d0[i]:
            return 0
        if d0[i] > stop and d1[i] <= stop:
            return 0
    # an explicit stack of intervals [t0, t1] with the rows of stack_d holding their end distances
    stack_d[0, :] = d0
    stack_d[1, :] = d1
    t_lo = np.empty(max_evals + 2)
    t_hi = np.empty(max_evals + 2)
    row_lo = np.empty(max_evals + 2, dtype=np.int64)
    row_hi = np.empty(max_evals + 2, dtype=np.int64)
    t_lo[0], t_hi[0], row_lo[0], row_hi[0] = 0.0, 1.0, 0, 1
    top = 1
    rows = 2
    q = np.empty(n)
    while top > 0:
        top -= 1
        a, b, ra, rb = t_lo[top], t_hi[top], row_lo[top], row_hi[top]
        width = b - a
        proven = True
        for i in range(e):
            if d0[i] <= stop:
                continue  # leaving a contact: checked at the ends only
            if 0.5 * (stack_d[ra, i] + stack_d[rb, i] - bound[i] * width) <= stop:
                proven = False
                break
        if proven:
            continue
        if rows >= max_evals + 2:
            return -1
        mid = 0.5 * (a + b)
        for j in range(n):
            q[j] = q0[j] + mid * dq[j]
        distances(chain, capsules, hulls, hull_ranges, pairs, scene, objects, q, frames, world, stack_d[rows])
        for i in range(e):
            if d0[i] > stop and stack_d[rows, i] <= stop:
                return 0
        rm = rows
        rows += 1
        t_lo[top], t_hi[top], row_lo[top], row_hi[top] = a, mid, ra, rm
        t_lo[top + 1], t_hi[top + 1], row_lo[top + 1], row_hi[top + 1] = mid, b, rm, rb
        top += 2
    return 1


@kernel("UniTuple(float64, 2)(float64[:, ::1])")
def symmetric_extreme_eigenvalues(a: np.ndarray) -> tuple[float, float]:
    """The smallest and largest eigenvalue of the symmetric matrix `a` (overwritten), by cyclic Jacobi
    rotations until the off-diagonal part is below 1e-15 of the diagonal's (or 50 sweeps)."""
    n = a.shape[0]
    for _ in range(50):
        off = 0.0
        diag = 0.0
        for r in range(n):
            diag += a[r, r] * a[r, r]
            for c in range(r + 1, n):
                off += a[r, c] * a[r, c]
        if off <= 1e-30 * diag:
            break
        for p in range(n - 1):
            for r in range(p + 1, n):
                apr = a[p, r]
                if apr == 0.0:
                    continue
                theta = (a[r, r] - a[p, p]) / (2.0 * apr)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # columns p, r
                    akp, akr = a[k, p], a[k, r]
                    a[k, p] = c * akp - s * akr
                    a[k, r] = s * akp + c * akr
                for k in range(n):  # rows p, r
                    apk, ark = a[p, k], a[r, k]
                    a[p, k] = c * apk - s * ark
                    a[r, k] = s * apk + c * ark
    lo = a[0, 0]
    hi = a[0, 0]
    for r in range(1, n):
        lo = min(lo, a[r, r])
        hi = max(hi, a[r, r])
    return lo, hi


@kernel("float64(float64[:, ::1], float64[::1], float64[:, ::1], float64[::1])")
def condition_number(chain: np.ndarray, tool: np.ndarray, frames: np.ndarray, q: np.ndarray) -> float:
    """The condition number of the tool point's 3 x n translational Jacobian (m/rad, base frame) at `q`
    (`tool`: the point in the last joint's frame): how unevenly the joints can move the tool. inf at an exact
    singularity (the arm stretched out, the shoulder or elbow aligned)."""
    joint_frames(chain, q, frames)
    n = chain.shape[0]
    f = frames[n]
    px = f[9] + f[0] * tool[0] + f[1] * tool[1] + f[2] * tool[2]
    py = f[10] + f[3] * tool[0] + f[4] * tool[1] + f[5] * tool[2]
    pz = f[11] + f[6] * tool[0] + f[7] * tool[1] + f[8] * tool[2]
    gram = np.zeros((3, 3))
    for j in range(n):
        g = frames[j + 1]
        zx, zy, zz = g[2], g[5], g[8]
        rx, ry, rz = px - g[9], py - g[10], pz - g[11]
        jx = zy * rz - zz * ry
        jy = zz * rx - zx * rz
        jz = zx * ry - zy * rx
        gram[0, 0] += jx * jx
        gram[0, 1] += jx * jy
        gram[0, 2] += jx * jz
        gram[1, 1] += jy * jy
        gram[1, 2] += jy * jz
        gram[2, 2] += jz * jz
    gram[1, 0] = gram[0, 1]
    gram[2, 0] = gram[0, 2]
    gram[2, 1] = gram[1, 2]
    lo, hi = symmetric_extreme_eigenvalues(gram)
    if not lo > hi * 1e-24:
        return math.inf
    return math.sqrt(hi / lo)


#: bits of `guard`'s status
SLOW_COLLISION = 1  # the step was scaled down: a distance below its threshold was shrinking
SLOW_SINGULAR = 2  # the step was scaled down: the condition number above its slow-down threshold was rising
STOP_COLLISION = 4  # held: the (scaled) step reaches contact, or along it, or could not be proven clear
STOP_SINGULAR = 8  # held: the step would take the condition number past the stop threshold, rising
#: rows of `guard`'s `info` output
INFO_SCALE, INFO_ENTRY, INFO_DISTANCE, INFO_COND = 0, 1, 2, 3

_LN_1000 = math.log(1000.0)

_GUARD_SIG = ("int64(float64[:, ::1], float64[:, ::1], float64[:, ::1], int64[:, ::1], int64[:, ::1], int64[::1], "
              "float64[:, ::1], float64[:, ::1], "
              "float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
              "float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[::1], float64[::1])")


@kernel("float64(float64, float64)")
def servo_scale(distance: float, threshold: float) -> float:
    """MoveIt Servo's collision velocity scale: 1 at `threshold`, falling exponentially to 0.001 at contact
    (and below)."""
    if distance >= threshold:
        return 1.0
    return math.exp(-_LN_1000 * (threshold - max(distance, 0.0)) / threshold)


@kernel(_GUARD_SIG)
def guard(chain: np.ndarray, capsules: np.ndarray, hulls: np.ndarray, hull_ranges: np.ndarray, pairs: np.ndarray,
          scene: np.ndarray, objects: np.ndarray, reach: np.ndarray, tool: np.ndarray, config: np.ndarray, q0: np.ndarray, q1: np.ndarray, d0: np.ndarray,
          d1: np.ndarray, last: np.ndarray, frames: np.ndarray, world: np.ndarray, stack_d: np.ndarray,
          bound: np.ndarray, info: np.ndarray) -> int:
    """The collision and singularity check of one step from the last command `q0` (distances `d0`, condition
    number `last[0]`) toward `q1`. Writes the command to send into `q1` (`q1` itself, `q0 + scale (q1 - q0)`,
    or `q0` on a stop), its distances into `d1` and its condition number into `last[1]`; unless held, `q0`,
    `d0` and `last[0]` then become the sent command's (the next step's start). `info`: the scale,
    the entry (index into the distances) nearest contact and its distance, the condition number. Returns the
    status bits.

    `config`: [self threshold, scene threshold, stop distance, cond slow-down, cond stop, max evaluations].
    A distance below its threshold slows the step by `servo_scale` of the current distance only while the step
    shrinks it (the minimum of the self pairs, the minimum of the scene entries); the condition number above
    its slow-down threshold scales the step by `1 - (c - slow) / (stop - slow)` only while rising. A step is
    then held when any entry would reach `stop` at its end or along it (`segment_clear`), or the condition
    number would be past `stop` and rising."""
    k = pairs.shape[0]
    e = d0.shape[0]
    n = q0.shape[0]
    cond0 = last[0]
    same = True
    for j in range(n):
        if q1[j] != q0[j]:
            same = False
            break
    if same:
        for i in range(e):
            d1[i] = d0[i]
        last[1] = cond0
        info[INFO_SCALE] = 1.0
        info[INFO_COND] = cond0
        info[INFO_ENTRY] = -1.0
        info[INFO_DISTANCE] = math.inf
        return 0
    self_thr, scene_thr, stop, cond_slow, cond_stop = config[0], config[1], config[2], config[3], config[4]
    max_evals = int(config[5])
    distances(chain, capsules, hulls, hull_ranges, pairs, scene, objects, q1, frames, world, d1)
    cond1 = condition_number(chain, tool, frames, q1)
    s0 = math.inf
    s1 = math.inf
    for i in range(k):
        s0 = min(s0, d0[i])
        s1 = min(s1, d1[i])
    c0 = math.inf
    c1 = math.inf
    for i in range(k, e):
        c0 = min(c0, d0[i])
        c1 = min(c1, d1[i])
    status = 0
    scale = 1.0
    if s0 < self_thr and s1 < s0:
        scale = servo_scale(s0, self_thr)
        status |= SLOW_COLLISION
    if c0 < scene_thr and c1 < c0:
        scale = min(scale, servo_scale(c0, scene_thr))
        status |= SLOW_COLLISION
    if cond0 > cond_slow and cond1 > cond0:
        status |= SLOW_SINGULAR
        scale = min(scale, max(0.0, 1.0 - (cond0 - cond_slow) / (cond_stop - cond_slow)))
    if scale < 1.0:
        for j in range(n):
            q1[j] = q0[j] + scale * (q1[j] - q0[j])
        distances(chain, capsules, hulls, hull_ranges, pairs, scene, objects, q1, frames, world, d1)
        cond1 = condition_number(chain, tool, frames, q1)
    clear = segment_clear(chain, capsules, hulls, hull_ranges, pairs, scene, objects, reach, q0, q1, d0, d1, stop,
                          max_evals, frames, world, stack_d, bound)
    if clear != 1:
        status |= STOP_COLLISION
    if cond1 >= cond_stop and cond1 > cond0:
        status |= STOP_SINGULAR
    # the entry nearest contact at the proposed end (what a report names)
    worst = 0
    for i in range(1, e):
        if d1[i] < d1[worst]:
            worst = i
    info[INFO_ENTRY] = float(worst) if e > 0 else -1.0
    info[INFO_DISTANCE] = d1[worst] if e > 0 else math.inf
    info[INFO_SCALE] = scale
    info[INFO_COND] = cond1
    if status & (STOP_COLLISION | STOP_SINGULAR):
        for j in range(n):
            q1[j] = q0[j]
        for i in range(e):
            d1[i] = d0[i]
        last[1] = cond0
        return status
    last[1] = cond1
    last[0] = cond1
    for j in range(n):
        q0[j] = q1[j]
    for i in range(e):
        d0[i] = d1[i]
    return status
