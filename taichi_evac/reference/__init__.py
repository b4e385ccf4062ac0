"""Plain NumPy/SciPy reference of the crowd-evacuation model (SPEC.md), one run at a time.

An independent, literal reading of the SPEC and the paper (Zheng et al., arXiv 2302.14752), kept
apart from the Taichi kernels so that the two can be compared. float64 by default; every
function also computes in float32 when given float32 arrays.

Modules: ``model`` (humans, obstacles, robots: eq:human model, eq:position controller,
eq:navigation force), ``fields`` (grid macro-states: eq:KDE, derivatives, ρ*, ∇U∗ρ, RBF basis),
``control`` (eq:ud ... eq:direction controller; naive; the controllers' registry
:data:`REFERENCE_CONTROLLERS`), ``herd`` (the herding controllers), ``walls`` (the edges of a
plan: nearest points, the crossing check, routes), ``simulation`` (step, simulate). Every module
of the folder is imported here, so a plugin's reference (``reference/<name>.py``, registered with
``control.reference``) is found without a list.
"""
import importlib as _importlib
import pkgutil as _pkgutil

from .control import (REFERENCE_CONTROLLERS, RefController, naive_theta, paper_direction,
                      reference, wrap_angle)
from .fields import (conv_gradU, conv_gradU_bruteforce, convective, grid_centers,
                     grid_gradient, grid_points, integrate, kde, l2_norm, linear_velocity,
                     rbf_basis, target_density)
from .model import (Obstacles, g1, g2, grad_U, kbar, kbar_grad, navigation_force, pair_accel,
                    robot_accel)
from .simulation import (STATE_KEYS, estimate, evacuation_rate, obstacles_at, simulate,
                         obstacle_centers_at, stable_contact, step)
from .walls import (crossings, g2_edges, inside_walkable, nearest_on_segments, route_target,
                    stop_at_obstacles, stop_at_walls)

for _m in _pkgutil.iter_modules(__path__):  # the controllers' references register themselves
    _importlib.import_module(f"{__name__}.{_m.name}")
del _m

from .herd import herd_command  # noqa: E402  (re-exported: ref.herd_command)

__all__ = [
    "grid_centers", "grid_points", "integrate", "l2_norm", "kde", "linear_velocity",
    "grid_gradient", "target_density", "conv_gradU", "conv_gradU_bruteforce", "convective",
    "rbf_basis", "grad_U", "pair_accel", "g1", "g2", "Obstacles", "obstacles_at", "kbar", "kbar_grad", "navigation_force",
    "robot_accel", "paper_direction", "naive_theta", "wrap_angle", "step", "simulate",
    "estimate", "evacuation_rate", "obstacle_centers_at", "STATE_KEYS", "herd_command", "RefController",
    "REFERENCE_CONTROLLERS", "reference", "stable_contact", "crossings", "g2_edges", "inside_walkable",
    "nearest_on_segments", "route_target", "stop_at_obstacles", "stop_at_walls",
]
