"""Taichi kernels, one file per physical concern.

Each file holds a ``@ti.func`` per equation of the paper, ``@kernel`` s (``ti.kernel`` with cached
launches, :mod:`.launch`) over ``ti.types.ndarray`` arguments (batch axis first, a shape comment
on each) and plain launchers. Every output element is written by one thread only: by a gather
(each thread computes its own elements, with serial inner sums), or by a run's own thread adding
to its own rows in a fixed order (the pair forces' third law). No atomics, so results do not
depend on thread count or batch composition. Kernels are written against Taichi's default float
type, chosen once per process by :mod:`taichi_evac.runtime`.
"""
