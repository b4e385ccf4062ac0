"""Humans: pair social forces, G1, and the total acceleration (eq:human model; SPEC §2).

The all-pairs sum uses the third law: one thread per run visits each pair once and gives the force
to both humans (:func:`pair_sums_run`; measured 2.3x faster than a gather that computes every pair
twice, N = 250, f32, one core). Its inner loop runs over a block of humans held in local vectors, so
that LLVM vectorises it: positions are read from structure-of-arrays copies (human_x, human_y
(B, N_pad)), the exponential is :func:`fields.exp_neg` (straight-line arithmetic; a libm call does
not vectorise) and the r = 0 case is a select, not a branch. The vectorised sums are reassociated
into SIMD lanes, the same way for every thread, run and batch.
"""
import taichi as ti

from .. import runtime as rt
from .launch import kernel
from .fields import FAR, exp_neg, soa_row
from ..model import HUMAN, NAV, PAIR
from .obstacles import g2_from, g2_moving, obstacle_angle, obstacle_at
from .robots import navigation_force_e, robot_arrows
from .walls import edge, nearest_on_segment


vec2 = ti.math.vec2


@ti.func
def social_force(xi, C_r, sigma_r, C_a, sigma_a, one_exp: ti.template()):
    """-∇U(ξ) for U(ξ) = C_r e^{-|ξ|/σ_r} - C_a e^{-|ξ|/σ_a} (eq:human social force); 0 at ξ = 0.

    With σ_a = 2 σ_r (the paper's values) e^{-r/σ_r} = (e^{-r/σ_a})², so one exp per pair serves.
    """
    r2 = xi.dot(xi)
    f = vec2(0.0, 0.0)
    if r2 > 0.0:
        r = ti.sqrt(r2)
        ea = ti.exp(-r / sigma_a)
        er = 0.0
        if ti.static(one_exp):
            er = ea * ea
        else:
            er = ti.exp(-r / sigma_r)
        # -U'(r)/r: U'(r) = -(C_r/σ_r) e^{-r/σ_r} + (C_a/σ_a) e^{-r/σ_a}
        f = ((C_r / sigma_r) * er - (C_a / sigma_a) * ea) / r * xi
    return f


@ti.func
def social_coef(r2, cr, inv_sr, ca, inv_sa, one_exp: ti.template()):
    """c(r²) with -∇U(ξ) = c ξ: c = -U'(r)/r, U'(r) = -(C_r/σ_r) e^{-r/σ_r} + (C_a/σ_a) e^{-r/σ_a}
    (eq:human social force); c = 0 at ξ = 0. The constants come divided on the host
    (model.PAIR: cr = C_r/σ_r, ca = C_a/σ_a, inv_s = 1/σ), so the loop holds one
    division, by r (written in the loop, LLVM's reassociation turned (C/σ) e into (C e)/σ: four
    divisions a pair). One exp when σ_a = 2σ_r (e^{-r/σ_r} = (e^{-r/σ_a})²); exp_neg's error
    bound (4 + 2 r/σ) u, u the unit roundoff, applies to each exponential."""
    # no 0/0 in the lane that the select below discards; for 0 < |ξ| < 1e-15 the force is then
    # |ξ|/1e-15 of its (bounded) value: humans that close are coincident for every purpose here
    r = ti.sqrt(ti.max(r2, 1e-30))
    ea = exp_neg(-r * inv_sa)
    er = 0.0
    if ti.static(one_exp):
        er = ea * ea
    else:
        er = exp_neg(-r * inv_sr)
    c = (cr * er - ca * ea) / r
    return ti.select(r2 > 0.0, c, 0.0)


PAIR_BLOCK = 32  # humans per block of the pair loop (f32: four AVX2 vectors); divides fields.PAD


