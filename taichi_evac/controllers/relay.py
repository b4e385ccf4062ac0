"""The relay controller (not in the paper): robots take roles on a plan's route graph, sweepers
that go through the rooms still holding people and herd them out, signposts at the doors on the
rooms' routes to the exits, keepers at the exits' rims, and change roles as rooms empty.

A plugin in three files (docs/architecture.md): this one holds the parameter table
(:class:`RelayParams`, the TOML table ``[relay]``, ``scenario.relay``), its kernel row
(:data:`RELAY`), the array part (:class:`RelayArrays`, ``ws.relay``) and the controller;
``kernels/relay.py`` the per-robot motion and arrows and their launcher; ``reference/relay.py``
the host side both use (the plan's rooms, posts and cell tables, the role assignment) and the
NumPy reference of the per-robot law.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kernels import relay as krelay
from ..model import Arrays
from ..plugins import param, param_table
from ..reference import relay as rrelay
from .base import Controller, register


@param_table("relay", title="relay", columns={
    "evac_radius": lambda s: s.evac_radius,
    "nu": lambda s: s.robot.nu,
})
@dataclass(frozen=True, kw_only=True)
class RelayParams:
    """The relay (not in the paper; reference/relay.py says how roles are given, kernels/relay.py
    how each robot moves). Lengths in units of the domain's side, times in the paper's seconds.
    Every value may differ between the runs of one batch. Each has its ``taichi-evac run``
    option ``--relay-<name>`` (the herd's table holds the same names)."""

    # ξ: a robot senses the humans within this distance (the room counts, its group)
    sensing_radius: float = param(0.4, gt=0, option="--relay-sensing-radius")
    # roles are given anew every this many control steps
    every: int = param(5, min=1, option="--relay-every")
    # δ: distance behind the target human (collect) or the group (drive)
    delta: float = param(0.03, min=0, option="--relay-delta")
    # rms radius below which a group is driven, not collected
    compact_radius: float = param(0.05, min=0, option="--relay-compact-radius")
    # humans within this · evac_radius of a safe location (by the route) are done
    done_fraction: float = param(0.8, gt=0, column="done_radius",
                                 row=lambda s, v: v * s.evac_radius,
                                 option="--relay-done-fraction")
    # k_p of the spring to the herding point or post (force per unit distance)
    gain: float = param(1.0, min=0, option="--relay-gain")
    # the command is capped at ν · max_speed
    max_speed: float = param(0.4, gt=0, option="--relay-max-speed")
    # weight of the coverage repulsion (1 = the paper's) but between waypoints (0 there)
    coverage: float = param(0.05, min=0, option="--relay-coverage")
    # speed toward the safe location that the arrows ask for ...
    guide_speed: float = param(0.009, min=0,
                               row=lambda s, v: v + s.relay.guide_friction * s.human.friction,
                               option="--relay-guide-speed")
    # ... plus this times the human friction γ (as the herd's, controllers/herd.py)
    guide_friction: float = param(0.18, min=0, row=None, option="--relay-guide-friction")
    # a keeper holds this · evac_radius from its safe location
    hold_fraction: float = param(0.65, gt=0, column="hold_radius",
                                 row=lambda s, v: v * s.evac_radius,
                                 option="--relay-hold-fraction")
    # a waypoint within this distance is passed
    reach: float = param(0.02, gt=0, option="--relay-reach")
    # a room holding fewer (not done) humans than this is empty
    min_people: float = param(1.0, min=0, option="--relay-min-people")
    # the assignment's cost of leaving one's task, in path length
    switch_cost: float = param(0.1, min=0, option="--relay-switch-cost")
    # whether doors on the occupied rooms' routes get signposts (1) or not (0)
    signposts: int = param(1, min=0, max=1, option="--relay-signposts")
    # keepers per safe location that the occupied rooms' routes lead to
    # (3: measured at N = 250, γ = 0.5 on the building, 4 seeds: 83% at n = 12 against 75% with
    # 1; n = 4 unchanged, its robots all sweep)
    keepers: int = param(3, min=0, option="--relay-keepers")


#: the relay's kernel row, its columns named (kernels/relay.py and reference/relay.py read them)
RELAY = RelayParams.ROWS


@dataclass
class RelayArrays(Arrays):
    """The relay's own arrays (``ws.relay``). The host writes the roles, rooms and paths at each
    assignment (reference/relay.py); the kernel advances the waypoints and writes the mode and
    target."""

    relay_par: object  # the parameter row, per run (RELAY)
    relay_acc: object  # the sweepers' group sums and the arrows' ū, scratch
    cell_room: object  # each grid cell's room (reference/relay.py RelayPlan.cell_room)
    robot_role: object  # SWEEP, SIGNPOST, KEEP
    robot_room: object  # a sweeper's room (-1 for the other roles)
    robot_path: object  # the geodesic path to the task's post, W waypoints
    robot_path_len: object  # how many of the W are used
    robot_wp: object  # the waypoint the robot heads for
    robot_mode: object  # TRAVEL, POST, COLLECT, DRIVE, HOLD
    robot_target: object  # where the command pulls

    SHAPES = {"relay_par": f"B, {len(RELAY)}", "relay_acc": f"B, n, {krelay.N_ACC}",
              "cell_room": "G, G", "robot_role": "B, n", "robot_room": "B, n",
              "robot_path": f"B, n, {krelay.W}, 2", "robot_path_len": "B, n", "robot_wp": "B, n",
              "robot_mode": "B, n", "robot_target": "B, n, 2"}
    INT = ("cell_room", "robot_role", "robot_room", "robot_path_len", "robot_wp", "robot_mode")
    ROWS = (RELAY,)


@register("relay", params=(RelayParams,), parts={"relay": RelayArrays}, order=45)
class Relay(Controller):
    """Roles by an optimal assignment on the host every ``every`` steps; the motion, the herding
    of each sweeper's group and the arrows in the kernel."""

    def setup(self, sim):
        ws = sim.ws
        self.plan = rrelay.relay_plan(ws.info.layout)
        ws.upload(ws.relay.cell_room, self.plan.cell_room)

    def reset(self, sim):
        ws = sim.ws
        rows = ws.download(ws.relay.relay_par).astype(np.float64)
        self.pars = [rrelay.host_params(rows[b], RELAY) for b in range(ws.info.dims.B)]
        self.memory = [rrelay.RoomMemory(self.plan) for _ in self.pars]
        self.tasks = [None] * len(self.pars)
        self.arrays = {k: ws.download(getattr(ws.relay, k))
                       for k in ("robot_role", "robot_room", "robot_path", "robot_path_len")}

    def update(self, sim, first):
        ws = sim.ws
        due = [b for b, p in enumerate(self.pars) if sim.iteration % p["every"] == 0]
        if due:
            x = ws.download(ws.state.human_pos).astype(np.float64)
            r = ws.download(ws.state.robot_pos).astype(np.float64)
            wp = ws.download(ws.relay.robot_wp)
            a = self.arrays
            for b in due:
                out = rrelay.assign(self.plan, self.memory[b], self.tasks[b], x[b], r[b],
                                    self.pars[b])
                self.tasks[b] = out["tasks"]
                a["robot_role"][b] = out["role"]
                a["robot_room"][b] = out["room"]
                a["robot_path"][b] = out["path"]
                a["robot_path_len"][b] = out["path_len"]
                wp[b] = 0
            for k, v in a.items():
                ws.upload(getattr(ws.relay, k), v)
            ws.upload(ws.relay.robot_wp, wp)
        krelay.relay(RELAY, ws.info, ws.model, ws.state, ws.control, ws.relay, sim.t)
