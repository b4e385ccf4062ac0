"""Baselines, not in the paper (SPEC §9)."""
from __future__ import annotations

from ..kernels.control import naive_theta
from .base import Controller, register


@register("naive", order=20)
class Naive(Controller):
    """Each arrow points at the nearest safe location: θ_i = atan2(μ - r_i); on a plan whose
    shortest paths bend, at the next waypoint of the shortest walkable path instead."""

    def update(self, sim, first):
        ws = sim.ws
        naive_theta(ws.info, ws.model, ws.state, ws.control)


@register("none", order=10)
class NoGuidance(Controller):
    """No navigation force (F ≡ 0); the robots still move by the coverage controller."""

    navigation = False

    def update(self, sim, first):
        pass  # robot_eta stays 0
