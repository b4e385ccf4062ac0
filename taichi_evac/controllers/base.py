"""The controller interface and the registry of controllers by name (see the package docstring)."""
from __future__ import annotations

import math
from typing import Callable, Dict, Mapping, Optional, Sequence, Type

from .. import plugins


class Controller:
    """Base class. Subclasses override :meth:`update`; the defaults do nothing."""

    name: str = "base"
    #: the parameter tables it reads (taichi_evac.plugins.param_table classes; register(params=))
    params: tuple = ()
    #: its own typed array parts, part name -> a model.Arrays dataclass (register(parts=)): the
    #: Workspace allocates them, fills their parameter rows, and makes each reachable as
    #: ``ws.<part>`` (and each array as ``ws.<part>.<name>`` and ``ws.<name>``)
    parts: Mapping = {}
    #: its place in lists (the registry's order: errors, help, reports)
    order: float = math.inf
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
        """Write sim.ws.control.robot_eta (and optionally sim.ws.state.robot_theta, sim.ws.control.robot_cmd,
        sim.ws.control.robot_cover) for the coming move."""


_REGISTRY: Dict[str, Type[Controller]] = {}


def register(name: str, *, params: Sequence[type] = (), parts: Optional[Mapping] = None,
             order: Optional[float] = None) -> Callable[[Type[Controller]], Type[Controller]]:
    """Class decorator: make a controller available under `name`.

    ``params``: the parameter tables it reads (each registered with
    :func:`taichi_evac.plugins.param_table`); ``parts``: its typed array parts (see
    :attr:`Controller.parts`; a subclass inherits its base's unless it gives its own);
    ``order``: its place in :func:`available` (default: after the built-ins, in the order of
    registration)."""

    def deco(cls: Type[Controller]) -> Type[Controller]:
        if not (isinstance(cls, type) and issubclass(cls, Controller)):
            raise TypeError("register: a controller is a subclass of taichi_evac.controllers.Controller")
        for t in params:
            if not hasattr(t, "ROWS"):
                raise TypeError(f"register({name!r}): {t!r} is no registered parameter table "
                                "(taichi_evac.plugins.param_table)")
        cls.name = name
        if params:
            cls.params = tuple(params)
        if parts is not None:
            cls.parts = dict(parts)
        if order is not None:
            cls.order = order
        _REGISTRY[name] = cls
        plugins.record_parts(name, cls.parts)  # for the model layer: budget.py counts them
        return cls

    return deco


def available() -> tuple:
    """The registered controllers' names, by their ``order`` (ties: registration order)."""
    seq = list(_REGISTRY)
    return tuple(sorted(seq, key=lambda n: (_REGISTRY[n].order, seq.index(n))))


def builtin() -> tuple:
    """The names of the controllers this package ships (its modules' own), in registry order."""
    return tuple(n for n in available()
                 if _REGISTRY[n].__module__.startswith(__name__.rpartition(".")[0] + "."))


def users(table: type) -> tuple:
    """The names of the controllers that read parameter table ``table``, in registry order."""
    return tuple(n for n in available() if table in _REGISTRY[n].params)


def get(name: str) -> Type[Controller]:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"controller: unknown value {name!r}; allowed: {', '.join(_REGISTRY)}") from None
