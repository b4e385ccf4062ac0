"""Moving obstacles: polygons with a pose (a reference point and an angle) that follows a
motion law (the plan's, and the setup's squares [S-5]), the nearest point on them, the repulsive
force G2 (SPEC §3), and the check that keeps moves out of them (docs/model.md, "Moving
obstacles").

Obstacle l of run b is the polygon whose edges, about its reference point, are
obs_edges[b, l, :K] (x0, y0, x1, y1, 1/|e|², nx, ny, c; e the edge's vector, n the outward unit
normal, n·x = c the edge's line, K = obs_motion[b, l, MOTION.edges]); the point is at
c(t) = c0 + u sin(ω t + φ) + w cos(ω t + φ) and the polygon turned by
θ(t) = spin (ω t + φ) + swing sin(ω t + φ) about it. Every query works in the obstacle's frame
(q = R(-θ(t)) (x - c(t))), where the polygon stands still; a box about the point holds it (the
MOTION.x0 ... y1 columns: for a square, the square itself), so most queries end with a few
comparisons. An obstacle that does not turn (spin = swing = 0) skips the rotation altogether:
its arithmetic is that of a translation, q = x - c(t), written apart from a turning one's (its
results are bit for bit those of the translations alone).
"""
import taichi as ti

from .. import runtime as rt
from ..model import MOTION
from .launch import kernel
from .walls import NO_HIT, meets_line, stop_point, wall_eps, within_edge


vec2 = ti.math.vec2


@ti.func
def obstacle_at(obs_center0: ti.template(), obs_motion: ti.template(), t, b, l):
    """Obstacle l of run b's reference point at time t: c0 + u sin(ω t + φ) + w cos(ω t + φ)
    (the paper's dynamic squares: u = ±amplitude e_axis, w = 0, φ = 0)."""
    th = obs_motion[b, l, MOTION.omega] * t + obs_motion[b, l, MOTION.phase]
    return (vec2(obs_center0[b, l, 0], obs_center0[b, l, 1])
            + ti.sin(th) * vec2(obs_motion[b, l, MOTION.ux], obs_motion[b, l, MOTION.uy])
            + ti.cos(th) * vec2(obs_motion[b, l, MOTION.wx], obs_motion[b, l, MOTION.wy]))


@ti.func
def rotates(obs_motion: ti.template(), b, l):
    """Whether obstacle l turns (spin or swing non-zero)."""
    return obs_motion[b, l, MOTION.spin] != 0.0 or obs_motion[b, l, MOTION.swing] != 0.0


@ti.func
def obstacle_angle(obs_motion: ti.template(), t, b, l):
    """Obstacle l of run b's angle at time t: spin (ω t + φ) + swing sin(ω t + φ); 0 when it
    does not turn."""
    a = 0.0
    if rotates(obs_motion, b, l):
        th = obs_motion[b, l, MOTION.omega] * t + obs_motion[b, l, MOTION.phase]
        a = obs_motion[b, l, MOTION.spin] * th + obs_motion[b, l, MOTION.swing] * ti.sin(th)
    return a


@ti.func
def rotated(v, a):
    """R(a) v."""
    ca, sa = ti.cos(a), ti.sin(a)
    return vec2(ca * v[0] - sa * v[1], sa * v[0] + ca * v[1])


@ti.func
def obstacle_speed(obs_motion: ti.template(), b, l):
    """A bound on obstacle l's speed: |ω| (|u| + |w|) (its reference point's)."""
    u = vec2(obs_motion[b, l, MOTION.ux], obs_motion[b, l, MOTION.uy])
    w = vec2(obs_motion[b, l, MOTION.wx], obs_motion[b, l, MOTION.wy])
    return ti.abs(obs_motion[b, l, MOTION.omega]) * (u.norm() + w.norm())


@ti.func
def turning_speed(obs_motion: ti.template(), b, l):
    """A bound on the speed of a turning obstacle's points: obstacle_speed plus
    |ω| (|spin| + |swing|) times its radius."""
    return obstacle_speed(obs_motion, b, l) + (
        ti.abs(obs_motion[b, l, MOTION.omega]) * obs_motion[b, l, MOTION.radius]
        * (ti.abs(obs_motion[b, l, MOTION.spin]) + ti.abs(obs_motion[b, l, MOTION.swing])))


