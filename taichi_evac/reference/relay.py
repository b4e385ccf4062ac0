"""The relay controller's host side and its NumPy reference (not in the paper; the Taichi side is
kernels/relay.py and controllers/relay.py, whose parameter table ``[relay]`` this reads by name,
``scenario.relay``).

Host side, shared by the controller and the reference (model layer, NumPy and SciPy):

* :class:`RelayPlan`, once per plan: the route graph (taichi_evac.routegraph), each grid cell's
  room, the **posts** (each room's centre, each door's and corridor end's midpoint, each safe
  location), and per cell and post the geodesic length and the first hop of the shortest
  walkable path (Dijkstra on the visibility graph of the Layout's corner nodes and the posts, the
  first hop a vertex seen from the cell's reference point, as the Layout's own route table).
* :class:`RoomMemory`, per run: which rooms a robot has seen whole (every point of the room
  within the sensing radius ξ, or the robot at the room's centre) and how many humans, not yet
  done, each room holds as last sensed. A robot counts the humans within ξ of it, room by room
  (walls do not hide them); a room seen whole gets its count, any other room at least it.
* :func:`assign`, per run every ``every`` control steps: the tasks are a sweep of each room
  still occupied (not seen, or holding at least ``min_people``), a signpost at each door on
  those rooms' routes to their nearest exit, ``keepers`` at each exit those routes end at, and
  extra sweeps (then keepers) so that every robot has a task; the cost of task k for robot i is
  c_k P + L_ik - s [task kept], with c_k the task's class (sweep 0, signpost 1, keeper 2,
  extra 3), P a length larger than any path, L_ik the geodesic length from the robot's cell to
  the task's post and s = ``switch_cost``. SciPy's ``linear_sum_assignment`` gives the optimum:
  every sweep first, then signposts, then keepers, each class to the nearest robots. Its cost is
  O(n · T) cell lookups and an n × T assignment (T <= 4 n + rooms + doors + exits).

Reference of the per-robot law (:func:`relay_command`; the kernel's docstring states it).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from ..geometry import layout
from ..params import Scenario
from .control import RefController, reference, wrap_angle
from .model import kbar
from .walls import route_target

#: waypoints of a robot's path (kernels/relay.py W)
W = 8
SWEEP, SIGNPOST, KEEP = 0, 1, 2  # roles
TRAVEL, POST, COLLECT, DRIVE, HOLD = 0, 1, 2, 3, 4  # modes
#: the assignment's class step, in model units: longer than any path in the unit square's plan
CLASS_STEP = 100.0


class RelayPlan:
    """A plan's rooms, posts and cell tables for the relay (model units)."""

    def __init__(self, lay):
        from scipy.sparse.csgraph import dijkstra
        import shapely

        from ..routegraph import route_graph

        self.layout = lay
        g = self.graph = route_graph(lay)
        self.R = len(g.rooms)
        self.doors = g.doors()
        G = lay.grid
        pts = lay.ref_points.reshape(-1, 2)
        dist = np.stack([shapely.distance(r.polygon, shapely.points(pts)) for r in g.rooms])
        self.cell_room = np.argmin(dist, axis=0).reshape(G, G).astype(np.int32)
        self.centres = np.array([r.centre for r in g.rooms]).reshape(-1, 2)
        self.room_vertices = [np.asarray(r.polygon.exterior.coords) for r in g.rooms]
        # posts: the rooms' centres, the doors', the safe locations
        self.posts = np.concatenate([self.centres,
                                     np.array([d.position for d in self.doors]).reshape(-1, 2),
                                     lay.safe]).astype(float)
        self.door_post = self.R
        self.exit_post = self.R + len(self.doors)
        nodes = np.asarray(lay.nodes, float).reshape(-1, 2)
        allv = self.vertices = np.concatenate([nodes, self.posts])
        V, Pn = len(nodes), len(self.posts)
        vis = lay.visible(allv, allv)
        w = np.where(vis, np.linalg.norm(allv[:, None] - allv[None], axis=-1), 0.0)
        np.fill_diagonal(w, 0.0)
        D, pred = dijkstra(w, directed=False, indices=np.arange(V, V + Pn),
                           return_predecessors=True)  # (P, V + P): post -> every vertex
        self.dist, self.pred = D, pred
        self.post_vertex = np.arange(V, V + Pn)
        # each room's nearest exit and the doors its route passes
        S = len(lay.safe)
        self.room_exit = np.array([int(np.argmin([g.route(q, s).length for s in range(S)]))
                                   for q in range(self.R)], int)
        door_ids = {d.id: k for k, d in enumerate(self.doors)}
        self.room_doors = [[door_ids[p] for p in g.route(q, self.room_exit[q]).points
                            if p in door_ids] for q in range(self.R)]

    def cells(self, p) -> np.ndarray:
        """(P,) the flat cell index of each point (P, 2), as the kernels look it up."""
        G = self.layout.grid
        i = np.clip(np.floor(np.asarray(p, float) * G).astype(int), 0, G - 1)
        return i[..., 0] * G + i[..., 1]

    def routes_from(self, p):
        """(lengths (P, Q), first hops (P, Q)): the geodesic length from each point (P, 2) to
        each post through the first vertex seen from the point, and that vertex."""
        p = np.asarray(p, float).reshape(-1, 2)
        vis = self.layout.visible(p, self.vertices)  # (P, V + Q)
        dp = np.linalg.norm(p[:, None] - self.vertices[None], axis=-1)
        tot = np.where(vis[:, None, :], dp[:, None, :] + self.dist[None], np.inf)  # (P, Q, V+Q)
        hop = np.argmin(tot, axis=2)
        return np.take_along_axis(tot, hop[..., None], axis=2)[..., 0], hop

    def path(self, hop: int, post: int) -> np.ndarray:
        """(K, 2), K <= W: the first W waypoints of the geodesic path from first hop `hop` (a
        vertex) to a post."""
        v = int(hop)
        out = [v]
        target = self.post_vertex[post]
        while v != target and len(out) < W:
            v = int(self.pred[post, v])
            if v < 0:
                break
            out.append(v)
        return self.vertices[out]