@ti.func
def pair_sums_run(human_x: ti.template(), human_y: ti.template(), b, N, Np, cr, inv_sr, ca, inv_sa,
                  one_exp: ti.template(), acc_x: ti.template(), acc_y: ti.template()):
    """acc[b N_pad + j] = Σ_k -∇U(x_j - x_k) for the humans j < N of run b (eq:human model), on
    the flat rows of fields.soa_row (x, y and the sums alike). Each pair is computed once and
    given to both humans (∇U is odd: the third law), by the run's own thread.

    The humans go in blocks of PAIR_BLOCK: block J's forces are local vectors, and each earlier
    human i meets the whole block at once (a lane loop that vectorises: the block's
    accumulators are local, the only stores are one per i and block); the pairs inside a block
    are summed as a gather. Lanes at or past N are padding humans at FAR, whose pair terms are
    exact zeros (exp_neg returns 0 that far): no mask (a lane test in the loop cost 5-10%). The
    order of the additions is fixed by the loop structure: results do not depend on threads or
    batch."""
    C = ti.static(PAIR_BLOCK)
    vb = b * Np  # the run's flat rows (fields.soa_row)
    for j in range(Np):
        acc_x[vb + j] = 0.0
        acc_y[vb + j] = 0.0
    for J in range(Np // C):
        j0 = J * C
        xJ = ti.Vector.zero(float, C)
        yJ = ti.Vector.zero(float, C)
        fx = ti.Vector.zero(float, C)
        fy = ti.Vector.zero(float, C)
        for l in range(C):
            xJ[l] = human_x[vb + j0 + l]
            yJ[l] = human_y[vb + j0 + l]
        for i in range(j0):  # humans of the earlier blocks (all i < j0 < N are real)
            xi, yi = human_x[vb + i], human_y[vb + i]
            sx = 0.0
            sy = 0.0
            for l in range(C):
                dx = xJ[l] - xi
                dy = yJ[l] - yi
                c = social_coef(dx * dx + dy * dy, cr, inv_sr, ca, inv_sa, one_exp)
                fx[l] += c * dx
                fy[l] += c * dy
                sx += c * dx
                sy += c * dy
            acc_x[vb + i] -= sx
            acc_y[vb + i] -= sy
        for ii in range(ti.min(C, N - j0)):  # the block's own pairs, from both sides
            xi, yi = xJ[ii], yJ[ii]
            for l in range(C):
                dx = xJ[l] - xi
                dy = yJ[l] - yi
                c = social_coef(dx * dx + dy * dy, cr, inv_sr, ca, inv_sa, one_exp)
                fx[l] += c * dx
                fy[l] += c * dy
        for l in range(C):
            acc_x[vb + j0 + l] += fx[l]
            acc_y[vb + j0 + l] += fy[l]


@ti.func
def pair_terms_run(human_pos: ti.template(), pair_par: ti.template(), b, Np, one_exp: ti.template(),
                   human_x: ti.template(), human_y: ti.template(), pair_x: ti.template(),
                   pair_y: ti.template()):
    """Run b's structure-of-arrays copy (fields.soa_row), then its pair sums (pair_sums_run) with
    its own coefficients pair_par[b] (model.PAIR)."""
    soa_row(human_pos, human_x, human_y, FAR, b, Np)
    pair_sums_run(human_x, human_y, b, human_pos.shape[1], Np, pair_par[b, PAIR.cr], pair_par[b, PAIR.inv_sr],
                  pair_par[b, PAIR.ca], pair_par[b, PAIR.inv_sa], one_exp, pair_x, pair_y)


@ti.func
def g1_force(t, amplitude, omega):
    """G1(x,t) = -a sin(ω t) [1, 1] (Simulation study, No obstacle)."""
    g = -amplitude * ti.sin(omega * t)
    return vec2(g, g)


_nd = ti.types.ndarray
#: human_accel_kernel's arrays, one pack per part (kernels/launch.py fills each pack's slots once)
ACCEL_MODEL = ti.types.argpack(
    obs_center0=_nd(ndim=3),  # (B, L, 2) the moving obstacles' path centres
    obs_motion=_nd(ndim=3),  # (B, L, 14) their motion laws (model.MOTION)
    obs_edges=_nd(ndim=4),  # (B, L, P, 8) their edges (kernels/obstacles.py)
    pair_par=_nd(ndim=2),  # (B, 4) each run's pair coefficients (model.PAIR)
    human_par=_nd(ndim=2),  # (B, 6) each run's γ and G1, G2 values (model.HUMAN)
    nav_par=_nd(ndim=2),  # (B, 3) each run's K̄ amplitude, width, radius
    walls=_nd(ndim=2))  # (E, 8) the walkable area's edges (kernels/walls.py)
ACCEL_STATE = ti.types.argpack(
    human_pos=_nd(ndim=3), human_vel=_nd(ndim=3),  # (B, N, 2)
    robot_pos=_nd(ndim=3),  # (B, n, 2)
    robot_theta=_nd(ndim=2))  # (B, n)
ACCEL_SCRATCH = ti.types.argpack(
    human_x=_nd(ndim=1), human_y=_nd(ndim=1),  # (B·N_pad,) coordinates (fields.soa_row)
    pair_x=_nd(ndim=1), pair_y=_nd(ndim=1),  # (B·N_pad,) Σ_k -∇U
    robot_e=_nd(ndim=3))  # (B, n, 2) arrows [cos θ, sin θ]
ACCEL_OUTPUTS = ti.types.argpack(
    obs_center=_nd(ndim=3), obs_next=_nd(ndim=3),  # (B, L, 2) the obstacles at t and t + dt
    obs_angle=_nd(ndim=3),  # (B, L, 2) their angles at t and at t + dt
    human_acc=_nd(ndim=3))  # (B, N, 2)


def _make_accel_kernel(one_exp: bool, turning: bool):
    @kernel
    def human_accel_kernel(
        m: ACCEL_MODEL, st: ACCEL_STATE,
        n_obs: int,  # moving obstacles whose G2 acts here (0 under contact = "stable")
        t: float,
        dt: float,
        g2_first: int,  # G2 acts from edges [g2_first, E): the static obstacles' sides
        nav_on: int,
        # outputs
        sc: ACCEL_SCRATCH, out: ACCEL_OUTPUTS,
    ):
        B, N = st.human_pos.shape[0], st.human_pos.shape[1]
        Np = sc.human_x.shape[0] // B
        E = m.walls.shape[0]
        ti.loop_config(serialize=rt.SERIAL_SMALL)
        for b, l in ti.ndrange(B, m.obs_center0.shape[1]):
            c = obstacle_at(m.obs_center0, m.obs_motion, t, b, l)
            d = obstacle_at(m.obs_center0, m.obs_motion, t + dt, b, l)
            for k in ti.static(range(2)):
                out.obs_center[b, l, k] = c[k]
                out.obs_next[b, l, k] = d[k]
            out.obs_angle[b, l, 0] = obstacle_angle(m.obs_motion, t, b, l)
            out.obs_angle[b, l, 1] = obstacle_angle(m.obs_motion, t + dt, b, l)
        ti.loop_config(serialize=rt.SERIAL_SMALL)
        for b, i in ti.ndrange(B, st.robot_theta.shape[1]):
            robot_arrows(st.robot_theta, sc.robot_e, b, i)
        inv_n = 1.0 / N
        # one thread per run: the pair loop (third law, serial within the run), then each
        # human's total
        ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
        for b in range(B):
            pair_terms_run(st.human_pos, m.pair_par, b, Np, one_exp, sc.human_x, sc.human_y,
                           sc.pair_x, sc.pair_y)
            for j in range(N):
                x = vec2(st.human_pos[b, j, 0], st.human_pos[b, j, 1])
                # eq:human model
                a = (inv_n * vec2(sc.pair_x[b * Np + j], sc.pair_y[b * Np + j])
                     + g1_force(t, m.human_par[b, HUMAN.g1_amplitude],
                                m.human_par[b, HUMAN.g1_omega]))
                g2_s, g2_r = m.human_par[b, HUMAN.g2_strength], m.human_par[b, HUMAN.g2_range]
                g2_f = m.human_par[b, HUMAN.g2_floor]
                a += g2_moving(x, out.obs_center, out.obs_angle, m.obs_motion, m.obs_edges, n_obs,
                               g2_s, g2_r, g2_f, b, turning)
                # [S-7] the static obstacles, each seen at its nearest point (the nearest over
                # its ring's edges, which are consecutive rows of the table). An edge whose line
                # lies beyond G2's range cannot hold a nearest point within it: skipped, with
                # no division (most humans are far from every pillar)
                ring = -1.0
                near = x
                d2 = 0.0
                for e in range(g2_first, E):
                    if m.walls[e, 4] != ring:
                        if ring >= 0.0:
                            a += g2_from(x, near, g2_s, g2_r, g2_f)
                        ring = m.walls[e, 4]
                        near = x  # no edge in range: no force (p - s = 0)
                        d2 = 1e30
                    if ti.abs(m.walls[e, 5] * x[0] + m.walls[e, 6] * x[1]
                              - m.walls[e, 7]) <= g2_r:
                        w0, w1 = edge(m.walls, e)
                        q = nearest_on_segment(x, w0, w1)
                        if (x - q).dot(x - q) < d2:
                            d2 = (x - q).dot(x - q)
                            near = q
                if ring >= 0.0:
                    a += g2_from(x, near, g2_s, g2_r, g2_f)
                if nav_on != 0:
                    a += navigation_force_e(x, st.robot_pos, sc.robot_e, b, st.robot_pos.shape[1],
                                            m.nav_par[b, NAV.amplitude], m.nav_par[b, NAV.width],
                                            m.nav_par[b, NAV.radius])
                # [S-4] not in the paper: friction γ
                a -= m.human_par[b, HUMAN.friction] * vec2(st.human_vel[b, j, 0],
                                                           st.human_vel[b, j, 1])
                out.human_acc[b, j, 0] = a[0]
                out.human_acc[b, j, 1] = a[1]

    @kernel
    def pair_accel_fast_kernel(
        human_pos: ti.types.ndarray(ndim=3),  # (B, N, 2)
        pair_par: ti.types.ndarray(ndim=2),  # (B, 4) model.PAIR
        # outputs
        human_x: ti.types.ndarray(ndim=1),  # (B·N_pad,) scratch
        human_y: ti.types.ndarray(ndim=1),  # (B·N_pad,) scratch
        pair_x: ti.types.ndarray(ndim=1),  # (B·N_pad,) scratch
        pair_y: ti.types.ndarray(ndim=1),  # (B·N_pad,) scratch
        out: ti.types.ndarray(ndim=3),  # (B, N, 2) -(1/N) Σ_k ∇U(x_j - x_k)
    ):
        B, N = human_pos.shape[0], human_pos.shape[1]
        Np = human_x.shape[0] // B
        ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
        for b in range(B):
            pair_terms_run(human_pos, pair_par, b, Np, one_exp, human_x, human_y, pair_x, pair_y)
            for j in range(N):
                out[b, j, 0] = pair_x[b * Np + j] / N
                out[b, j, 1] = pair_y[b * Np + j] / N

    return human_accel_kernel, pair_accel_fast_kernel


#: by (one_exponential, turning): a batch whose obstacles may turn runs the second
_accel_kernels = {(e, t): _make_accel_kernel(e, t) for e in (False, True) for t in (False, True)}


def human_accel(bt, m, st, sc, out, t: float, nav_on: bool) -> None:
    """Launcher: ``out.human_acc`` (B, N, 2) at time t, without G2 under contact = "stable"; and,
    in the same launch, the moving obstacles at t and t + dt into ``out.obs_center`` and
    ``out.obs_next``. ``bt``: the batch (model.Batch); ``m``, ``st``, ``sc``, ``out``: its model,
    state, scratch and outputs parts."""
    # contact = "stable" integrates G2 in the move (kernels/integrate.py)
    n_g2 = 0 if bt.stable else bt.n_obstacles
    _accel_kernels[bt.one_exp, bt.turning][0](m, st, n_g2, t, bt.dt, bt.g2_first, int(nav_on),
                                              sc, out)


def pair_accel(bt, m, st, sc, dst) -> None:
    """Launcher: the pair term alone, -(1/N) Σ_k ∇U(x_j - x_k), into ``dst`` (B, N, 2), by the
    same blocked loop as :func:`human_accel` (for tests and benchmarks)."""
    _accel_kernels[bt.one_exp, False][1](
        st.human_pos, m.pair_par, sc.human_x, sc.human_y, sc.pair_x, sc.pair_y, dst)


@kernel
def pair_accel_kernel(
    human_pos: ti.types.ndarray(ndim=3),  # (B, N, 2)
    C_r: float, sigma_r: float, C_a: float, sigma_a: float,
    # outputs
    out: ti.types.ndarray(ndim=3),  # (B, N, 2)
):
    """The pair term alone, -(1/N) Σ_k ∇U(x_j - x_k), two libm exps per pair, not vectorised: the
    plain reading of the equation, kept as the Taichi-side reference of :func:`pair_accel`."""
    N = human_pos.shape[1]
    ti.loop_config(serialize=rt.SERIAL)
    for b, j in ti.ndrange(human_pos.shape[0], N):
        x = vec2(human_pos[b, j, 0], human_pos[b, j, 1])
        pair = vec2(0.0, 0.0)
        for k in range(N):
            pair += social_force(x - vec2(human_pos[b, k, 0], human_pos[b, k, 1]),
                                 C_r, sigma_r, C_a, sigma_a, False)
        out[b, j, 0] = pair[0] / N
        out[b, j, 1] = pair[1] / N