@ti.func
def obstacle_edge(obs_edges: ti.template(), b, l, e):
    return (vec2(obs_edges[b, l, e, 0], obs_edges[b, l, e, 1]),
            vec2(obs_edges[b, l, e, 2], obs_edges[b, l, e, 3]))


@ti.func
def edge_count(obs_motion: ti.template(), b, l):
    return ti.cast(obs_motion[b, l, MOTION.edges], ti.i32)  # stored as a float: a whole number


@ti.func
def box(obs_motion: ti.template(), b, l):
    """The corners (lo, hi) of the box that holds obstacle l, in its frame."""
    return (vec2(obs_motion[b, l, MOTION.x0], obs_motion[b, l, MOTION.y0]),
            vec2(obs_motion[b, l, MOTION.x1], obs_motion[b, l, MOTION.y1]))


@ti.func
def box_gap2(q, obs_motion: ti.template(), b, l):
    """The squared distance from q (the obstacle's frame) to obstacle l's box."""
    lo, hi = box(obs_motion, b, l)
    g = q - ti.math.clamp(q, lo, hi)
    return g.dot(g)


@ti.func
def ray_crosses(q, a, b):
    """Whether the ray from q to +x crosses the edge [a, b] (the crossing-number rule, without a
    division)."""
    out = False
    if (a[1] > q[1]) != (b[1] > q[1]):
        # q[0] < a[0] + (q[1] - a[1]) (b[0] - a[0]) / (b[1] - a[1])
        lhs = (q[0] - a[0]) * (b[1] - a[1])
        rhs = (q[1] - a[1]) * (b[0] - a[0])
        out = lhs < rhs
        if b[1] < a[1]:
            out = lhs > rhs
    return out


@ti.func
def nearest_on_obstacle(q, obs_motion: ti.template(), obs_edges: ti.template(), b, l):
    """[S-6] The point of the solid polygon l nearest to q (its frame): q itself inside, else
    the nearest point of its edges. Only a point inside the box can be inside the polygon, so
    only then are the edges' crossings counted."""
    lo, hi = box(obs_motion, b, l)
    inside_box = in_box(q, lo, hi)
    best = q
    d2 = 1e30
    inside = False
    for e in range(edge_count(obs_motion, b, l)):
        a, c = obstacle_edge(obs_edges, b, l, e)
        t = ti.math.clamp((q - a).dot(c - a) * obs_edges[b, l, e, 4], 0.0, 1.0)
        s = a + t * (c - a)
        if (q - s).dot(q - s) < d2:
            d2 = (q - s).dot(q - s)
            best = s
        if inside_box:
            if ray_crosses(q, a, c):
                inside = not inside
    if inside:
        best = q
    return best


@ti.func
def inside_obstacle(q, obs_edges: ti.template(), b, l, K):
    """Whether q (the obstacle's frame) lies inside polygon l."""
    inside = False
    for e in range(K):
        a, c = obstacle_edge(obs_edges, b, l, e)
        if ray_crosses(q, a, c):
            inside = not inside
    return inside


@ti.func
def g2_from(p, s, strength, rng, floor):
    """[S-7] G2 = strength (p - s)/d³ of one obstacle whose nearest point to p is s, for
    d = |p - s| <= range, d floored (G2 in Simulation study, Static obstacle)."""
    d_vec = p - s
    d = d_vec.norm()
    f = vec2(0.0, 0.0)
    if d <= rng:
        df = ti.max(d, floor)
        f = strength * d_vec / (df * df * df)
    return f


@ti.func
def g2_turning(x, c, a, obs_motion: ti.template(), obs_edges: ti.template(), strength, rng,
               floor, b, l):
    """[S-7] G2 at x of a turning obstacle l at pose (c, a): computed in its frame from its
    nearest point, turned back. An obstacle whose box lies beyond G2's range gives 0."""
    q = rotated(x - c, -a)
    f = vec2(0.0, 0.0)
    if box_gap2(q, obs_motion, b, l) <= rng * rng:
        f = rotated(g2_from(q, nearest_on_obstacle(q, obs_motion, obs_edges, b, l),
                            strength, rng, floor), a)
    return f