@functools.lru_cache(maxsize=8)
def relay_plan(lay) -> RelayPlan:
    """The RelayPlan of a Layout (cached: the Layouts are cached themselves)."""
    return RelayPlan(lay)


def host_params(row, rows) -> dict:
    """The assignment's values from a run's kernel row (controllers/relay.py RELAY), as the
    kernel holds them: ``rows`` is the row's layout."""
    c = rows.col
    return dict(sensing_radius=float(row[c.sensing_radius]), every=int(round(row[c.every])),
                done_radius=float(row[c.done_radius]), reach=float(row[c.reach]),
                min_people=float(row[c.min_people]), switch_cost=float(row[c.switch_cost]),
                signposts=int(round(row[c.signposts])), keepers=int(round(row[c.keepers])))


def scenario_params(scenario: Scenario, dtype) -> dict:
    """The same values from a scenario's ``[relay]`` table, rounded to ``dtype`` as a kernel row
    holds them."""
    p = scenario.relay
    f = lambda v: float(np.asarray(v, dtype))  # noqa: E731
    return dict(sensing_radius=f(p.sensing_radius), every=int(p.every),
                done_radius=f(p.done_fraction * scenario.evac_radius), reach=f(p.reach),
                min_people=f(p.min_people), switch_cost=f(p.switch_cost),
                signposts=int(p.signposts), keepers=int(p.keepers))


class RoomMemory:
    """What the robots of one run have sensed of the rooms: seen (R,) bool, need (R,) humans."""

    def __init__(self, plan: RelayPlan):
        self.seen = np.zeros(plan.R, bool)
        self.need = np.zeros(plan.R)


