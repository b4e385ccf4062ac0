"""The controller interface (see the package docstring)."""
from __future__ import annotations


class Controller:
    """Base class. Subclasses override :meth:`update`; the defaults do nothing."""

    name: str = "base"
    #: whether humans feel the robots' navigation force F (False only for the "none" baseline)
    navigation: bool = True
    #: whether update() reads the velocity field u (the simulator then estimates it each step)
    needs_velocity: bool = False

    def __init__(self, scenario):
        self.scenario = scenario

    def setup(self, sim) -> None:
        """Allocate buffers once per simulator (never per run or per step)."""

    def reset(self, sim) -> None:
        """Called at t = 0 after the initial state is loaded."""

    def update(self, sim, first: bool) -> None:
        """Write sim.ws.robot_eta (and optionally sim.ws.robot_theta, sim.ws.robot_cmd,
        sim.ws.robot_cover) for the coming move."""
