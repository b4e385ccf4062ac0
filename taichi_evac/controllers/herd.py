"""Herding controllers (not in the paper): the position law of kernels/herd.py, with its own
arrows ("herd") or with the paper's direction controller ("paper-herd")."""
from __future__ import annotations

from ..kernels import herd as kherd
from ..model import HERD
from .base import Controller, register
from .paper import Paper


def _alloc(sim) -> None:
    ws, s = sim.ws, sim.scenario
    B, n = ws.batch, s.robots
    ws.alloc("herd_acc", (B, n, kherd.N_ACC))
    ws.alloc("robot_mode", (B, n), int_=True)
    ws.alloc("robot_target", (B, n, 2))
    ws.alloc("human_reached", (B, s.humans), int_=True)
    ws.put(HERD.name, HERD.table(sim.run_scenarios))  # per run, named columns (model.HERD)


def _reset(sim) -> None:
    ws = sim.ws
    for name in ("robot_mode", "human_reached"):
        ws.put(name, ws.get(name) * 0)


@register("herd")
class Herd(Controller):
    """Robots spread, then each collects or drives the humans of its Voronoi cell that it senses;
    arrows ask the humans they reach for the guiding velocity toward the safe location."""

    def setup(self, sim):
        _alloc(sim)

    def reset(self, sim):
        _reset(sim)

    def update(self, sim, first):
        kherd.herd(self.scenario, sim.ws, sim.t, set_arrows=True)


@register("paper-herd")
class PaperHerd(Paper):
    """The paper's direction controller (eq:direction controller) on robots that move by the
    herding position law: the paper's conjecture that covering the crowd suffices."""

    def setup(self, sim):
        super().setup(sim)
        _alloc(sim)

    def reset(self, sim):
        super().reset(sim)
        _reset(sim)

    def update(self, sim, first):
        super().update(sim, first)
        kherd.herd(self.scenario, sim.ws, sim.t, set_arrows=False)