@ti.func
def g2_moving(x, centers: ti.template(), angles: ti.template(), obs_motion: ti.template(),
              obs_edges: ti.template(), n_obs, strength, rng, floor, b, turning: ti.template()):
    """[S-7] Σ_l G2 of the moving obstacles at x, the obstacles' reference points at `centers`
    (B, L, 2), their angles angles[b, l, 0] (B, L, 2). An obstacle whose box lies beyond G2's
    range is skipped. `turning` (compile time): whether any obstacle of the batch turns."""
    f = vec2(0.0, 0.0)
    for l in range(n_obs):
        if ti.static(not turning):
            q = x - vec2(centers[b, l, 0], centers[b, l, 1])
            if box_gap2(q, obs_motion, b, l) <= rng * rng:
                f += g2_from(q, nearest_on_obstacle(q, obs_motion, obs_edges, b, l),
                             strength, rng, floor)
        elif not rotates(obs_motion, b, l):
            q = x - vec2(centers[b, l, 0], centers[b, l, 1])
            if box_gap2(q, obs_motion, b, l) <= rng * rng:
                f += g2_from(q, nearest_on_obstacle(q, obs_motion, obs_edges, b, l),
                             strength, rng, floor)
        else:
            f += g2_turning(x, vec2(centers[b, l, 0], centers[b, l, 1]), angles[b, l, 0],
                            obs_motion, obs_edges, strength, rng, floor, b, l)
    return f


@ti.func
def obstacle_crossing(q0, d, obs_edges: ti.template(), b, l, K):
    """The first edge of polygon l that the move q0 -> q0 + d (its frame) crosses from outside,
    or ends within WALL_EPS/2 of: (s, e), e = -1 when none. The test of walls.first_crossing,
    on the obstacle's edges (their normals point out of the obstacle: the walkable side)."""
    q = q0 + d
    h = 0.5 * wall_eps()
    s_min = NO_HIT
    hit = -1
    for e in range(K):
        n = vec2(obs_edges[b, l, e, 5], obs_edges[b, l, e, 6])
        s = meets_line(q0, d, q, n, obs_edges[b, l, e, 7], h)
        if s < s_min:
            a, a1 = obstacle_edge(obs_edges, b, l, e)
            if within_edge(q0 + s * d, a, a1):
                s_min = s
                hit = e
    return s_min, hit


#: a turning obstacle's move check follows the relative path through sub-steps whose chords
#: stay within ARC_TOL (model units, both precisions: 50 µm when the unit is 20 m) of it
#: (docs/model.md, "Moving obstacles"); at most MAX_ARC_STEPS of them
ARC_TOL = 2.5e-6
MAX_ARC_STEPS = 64


@ti.func
def arc_steps(r0, r1, da):
    """How many sub-steps the relative path of the move r0 -> r1 (about the pivot) under a turn
    da needs: its chords between sub-steps stay within ARC_TOL of it. The path
    q(s) = R(-a0 - s da) (r0 + s (r1 - r0)) has |q''| <= da² max(|r0|, |r1|) + 2 |da| |r1 - r0|,
    and a chord over 1/m of it lies within |q''| / (8 m²) of the path."""
    bound = da * da * ti.max(r0.norm(), r1.norm()) + 2.0 * ti.abs(da) * (r1 - r0).norm()
    m = ti.cast(ti.ceil(ti.sqrt(bound / ti.static(8.0 * ARC_TOL))), ti.i32)
    return ti.min(ti.max(m, 1), MAX_ARC_STEPS)


@ti.func
def slab_far(q0, q1, obs_motion: ti.template(), b, l, h):
    """Whether the move q0 -> q1 (the obstacle's frame) stays on one side of a slab of its box
    grown by h: both ends at or past one side. As one signed gap and one test (LLVM turns a
    chain of comparisons into a chain of branches; most moves are far from most obstacles, in
    a pattern no branch predictor learns): near along axis k means min(q0, q1) < hi + h and
    max(q0, q1) > lo - h, i.e. max(min - (hi + h), (lo - h) - max) < 0, exactly (a difference of
    two normal floats is 0 only when they are equal)."""
    lo, hi = box(obs_motion, b, l)
    gap = -1.0
    for k in ti.static(range(2)):
        gap = ti.max(gap, ti.max(ti.min(q0[k], q1[k]) - (hi[k] + h),
                                 (lo[k] - h) - ti.max(q0[k], q1[k])))
    return gap >= 0.0


