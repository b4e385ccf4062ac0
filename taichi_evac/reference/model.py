"""Plain NumPy reference of the microscopic model: humans, obstacles, robots (SPEC §2-§6).

One run at a time, no batch axis. Shapes: N humans, n robots, L obstacles, P query points.
Every function computes in the floating dtype of its array inputs (float64 or float32); scalar
parameters are Python floats, which NumPy treats as "weak" and so never promote float32.

This is a literal reading of SPEC.md and the paper (Zheng et al., arXiv 2302.14752), written
independently of the Taichi kernels so the two can be compared.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model import MOTION
from ..params import HumanParams, ObstacleParams, RobotParams


# ----------------------------------------------------------------------------- humans
def grad_U(xi: np.ndarray, hp: HumanParams) -> np.ndarray:
    """∇U(ξ) for ξ (..., 2), U(ξ) = C_r e^{-|ξ|/σ_r} - C_a e^{-|ξ|/σ_a}  (eq:human social force).

    ∇U(ξ) = U'(|ξ|) ξ/|ξ| with U'(r) = -(C_r/σ_r) e^{-r/σ_r} + (C_a/σ_a) e^{-r/σ_a}; ∇U(0) = 0
    (U is not differentiable at 0; a coincident pair exerts no force) [S-17].
    """
    xi = np.asarray(xi)
    r = np.sqrt(np.sum(xi * xi, axis=-1))
    dU = (-(hp.C_r / hp.sigma_r) * np.exp(-r / hp.sigma_r)
          + (hp.C_a / hp.sigma_a) * np.exp(-r / hp.sigma_a))  # eq:human social force, U'(r)
    pos = r > 0
    coef = np.where(pos, dU / np.where(pos, r, 1), 0).astype(xi.dtype, copy=False)
    return coef[..., None] * xi


def pair_accel(human_pos: np.ndarray, hp: HumanParams) -> np.ndarray:
    """-(1/N) Σ_{k≠j} ∇U(x_j - x_k), all pairs (eq:human model, SPEC §2).  (N, 2) -> (N, 2)."""
    x = np.asarray(human_pos)
    N = x.shape[0]
    if N == 0:
        return np.zeros_like(x)
    diff = x[:, None, :] - x[None, :, :]  # (N, N, 2) ξ = x_j - x_k; diagonal 0 -> ∇U(0) = 0
    return -(1.0 / N) * grad_U(diff, hp).sum(axis=1)  # eq:human model


def g1(t: float, hp: HumanParams, dtype=np.float64) -> np.ndarray:
    """G1(x, t) = -a sin(ω t) [1, 1], spatially uniform (SPEC §2; the paper's G_1).  -> (2,)."""
    v = -hp.g1_amplitude * math.sin(hp.g1_omega * float(t))
    return np.array([v, v], dtype=dtype)


# ----------------------------------------------------------------------------- obstacles
@dataclass(frozen=True)
class Obstacles:
    """A run's moving obstacles at one time: L polygons, obstacle l the edges edges[l, :K_l]
    (x0, y0, x1, y1, 0, nx, ny, c about its reference point, n outward, at angle 0;
    state.edge_table) at pose (centers[l], angles[l]): a point x lies at
    q = R(-angles[l]) (x - centers[l]) in its frame. `turning` marks those that turn (their move
    check follows the relative path, reference.walls.stop_at_obstacles), `radius` their largest
    distance from the reference point. Queries compute in the dtype of their points."""

    centers: np.ndarray  # (L, 2) reference points
    edges: np.ndarray  # (L, P, 8)
    counts: np.ndarray  # (L,) edges used
    angles: np.ndarray | None = None  # (L,) angles; None: 0
    turning: np.ndarray | None = None  # (L,) bool; None: none turns
    radius: np.ndarray | None = None  # (L,) for the turning ones

    @classmethod
    def at(cls, center0, motion, edges, t: float, count: int) -> "Obstacles":
        """The first `count` obstacles of a state's tables at time t: c(t) = c0 + u sin(ω t + φ)
        + w cos(ω t + φ) (SPEC §3; the paper's squares: u = ±A e_axis, w = 0, φ = 0) and
        θ(t) = spin (ω t + φ) + swing sin(ω t + φ) (0 for the translations), in the dtype of
        center0."""
        c0 = np.asarray(center0)[:count]
        m = np.asarray(motion, c0.dtype)[:count]
        ft = c0.dtype.type
        th = m[:, MOTION.omega] * ft(t) + m[:, MOTION.phase]
        c = c0 + np.sin(th)[:, None] * m[:, 0:2] + np.cos(th)[:, None] * m[:, 2:4]
        turning = (m[:, MOTION.spin] != 0) | (m[:, MOTION.swing] != 0)
        a = np.where(turning, m[:, MOTION.spin] * th + m[:, MOTION.swing] * np.sin(th), 0)
        return cls(c, np.asarray(edges, c0.dtype)[:count], m[:, MOTION.edges].astype(int),
                   a.astype(c0.dtype), turning, m[:, MOTION.radius])

    def angle(self, l: int, dtype):
        """Obstacle l's angle in `dtype` (0 when none are given)."""
        return dtype(0) if self.angles is None else np.asarray(self.angles, dtype)[l]

    def turns(self, l: int) -> bool:
        return self.turning is not None and bool(self.turning[l])

    def frame(self, l: int, points: np.ndarray) -> np.ndarray:
        """Points (P, 2) in obstacle l's frame: R(-θ) (x - c); x - c when it does not turn."""
        p = np.asarray(points)
        q = p - np.asarray(self.centers[l], p.dtype)
        return rotate(q, -self.angle(l, p.dtype.type)) if self.turns(l) else q

    def world(self, l: int, v: np.ndarray) -> np.ndarray:
        """Vectors (..., 2) of obstacle l's frame in the plan's: R(θ) v."""
        v = np.asarray(v)
        return rotate(v, self.angle(l, v.dtype.type)) if self.turns(l) else v

    @classmethod
    def polygons(cls, centers, shapes) -> "Obstacles":
        """Obstacles of the given shapes ((K, 2) each, counter-clockwise, about their reference
        points) at `centers` (L, 2)."""
        from ..state import edge_table

        c = np.asarray(centers, float).reshape(-1, 2)
        P = max([1] + [len(v) for v in shapes])
        edges = np.zeros((len(c), P, 8))
        for l, v in enumerate(shapes):
            edges[l, :len(v)] = edge_table(v)
        return cls(c, edges, np.array([len(v) for v in shapes], int))

    @classmethod
    def squares(cls, centers, side: float) -> "Obstacles":
        """Squares of side `side` at `centers` (L, 2)."""
        from ..geometry import square_shape

        c = np.asarray(centers, float).reshape(-1, 2)
        return cls.polygons(c, [square_shape(side)] * len(c))

    def __len__(self) -> int:
        return len(self.centers)

    def local(self, l: int, dtype) -> np.ndarray:
        """Obstacle l's edge table (K, 8) in `dtype`."""
        return np.asarray(self.edges[l, :self.counts[l]], dtype)

    def nearest(self, points: np.ndarray) -> np.ndarray:
        """(P, L, 2) the point of each solid polygon nearest to each point [S-6] (a point inside
        is its own nearest point)."""
        from .walls import inside_walkable, nearest_on_segments

        p = np.asarray(points)
        out = np.empty((len(p), len(self), 2), p.dtype)
        for l in range(len(self)):
            c = np.asarray(self.centers[l], p.dtype)
            q = self.frame(l, p)
            e = self.local(l, p.dtype)
            near = nearest_on_segments(q, e)  # (P, K, 2)
            d2 = np.sum((q[:, None, :] - near) ** 2, axis=-1)
            s = near[np.arange(len(p)), np.argmin(d2, axis=1)]
            s = np.where(inside_walkable(q, e)[:, None], q, s)
            out[:, l] = c + self.world(l, s)
        return out

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(P,) whether each point lies inside some obstacle (crossing number)."""
        from .walls import inside_walkable

        p = np.asarray(points)
        out = np.zeros(len(p), bool)
        for l in range(len(self)):
            out |= inside_walkable(self.frame(l, p), self.local(l, p.dtype))
        return out


def rotate(v: np.ndarray, a) -> np.ndarray:
    """R(a) v for vectors v (..., 2), in v's dtype."""
    v = np.asarray(v)
    ca, sa = np.cos(a), np.sin(a)
    return np.stack([ca * v[..., 0] - sa * v[..., 1], sa * v[..., 0] + ca * v[..., 1]], axis=-1)


def g2(human_pos: np.ndarray, obstacles: Obstacles, op: ObstacleParams) -> np.ndarray:
    """G2(x_j) = Σ_l k (x_j - s_l)/d³ over the moving obstacles with d = |x_j - s_l| <= range,
    d floored at `g2_floor` [S-7] (the paper's G_2 = -∇ Σ k/|x_j - s_l|).  (N, 2) -> (N, 2)."""
    x = np.asarray(human_pos)
    if len(obstacles) == 0:
        return np.zeros_like(x)
    s = obstacles.nearest(x)  # [S-6]
    xi = x[:, None, :] - s  # (N, L, 2)
    d = np.sqrt(np.sum(xi * xi, axis=-1))
    df = np.maximum(d, op.g2_floor)  # [S-7] floor
    coef = np.where(d <= op.g2_range, op.g2_strength / df ** 3, 0).astype(x.dtype, copy=False)
    return np.sum(coef[..., None] * xi, axis=1)  # [S-7]


# ----------------------------------------------------------------------------- robots
def kbar(xi: np.ndarray, rp: RobotParams) -> np.ndarray:
    """K̄(ξ) = a exp(-|ξ|²/w) for |ξ| < radius, else 0 (eq:human-robot force, SPEC §6).
    (..., 2) -> (...)."""
    xi = np.asarray(xi)
    r2 = np.sum(xi * xi, axis=-1)
    val = rp.K_amplitude * np.exp(-r2 / rp.K_width)
    return np.where(r2 < rp.K_radius ** 2, val, 0).astype(xi.dtype, copy=False)


def kbar_grad(xi: np.ndarray, rp: RobotParams) -> np.ndarray:
    """∇K̄(ξ) = -(2ξ/w) K̄(ξ) inside the support, 0 outside (the jump is ignored, SPEC §6)."""
    xi = np.asarray(xi)
    return (-2.0 / rp.K_width) * kbar(xi, rp)[..., None] * xi


def navigation_force(points: np.ndarray, robot_pos: np.ndarray, robot_theta: np.ndarray,
                     rp: RobotParams) -> np.ndarray:
    """F(x) = Σ_i K̄(x - r_i) [cos θ_i, sin θ_i] (eq:navigation force, eq:human-robot force).
    (P, 2), (n, 2), (n,) -> (P, 2)."""
    p = np.asarray(points)
    r = np.asarray(robot_pos, dtype=p.dtype)
    th = np.asarray(robot_theta, dtype=p.dtype)
    K = kbar(p[:, None, :] - r[None, :, :], rp)  # (P, n)
    e = np.stack([np.cos(th), np.sin(th)], axis=-1)  # (n, 2)
    return K @ e  # eq:navigation force


def robot_accel(robot_pos: np.ndarray, robot_vel: np.ndarray, obstacles: Obstacles | None,
                rp: RobotParams, cmd=None, cover=None, walls=None) -> np.ndarray:
    """τ_i = (f_i - ν ṙ_i)/m_i (eq:position controller), with
    f_i = k_r Σ_{k≠i} (r_i - r_k)/|r_i - r_k|³ + k_o Σ_l (r_i - s_l)/|r_i - s_l|³, the obstacles
    being every moving obstacle (nearest point [S-6]) and every edge of the walkable area
    (walls (E, 5), geometry.Layout.walls; the unit square's four walls by default), each at its
    nearest point; every distance, robot-robot too, floored at `distance_floor` [S-12].
    (n,2),(n,2) -> (n,2).
    A controller's position law (not in the paper) adds cmd (n, 2) and weighs f by cover (n,):
    τ_i = (c_i f_i + u_i - ν ṙ_i)/m."""
    r = np.asarray(robot_pos)
    v = np.asarray(robot_vel, dtype=r.dtype)
    fl = rp.distance_floor

    def repel(xi):  # xi (..., 2) -> xi / max(|xi|, floor)³  [S-12]
        d = np.maximum(np.sqrt(np.sum(xi * xi, axis=-1)), fl)
        return xi / (d ** 3)[..., None]

    # robot-robot: the diagonal is ξ = 0, so it contributes 0 even with the floor
    f = rp.k_r * repel(r[:, None, :] - r[None, :, :]).sum(axis=1)  # eq:position controller
    from .walls import nearest_on_segments

    if walls is None:  # the unit square's four walls
        walls = np.array([[0, 0, 1, 0, 0], [1, 0, 1, 1, 0], [1, 1, 0, 1, 0], [0, 1, 0, 0, 0]], float)
    s = nearest_on_segments(r, walls)  # [S-12]
    if obstacles is not None and len(obstacles):
        s = np.concatenate([obstacles.nearest(r), s], axis=1)  # [S-6], [S-12]
    f = f + rp.k_o * repel(r[:, None, :] - s).sum(axis=1)  # eq:position controller
    if cover is not None:
        f = np.asarray(cover, r.dtype)[:, None] * f
    if cmd is not None:
        f = f + np.asarray(cmd, r.dtype)
    return (f - rp.nu * v) / rp.mass  # eq:position controller, τ = (f - ν ṙ)/m  [S-10]