def _done(plan: RelayPlan, x: np.ndarray, done_radius: float) -> np.ndarray:
    """(N,) whether each human is within done_radius of its safe location, by the route."""
    lay = plan.layout
    if lay.routes:
        rt = lay.route_at(x)
        d = np.linalg.norm(x - rt[:, :2], axis=1) + rt[:, 2]
    else:
        d = np.min(np.linalg.norm(x[:, None] - lay.safe[None], axis=-1), axis=1)
    return d <= done_radius


def sense(plan: RelayPlan, mem: RoomMemory, x, r, p: dict) -> None:
    """Update the run's room memory from what its robots sense (see the module's docstring)."""
    x, r = np.asarray(x, float), np.asarray(r, float)
    room_h = plan.cell_room.reshape(-1)[plan.cells(x)]
    live = ~_done(plan, x, p["done_radius"])
    xi = p["sensing_radius"]
    near = np.sum((x[None] - r[:, None]) ** 2, axis=-1) < xi * xi  # (n, N)
    counts = np.stack([np.sum(near & live[None] & (room_h == q)[None], axis=1)
                       for q in range(plan.R)], axis=1).astype(float)  # (n, R)
    whole = np.stack([np.max(np.linalg.norm(v[None] - r[:, None], axis=-1), axis=1) <= xi
                      for v in plan.room_vertices], axis=1)  # (n, R)
    room_r = plan.cell_room.reshape(-1)[plan.cells(r)]
    at = np.linalg.norm(r - plan.centres[room_r], axis=1) <= 2 * p["reach"]
    whole[np.arange(len(r)), room_r] |= at
    for q in range(plan.R):
        if whole[:, q].any():
            mem.need[q] = counts[whole[:, q], q].max()
            mem.seen[q] = True
        else:
            mem.need[q] = max(mem.need[q], counts[:, q].max(initial=0.0))


def tasks_of(plan: RelayPlan, mem: RoomMemory, n: int, p: dict) -> list:
    """The candidate tasks [(class, role, room, post)], see the module's docstring."""
    occupied = [q for q in range(plan.R)
                if not mem.seen[q] or (mem.need[q] >= p["min_people"] and mem.need[q] > 0)]
    weight = {q: (math.inf if not mem.seen[q] else mem.need[q]) for q in occupied}
    out = [(0, SWEEP, q, q) for q in occupied]
    if p["signposts"]:
        doors = sorted({d for q in occupied for d in plan.room_doors[q]})
        out += [(1, SIGNPOST, -1, plan.door_post + d) for d in doors]
    exits = sorted({int(plan.room_exit[q]) for q in occupied})
    out += [(2, KEEP, -1, plan.exit_post + s) for s in exits for _ in range(p["keepers"])]
    busy = sorted(occupied, key=lambda q: (-weight[q], q))
    all_exits = list(range(len(plan.layout.safe)))
    for j in range(n):  # extras: more sweepers of the fullest rooms, else keepers
        if busy:
            q = busy[j % len(busy)]
            out.append((3, SWEEP, q, q))
        else:
            out.append((3, KEEP, -1, plan.exit_post + all_exits[j % len(all_exits)]))
    return out


