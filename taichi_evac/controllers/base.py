"""The controller interface and the registry of controllers by name (see the package docstring)."""
from __future__ import annotations

from typing import Callable, Dict, Type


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


_REGISTRY: Dict[str, Type[Controller]] = {}


def register(name: str) -> Callable[[Type[Controller]], Type[Controller]]:
    """Class decorator: make a controller available under `name`."""

    def deco(cls: Type[Controller]) -> Type[Controller]:
        if not (isinstance(cls, type) and issubclass(cls, Controller)):
            raise TypeError("register: a controller is a subclass of taichi_evac.controllers.Controller")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def available() -> tuple:
    return tuple(_REGISTRY)


def get(name: str) -> Type[Controller]:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"controller: unknown value {name!r}; allowed: {', '.join(_REGISTRY)}") from None