@ti.func
def in_box(q, lo, hi):
    """Whether q lies strictly inside the box [lo, hi], as one signed gap (see slab_far)."""
    return ti.max(ti.max(lo[0] - q[0], q[0] - hi[0]), ti.max(lo[1] - q[1], q[1] - hi[1])) < 0.0


@ti.func
def segment_gap(r0, r1):
    """The distance from the origin to the segment [r0, r1]."""
    d = r1 - r0
    d2 = d.dot(d)
    u = 0.0
    if d2 > 0.0:
        u = ti.math.clamp(-r0.dot(d) / d2, 0.0, 1.0)
    return (r0 + u * d).norm()


@ti.func
def stop_at_turning(p0, p, v, obs_now: ti.template(), obs: ti.template(),
                    obs_angle: ti.template(), n_obs, obs_motion: ti.template(),
                    obs_edges: ti.template(), b):
    """The move p0 -> p checked against the moving obstacles, each in its own frame (its pose at
    t, obs_now and obs_angle[..., 0], and at t + dt, obs and obs_angle[..., 1]). For an obstacle
    that does not turn, the move q0 = p0 - c(t) -> q1 = p - c(t + dt); for one that turns, the
    relative path of the move (its points turned by the obstacle's angle, interpolated over the
    step) through arc_steps sub-steps, each chord checked in turn. A move that would enter one
    stops WALL_EPS in front of the line of the edge it would enter by, carried with the obstacle,
    its velocity into that edge reflected [S-8] (walls.stop_point). A move that stays on one side
    of a slab of an obstacle's box, grown by the crossing test's band WALL_EPS/2 (a move that ends
    in the band is stopped), or, for one that turns, farther from its reference point than its
    radius and the band, is rejected without a division (most moves are far from every obstacle).
    Returns (p, v, 1 if stopped else 0)."""
    h = 0.5 * wall_eps()
    s_min = NO_HIT
    hit_l = -1
    hit_e = -1
    hit_q = vec2(0.0, 0.0)  # the stopping chord's start and move, the hit obstacle's frame
    hit_d = vec2(0.0, 0.0)
    hit_s = 0.0  # where along that chord
    for l in range(n_obs):
        c0 = vec2(obs_now[b, l, 0], obs_now[b, l, 1])
        c1 = vec2(obs[b, l, 0], obs[b, l, 1])
        K = edge_count(obs_motion, b, l)
        if not rotates(obs_motion, b, l):
            q0 = p0 - c0
            q1 = p - c1
            if not slab_far(q0, q1, obs_motion, b, l, h):
                s, e = obstacle_crossing(q0, q1 - q0, obs_edges, b, l, K)
                if s < s_min:
                    s_min = s
                    hit_l = l
                    hit_e = e
        else:
            r0 = p0 - c0
            r1 = p - c1
            # |R q| = |q|: the relative path stays as far from the point as r0 -> r1 does
            if segment_gap(r0, r1) <= obs_motion[b, l, MOTION.radius] + h:
                a0 = obs_angle[b, l, 0]
                a1 = obs_angle[b, l, 1]
                m = arc_steps(r0, r1, a1 - a0)
                qa = rotated(r0, -a0)
                found = False
                for k in range(m):
                    if not found:
                        qb = rotated(r1, -a1)  # the end is the end point's exact frame
                        if k < m - 1:
                            u = (k + 1.0) / m
                            qb = rotated(r0 + u * (r1 - r0), -(a0 + u * (a1 - a0)))
                        if not slab_far(qa, qb, obs_motion, b, l, h):
                            s, e = obstacle_crossing(qa, qb - qa, obs_edges, b, l, K)
                            if e >= 0:
                                found = True
                                sg = (k + s) / m
                                if sg < s_min:
                                    s_min = sg
                                    hit_l = l
                                    hit_e = e
                                    hit_q = qa
                                    hit_d = qb - qa
                                    hit_s = s
                        qa = qb
    hit = 0
    if hit_l >= 0:
        hit = 1
        c1 = vec2(obs[b, hit_l, 0], obs[b, hit_l, 1])
        n = vec2(obs_edges[b, hit_l, hit_e, 5], obs_edges[b, hit_l, hit_e, 6])
        if not rotates(obs_motion, b, hit_l):
            q0 = p0 - vec2(obs_now[b, hit_l, 0], obs_now[b, hit_l, 1])
            d = (p - c1) - q0
            d0 = n.dot(q0) - obs_edges[b, hit_l, hit_e, 7]  # q0's distance from the line (> -h)
            p = c1 + stop_point(q0, d, n, d0, s_min)
            vn = v.dot(n)
            if vn < 0.0:
                v = v - 2.0 * vn * n
        else:
            a1 = obs_angle[b, hit_l, 1]
            d0 = n.dot(hit_q) - obs_edges[b, hit_l, hit_e, 7]  # the chord's start's (> -h)
            p = c1 + rotated(stop_point(hit_q, hit_d, n, d0, hit_s), a1)
            nw = rotated(n, a1)  # the edge's normal at t + dt
            vn = v.dot(nw)
            if vn < 0.0:
                v = v - 2.0 * vn * nw
    return p, v, hit