def assign(plan: RelayPlan, mem: RoomMemory, previous, x, r, p: dict) -> dict:
    """One run's roles: sense, list the tasks, solve the assignment (see the module's docstring).
    previous: the tasks [(role, room, post)] from the last assignment, or None.
    Returns tasks, role (n,), room (n,), path (n, W, 2), path_len (n,)."""
    from scipy.optimize import linear_sum_assignment

    r = np.asarray(r, float)
    n = len(r)
    sense(plan, mem, x, r, p)
    cand = tasks_of(plan, mem, n, p)
    length, hop = plan.routes_from(r)
    cost = np.empty((n, len(cand)))
    for k, (cls, role, room, post) in enumerate(cand):
        L = length[:, post]
        cost[:, k] = cls * CLASS_STEP + np.where(np.isfinite(L), L, CLASS_STEP / 2)
        if previous is not None:
            kept = np.array([tuple(t) == (role, room, post) for t in previous])
            cost[kept, k] -= p["switch_cost"]
    rows, cols = linear_sum_assignment(cost)
    tasks = [None] * n
    role = np.zeros(n, np.int32)
    room = np.full(n, -1, np.int32)
    path = np.zeros((n, W, 2))
    path_len = np.zeros(n, np.int32)
    for i, k in zip(rows, cols):
        _, role[i], room[i], post = cand[k]
        tasks[i] = (int(role[i]), int(room[i]), int(post))
        pts = plan.path(hop[i, post], post)
        path[i, :len(pts)] = pts
        path[i, len(pts):] = pts[-1]
        path_len[i] = len(pts)
    return dict(tasks=tasks, role=role, room=room, path=path, path_len=path_len)


def _clear(p, q, walls) -> bool:
    """Whether the segment p q crosses no wall edge (both pairs of ends on opposite sides)."""
    a, b = walls[:, 0:2], walls[:, 2:4]

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    hit = ((cross(q - p, a - p) * cross(q - p, b - p) < 0)
           & (cross(b - a, p - a) * cross(b - a, q - a) < 0))
    return not hit.any()


