"""Plain NumPy reference of the herding controllers "herd" and "paper-herd" (not in the paper;
docs/model.md, "Herding"; the Taichi side is kernels/herd.py and controllers/herd.py). Reads the
scenario's ``[herd]`` table (controllers/herd.py HerdParams) by name, ``scenario.herd``.
"""
from __future__ import annotations

import math

import numpy as np

from ..geometry import layout
from ..params import Scenario
from .control import RefController, RefPaper, reference, wrap_angle
from .model import kbar
from .walls import route_target


def herd_command(human_pos, human_vel, robot_pos, robot_theta, t: float, scenario: Scenario,
                 set_arrows: bool = True) -> dict:
    """The herding position law and arrows (not in the paper; docs/model.md, "Herding").

    Inputs at time t: human_pos, human_vel (N, 2), robot_pos (n, 2), robot_theta (n,).
    Returns cmd (n, 2) the spring force u_i, cover (n,) the coverage weight, mode (n,) int
    (0 spread, 1 collect, 2 drive, 3 hold), target (n, 2), theta (n,) the arrows (robot_theta
    unchanged without set_arrows), reached (N,) bool: within K_radius of some robot.
    """
    x = np.asarray(human_pos)
    ft = x.dtype
    v = np.asarray(human_vel, ft)
    r = np.asarray(robot_pos, ft)
    th = np.array(robot_theta, dtype=ft)
    h, rp = scenario.herd, scenario.robot
    lay = layout(scenario)
    mus = lay.safe.astype(ft)
    n = len(r)

    def toward(p):  # (P, 2) -> the route's waypoint w, the path's length, its safe location μ
        return route_target(p, mus, lay.route, lay.routes)

    diff = x[:, None, :] - r[None, :, :]  # (N, n, 2)
    d2 = np.sum(diff * diff, axis=-1)
    k = min(n, int(math.ceil(h.herders * n - 1e-9)))  # robots 0 .. k-1 herd, the others hold
    w = kbar(diff, rp)  # (N, n): the humans each robot's arrow reaches
    W = w.sum(axis=0)
    ubar = np.where(W[:, None] > 0, (w.T @ v) / np.where(W > 0, W, 1)[:, None], 0).astype(ft)
    _, dmu, _ = toward(x)
    if k > 0:
        owner = np.argmin(d2[:, :k], axis=1)  # the nearest herder (its Voronoi cell); ties: first
        own_d2 = d2[np.arange(len(x)), owner]
        stray = (dmu > h.done_fraction * scenario.evac_radius) & (own_d2 < h.sensing_radius ** 2)
    else:
        owner = np.full(len(x), -1)
        stray = np.zeros(len(x), bool)

    cmd = np.zeros((n, 2), ft)
    cover = np.ones(n, ft)
    mode = np.zeros(n, np.int32)
    target = r.copy()
    if t >= h.spread_time:
        cover[:] = h.coverage
        for i in range(n):
            members = np.nonzero(stray & (owner == i))[0]
            if len(members) < max(h.min_group * scenario.humans, 1.0):
                mode[i] = 3  # hold: the rim of the nearest safe disc, on the robot's side
                _, _, mu = toward(r[i:i + 1])
                d = np.sqrt(np.sum((r[i:i + 1] - mu) ** 2, axis=-1))
                radius = h.hold_fraction * scenario.evac_radius
                away = (r[i] - mu[0]) / d[0] if d[0] > 0 else np.array([1.0, 0.0], ft)
                target[i] = mu[0] + radius * away
            else:
                g = x[members]
                c = g.mean(axis=0)
                rms = np.sqrt(max(np.mean(np.sum(g * g, axis=-1)) - c @ c, 0.0))
                if rms < h.compact_radius:  # drive: behind the centre, beyond the group
                    mode[i], p, dist = 2, c, h.delta + 2 * rms
                else:  # collect: behind the member farthest from its safe location
                    mode[i], p, dist = 1, g[np.argmax(dmu[members])], h.delta
                w, _, _ = toward(p[None])
                dw = np.sqrt(np.sum((p - w[0]) ** 2))
                target[i] = p + dist * (p - w[0]) / dw if dw > 0 else p
            u = h.gain * (target[i] - r[i])
            cap = rp.nu * h.max_speed
            nu_ = np.sqrt(u @ u)
            cmd[i] = u * (cap / nu_) if nu_ > cap else u
    if set_arrows:
        w, d, _ = toward(r)
        dw = np.sqrt(np.sum((w - r) ** 2, axis=-1)) if lay.routes else d
        v_guide = h.guide_speed + h.guide_friction * scenario.human.friction
        scale = np.where(dw > 0, v_guide * np.minimum(1.0, d / scenario.evac_radius)
                         / np.where(dw > 0, dw, 1), 0)
        gvec = scale[:, None] * (w - r) - ubar  # guiding velocity minus what the humans do
        turn = np.sum(gvec * gvec, axis=-1) > 0
        th = np.where(turn, wrap_angle(np.arctan2(gvec[:, 1], gvec[:, 0])), th).astype(ft)
    return dict(cmd=cmd, cover=cover, mode=mode, target=target, theta=th,
                reached=d2.min(axis=1) < rp.K_radius ** 2)


@reference("herd")
class RefHerd(RefController):
    """The herd: its arrows and its position command."""

    def update(self, obs):
        out = super().update(obs)
        h = herd_command(obs["human_pos"], obs["human_vel"], obs["robot_pos"], obs["robot_theta"],
                         obs["t"], self.scenario, set_arrows=True)
        out.update(theta=h["theta"], cmd=h["cmd"], cover=h["cover"])
        return out


@reference("paper-herd")
class RefPaperHerd(RefPaper):
    """The paper's arrows on robots that move by the herding law."""

    def update(self, obs):
        out = super().update(obs)
        h = herd_command(obs["human_pos"], obs["human_vel"], obs["robot_pos"], obs["robot_theta"],
                         obs["t"], self.scenario, set_arrows=False)
        out.update(cmd=h["cmd"], cover=h["cover"])
        return out