@ti.func
def stop_at_obstacles(p0, p, v, obs_now: ti.template(), obs: ti.template(),
                      obs_angle: ti.template(), n_obs, obs_motion: ti.template(),
                      obs_edges: ti.template(), b, turning: ti.template()):
    """The move p0 -> p checked against the moving obstacles (stop_at_turning when some obstacle
    of the batch turns: `turning`, at compile time); for translations alone, each in its own
    frame (its reference point at t, obs_now, and at t + dt, obs: the move q0 = p0 - c(t) ->
    q1 = p - c(t + dt)). A move that would enter one stops WALL_EPS in front of the line of the
    edge it would enter by, carried with the obstacle, its velocity into that edge reflected
    [S-8] (walls.stop_point). A move that stays on one side of a slab of an obstacle's box, grown
    by the crossing test's band WALL_EPS/2 (a move that ends in the band is stopped), is rejected
    without a division (most moves are far from every obstacle). Returns (p, v, 1 if stopped
    else 0)."""
    hit = 0
    if ti.static(turning):
        p, v, hit = stop_at_turning(p0, p, v, obs_now, obs, obs_angle, n_obs, obs_motion,
                                    obs_edges, b)
    else:
        h = 0.5 * wall_eps()
        s_min = NO_HIT
        hit_l = -1
        hit_e = -1
        for l in range(n_obs):
            q0 = p0 - vec2(obs_now[b, l, 0], obs_now[b, l, 1])
            q1 = p - vec2(obs[b, l, 0], obs[b, l, 1])
            if not slab_far(q0, q1, obs_motion, b, l, h):
                s, e = obstacle_crossing(q0, q1 - q0, obs_edges, b, l,
                                         edge_count(obs_motion, b, l))
                if s < s_min:
                    s_min = s
                    hit_l = l
                    hit_e = e
        if hit_l >= 0:
            hit = 1
            c1 = vec2(obs[b, hit_l, 0], obs[b, hit_l, 1])
            q0 = p0 - vec2(obs_now[b, hit_l, 0], obs_now[b, hit_l, 1])
            d = (p - c1) - q0
            n = vec2(obs_edges[b, hit_l, hit_e, 5], obs_edges[b, hit_l, hit_e, 6])
            d0 = n.dot(q0) - obs_edges[b, hit_l, hit_e, 7]  # q0's distance from the line (> -h)
            p = c1 + stop_point(q0, d, n, d0, s_min)
            vn = v.dot(n)
            if vn < 0.0:
                v = v - 2.0 * vn * n
    return p, v, hit