def relay_command(human_pos, human_vel, robot_pos, robot_theta, role, room, path, path_len, wp,
                  cell_room, scenario: Scenario) -> dict:
    """The per-robot law of kernels/relay.py, in NumPy (one run).

    Inputs: human_pos, human_vel (N, 2), robot_pos (n, 2), robot_theta (n,), the host's role,
    room, path (n, W, 2), path_len (n,) and each robot's waypoint wp (n,), cell_room (G, G).
    Returns wp (n,) advanced, mode (n,), target (n, 2), cmd (n, 2), cover (n,), theta (n,)."""
    x = np.asarray(human_pos)
    ft = x.dtype
    v = np.asarray(human_vel, ft)
    r = np.asarray(robot_pos, ft)
    path = np.asarray(path, ft)
    th = np.array(robot_theta, dtype=ft)
    rl, rp = scenario.relay, scenario.robot
    lay = layout(scenario)
    mus = lay.safe.astype(ft)
    G = lay.grid
    walls = lay.walls.astype(ft)
    n = len(r)

    def toward(q):  # (P, 2) -> the route's waypoint, the path's length, its safe location
        return route_target(q, mus, lay.route, lay.routes)

    def room_of(q):
        i = np.clip(np.floor(q * G).astype(int), 0, G - 1)
        return cell_room[i[:, 0], i[:, 1]]

    diff = x[:, None, :] - r[None, :, :]  # (N, n, 2)
    d2 = np.sum(diff * diff, axis=-1)
    w = kbar(diff, rp)
    Wsum = w.sum(axis=0)
    ubar = np.where(Wsum[:, None] > 0, (w.T @ v) / np.where(Wsum > 0, Wsum, 1)[:, None],
                    0).astype(ft)
    _, dmu, _ = toward(x)
    done_r = ft.type(rl.done_fraction * scenario.evac_radius)
    xi = ft.type(rl.sensing_radius)
    hq = room_of(x)
    # each live human's owner: the nearest sweeper of its room that senses it
    owner = np.full(len(x), -1)
    for j in range(len(x)):
        if dmu[j] <= done_r:
            continue
        ok = (role == SWEEP) & (room == hq[j]) & (d2[j] < xi * xi)
        if ok.any():
            cand = np.nonzero(ok)[0]
            owner[j] = cand[np.argmin(d2[j, cand])]
    reach = ft.type(rl.reach)
    cap = ft.type(rp.nu * rl.max_speed)
    hold = ft.type(rl.hold_fraction * scenario.evac_radius)
    wp = np.array(wp, np.int64)
    mode = np.zeros(n, np.int32)
    target = r.copy()
    cmd = np.zeros((n, 2), ft)
    cover = np.full(n, rl.coverage, ft)
    rr = room_of(r)
    for i in range(n):
        L = int(path_len[i])
        while wp[i] < L - 1 and (np.sqrt(np.sum((path[i, wp[i]] - r[i]) ** 2)) < reach
                                 or _clear(r[i], path[i, wp[i] + 1], walls)):
            wp[i] += 1
        last = wp[i] >= L - 1
        tgt = path[i, wp[i]] if L > 0 else r[i]
        m = POST if last and np.sqrt(np.sum((tgt - r[i]) ** 2)) < reach else TRAVEL
        members = np.nonzero(owner == i)[0]
        if role[i] == SWEEP and len(members) >= 1 and rr[i] == room[i]:
            g = x[members]
            c = g.mean(axis=0)
            rms = np.sqrt(max(np.mean(np.sum(g * g, axis=-1)) - c @ c, 0.0))
            if rms < rl.compact_radius:
                m, q, dist = DRIVE, c, rl.delta + 2 * rms
            else:
                m, q, dist = COLLECT, g[np.argmax(dmu[members])], rl.delta
            wq, _, _ = toward(q[None])
            dq = np.sqrt(np.sum((q - wq[0]) ** 2))
            tgt = q + dist * (q - wq[0]) / dq if dq > 0 else q
        elif role[i] == KEEP and last and L > 0:
            m = HOLD
            mu = path[i, L - 1]
            d = np.sqrt(np.sum((r[i] - mu) ** 2))
            tgt = mu + hold * (r[i] - mu) / d if d > 0 else mu + np.array([hold, 0], ft)
        mode[i] = m
        target[i] = tgt
        if m == TRAVEL:
            cover[i] = 0  # no coverage repulsion until the post
        u = rl.gain * (tgt - r[i])
        nu_ = np.sqrt(u @ u)
        cmd[i] = u * (cap / nu_) if nu_ > cap else u
    # arrows: the herd's law, θ = ∠(v_g(r) - ū) (kernels/herd.py)
    wr, d, _ = toward(r)
    dw = np.sqrt(np.sum((wr - r) ** 2, axis=-1)) if lay.routes else d
    v_guide = rl.guide_speed + rl.guide_friction * scenario.human.friction
    scale = np.where(dw > 0, v_guide * np.minimum(1.0, d / scenario.evac_radius)
                     / np.where(dw > 0, dw, 1), 0)
    gvec = scale[:, None] * (wr - r) - ubar
    turn = np.sum(gvec * gvec, axis=-1) > 0
    th = np.where(turn, wrap_angle(np.arctan2(gvec[:, 1], gvec[:, 0])), th).astype(ft)
    return dict(wp=wp.astype(np.int32), mode=mode, target=target, cmd=cmd,
                cover=cover, theta=th)


@reference("relay")
class RefRelay(RefController):
    """The relay: the shared host assignment every ``every`` steps, then the per-robot law."""

    def __init__(self, scenario):
        super().__init__(scenario)
        self.plan = relay_plan(layout(scenario))
        self.memory = RoomMemory(self.plan)
        self.tasks = None
        self.it = 0

    def update(self, obs):
        out = super().update(obs)
        r = obs["robot_pos"]
        p = scenario_params(self.scenario, r.dtype)
        if self.it % p["every"] == 0:
            a = assign(self.plan, self.memory, self.tasks, np.asarray(obs["human_pos"], float),
                       np.asarray(r, float), p)
            self.tasks, self.a = a["tasks"], a
            self.wp = np.zeros(len(r), np.int32)
        self.it += 1
        a = self.a
        h = relay_command(obs["human_pos"], obs["human_vel"], r, obs["robot_theta"], a["role"],
                          a["room"], a["path"], a["path_len"], self.wp, self.plan.cell_room,
                          self.scenario)
        self.wp = h["wp"]
        out.update(theta=h["theta"], cmd=h["cmd"], cover=h["cover"])
        return out
