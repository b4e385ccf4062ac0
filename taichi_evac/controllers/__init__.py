"""Controllers behind one small interface: the robots' arrows and, optionally, how they move.

Every iteration the simulator first estimates ρ and u on the grid (``sim.ws.rho (B, G, G)``,
``sim.ws.u (B, G, G, 2)``), then calls ``controller.update(sim, first)``, which

* must write ``sim.ws.robot_eta (B, n)`` (angular rates, integrated as θ += dt·η) and may overwrite
  ``sim.ws.robot_theta (B, n)`` (arrows used from this iteration on);
* may write ``sim.ws.robot_cmd (B, n, 2)``, a force added to each robot's dynamics, and
  ``sim.ws.robot_cover (B, n)``, the weight of the coverage repulsion f_i (robots, walls,
  obstacles): the robots then move by τ_i = (c_i f_i + u_i - ν ṙ_i)/m. Left alone they stay 0
  and 1: the paper's coverage law (eq:position controller).

Add your own with :func:`register`::

    from taichi_evac.controllers import Controller, register

    @register("spin")
    class Spin(Controller):
        def update(self, sim, first):
            sim.ws.robot_eta[:] = 0.5      # every arrow turns at 0.5 rad/s

and run it with ``Scenario(controller="spin")`` or ``taichi-evac run --controller spin``. A
controller written in NumPy works on the CPU (the workspace arrays are NumPy arrays there); for
speed write its body as Taichi kernels over the workspace arrays, like :mod:`.paper`.
"""
from __future__ import annotations

from .base import Controller, available, get, register
# registers the built-in controllers, in this order
from . import paper, baselines, herd  # noqa: F401,I001

__all__ = ["Controller", "register", "available", "get"]