@ti.func
def inside_any_obstacle(p, centers: ti.template(), angles: ti.template(), col, n_obs,
                        obs_motion: ti.template(), obs_edges: ti.template(), b,
                        turning: ti.template()):
    """Whether p lies inside a moving obstacle whose reference points are `centers` (B, L, 2)
    and angles angles[b, l, col] (B, L, 2) (`turning`, at compile time: whether any may turn)."""
    bad = False
    for l in range(n_obs):
        if ti.static(not turning):
            q = p - vec2(centers[b, l, 0], centers[b, l, 1])
            lo, hi = box(obs_motion, b, l)
            if in_box(q, lo, hi):
                if inside_obstacle(q, obs_edges, b, l, edge_count(obs_motion, b, l)):
                    bad = True
        elif not rotates(obs_motion, b, l):
            q = p - vec2(centers[b, l, 0], centers[b, l, 1])
            lo, hi = box(obs_motion, b, l)
            if in_box(q, lo, hi):
                if inside_obstacle(q, obs_edges, b, l, edge_count(obs_motion, b, l)):
                    bad = True
        else:
            q = rotated(p - vec2(centers[b, l, 0], centers[b, l, 1]), -angles[b, l, col])
            lo, hi = box(obs_motion, b, l)
            if in_box(q, lo, hi):
                if inside_obstacle(q, obs_edges, b, l, edge_count(obs_motion, b, l)):
                    bad = True
    return bad


@kernel
def obstacle_centers_kernel(
    obs_center0: ti.types.ndarray(ndim=3),  # (B, L, 2)
    obs_motion: ti.types.ndarray(ndim=3),  # (B, L, 14) model.MOTION
    t: float,
    col: int,
    # outputs
    obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) at t
    obs_angle: ti.types.ndarray(ndim=3),  # (B, L, 2): column col, the angles at t
):
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, l in ti.ndrange(obs_center0.shape[0], obs_center0.shape[1]):
        c = obstacle_at(obs_center0, obs_motion, t, b, l)
        for k in ti.static(range(2)):
            obs_center[b, l, k] = c[k]
        obs_angle[b, l, col] = obstacle_angle(obs_motion, t, b, l)


@kernel
def obstacle_queries_kernel(
    points: ti.types.ndarray(ndim=3),  # (B, P, 2)
    centers: ti.types.ndarray(ndim=3),  # (B, L, 2) the obstacles' reference points
    angles: ti.types.ndarray(ndim=3),  # (B, L, 2) their angles (column 0)
    n_obs: int,
    obs_motion: ti.types.ndarray(ndim=3),  # (B, L, 14)
    obs_edges: ti.types.ndarray(ndim=4),  # (B, L, P, 8)
    # outputs
    near: ti.types.ndarray(ndim=4),  # (B, P, L, 2) the nearest point of each obstacle
    inside: ti.types.ndarray(ndim=2),  # (B, P) int32: 1 inside some obstacle
):
    """The point queries of the obstacles, one thread per point (for tests and tools)."""
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, j in ti.ndrange(points.shape[0], points.shape[1]):
        p = vec2(points[b, j, 0], points[b, j, 1])
        for l in range(n_obs):
            c = vec2(centers[b, l, 0], centers[b, l, 1])
            s = c + nearest_on_obstacle(p - c, obs_motion, obs_edges, b, l)
            if rotates(obs_motion, b, l):
                a = angles[b, l, 0]
                s = c + rotated(nearest_on_obstacle(rotated(p - c, -a), obs_motion, obs_edges,
                                                    b, l), a)
            near[b, j, l, 0] = s[0]
            near[b, j, l, 1] = s[1]
        inside[b, j] = ti.select(inside_any_obstacle(p, centers, angles, 0, n_obs, obs_motion,
                                                     obs_edges, b, True), 1, 0)


def obstacle_centers(m, out, t: float, dst, col: int = 0) -> None:
    """Launcher: the obstacles of model ``m`` at t: their reference points into ``dst`` (B, L, 2)
    and their angles into ``out.obs_angle[..., col]``, for snapshots and tests (the step computes
    both at t and t + dt inside humans.human_accel_kernel)."""
    obstacle_centers_kernel(m.obs_center0, m.obs_motion, t, int(col), dst, out.obs_angle)
