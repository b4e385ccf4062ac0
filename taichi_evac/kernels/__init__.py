"""Taichi kernels, one file per physical concern.

Each file holds a ``@ti.func`` per equation of the paper, ``@kernel`` s (``ti.kernel`` with cached launches, :mod:`.launch`) over ``ti.types.ndarray``
arguments (batch axis first, a shape comment on each) and plain launchers. Kernels are *gathers*:
every thread computes and writes its own output elements once, with serial inner sums, so results
do not depend on thread count or batch composition. They are written against Taichi's default float
type, chosen once per process by :mod:`taichi_evac.runtime`.
"""
