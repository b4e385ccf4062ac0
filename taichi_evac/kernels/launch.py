"""Kernel launches that reuse their argument set-up: :func:`kernel` is ``ti.kernel`` with a cache
of launch contexts.

Taichi 1.7.4's ``kernel(*args)`` inspects every argument on every call (type, dtype, contiguity,
shape, the compiled-kernel lookup, a fresh launch context): measured at ~20 µs per array argument
and ~70 µs per call on a 2-core VM, so a step of a dozen launches with 5-40 arrays each spent
~3 ms in Python, against ~0.7 ms of arithmetic for one run of 250 humans. The workspace's arrays
live as long as the simulator, so a launch context filled once for a given set of arrays stays
valid: on the next call with the same arrays (the same objects) only the scalar arguments are set
again before the launch (~10 µs in all).

A batch of one run (the leading axis of the kernel's first array argument is 1) launches a second
compilation of the same kernel with every loop serial (:data:`taichi_evac.runtime.SERIAL`): a
parallel loop over one run gains nothing from a second thread and pays a thread-pool hand-off
(measured at N = 1,000: 2.5 ms a step serial against 3.7 ms with two threads). Both compilations
do the same arithmetic in the same order; where LLVM's fast math still rounds the two apart (the
KDE on a plan's walkable cells), the kernel opts out with ``@kernel(serial_twin=False)``, and
tests/test_walls.py checks a run alone against the same run in a batch, bit for bit, on a plan.

A context is reused only when every array argument is the very object it was filled from (checked
through weak references, so a freed array's recycled ``id`` never matches) and only for C-contiguous
NumPy arrays on the CPU; anything else (``ti.ndarray`` s on a GPU, views, another layout) goes
through Taichi's own call, unchanged. :func:`taichi_evac.runtime.ensure` bumps a generation counter
when it re-initialises Taichi, which drops every cached context. The kernel that runs is the one
Taichi compiled for these arguments, with the same arguments: results are those of the plain call
(tested bit for bit in tests/test_launch.py).

The cache reaches into Taichi's internals (``taichi.lang.impl``, ``Kernel.compiled_kernels``,
``ensure_compiled``, ``compile_kernel``, ``make_launch_context``, ``launch_kernel``), which a Taichi
release may change. So it runs only on the release it was written for (:data:`SUPPORTED`, checked
once, at import: :func:`check_version`); on another, and whenever setting up or using a cached
context raises AttributeError or TypeError where Taichi's own call does not (a changed internal
API), every launch goes through Taichi's own call (``ENABLED`` off), after one warning: slower per
launch, the same numbers.
"""
from __future__ import annotations

import functools
import warnings
import weakref

import numpy as np
import taichi as ti
from taichi.lang import impl
from taichi.lang.argpack import ArgPack, ArgPackType

from .. import runtime as rt

_MAX_ENTRIES = 16  # contexts per kernel (a few simulators at once); beyond, the cache restarts
#: False: every call goes through Taichi's own argument handling (for tests and benchmarks)
ENABLED = True
#: the Taichi releases whose internals the cache was written against
SUPPORTED = ((1, 7, 4),)
_warned = False


def installed_version() -> tuple:
    """The running Taichi's (major, minor, patch)."""
    return tuple(int(x) for x in tuple(ti.__version__)[:3])


def _fall_back(why: str) -> None:
    """Every launch from now on goes through Taichi's own call; one warning per process."""
    global ENABLED, _warned
    ENABLED = False
    if not _warned:
        _warned = True
        warnings.warn(f"taichi-evac: {why}; kernels launch through Taichi's own call (slower per "
                      "launch, the same numbers)", RuntimeWarning, stacklevel=3)


def check_version() -> bool:
    """Whether the installed Taichi is one the cache was written for; if not, ENABLED off with
    one warning. Run once, at import."""
    v = installed_version()
    if v in SUPPORTED:
        return True
    want = " or ".join(".".join(map(str, s)) for s in SUPPORTED)
    _fall_back(f"the launch cache (kernels/launch.py) was written for taichi {want}, found "
               f"taichi {'.'.join(map(str, v))}")
    return False


class _Kind:
    ARRAY, FLOAT, INT, TEMPLATE, PACK = range(5)


def _kind(annotation) -> int:
    if isinstance(annotation, ArgPackType):
        # a pack of plain ndarrays (a part's arrays); scalars in a pack live in its own buffer
        return _Kind.PACK if all(_kind(a) == _Kind.ARRAY for a in annotation.members.values()) \
            else -1
    if isinstance(annotation, ti.template):
        return _Kind.TEMPLATE
    if isinstance(annotation, ti.types.ndarray_type.NdarrayType):
        # element types (vector/matrix ndarrays) change the shape passed: not handled here
        return _Kind.ARRAY if annotation.dtype is None or not hasattr(annotation.dtype, "ndim") \
            else -1
    if annotation is float or annotation in (ti.f32, ti.f64):
        return _Kind.FLOAT
    if annotation is int or annotation in (ti.i32, ti.i64):
        return _Kind.INT
    return -1


def _members(arg, names) -> tuple:
    """The arrays of a pack argument: an ArgPack's members, or a part's (any object whose
    attributes bear the pack's member names, e.g. a model.StateArrays)."""
    if isinstance(arg, ArgPack):
        return tuple(arg[n] for n in names)
    return tuple(getattr(arg, n) for n in names)


class PlannedKernel:
    """A Taichi kernel whose launch contexts are cached per set of array arguments, with a serial
    compilation for batches of one run.

    A parameter annotated with a ``ti.types.argpack`` of plain ndarrays takes either an ArgPack
    or a part (an object with attributes of the members' names: ``kernel(ws.state, ...)``); the
    pack is built once per set of arrays and its arrays' slots filled once, like the other
    arrays'. Taichi 1.7.4 gives a pack's ndarrays the slots after every top-level argument's, in
    the order of the packs and their members (kernel_impl.py, ``set_later_list``)."""

    def __init__(self, py_fn, serial_twin: bool = True):
        self._py_fn = py_fn
        self._serial_twin = serial_twin
        self._variants = {False: _Variant(ti.kernel(py_fn))}  # serial -> compiled kernel
        self._layout = None  # (supported, arrays, templates, scalars, slots, packs, first)
        functools.update_wrapper(self, py_fn)

    def _variant(self, serial: bool) -> "_Variant":
        v = self._variants.get(serial)
        if v is None:
            v = self._variants[serial] = _Variant(ti.kernel(self._py_fn))
        return v

    def _plan_layout(self):
        annotations = [a.annotation for a in self._variants[False].primal.arguments]
        kinds = [_kind(a) for a in annotations]
        arrays = tuple(i for i, k in enumerate(kinds) if k == _Kind.ARRAY)
        templates = tuple(i for i, k in enumerate(kinds) if k == _Kind.TEMPLATE)
        # Taichi's argument slots skip the template parameters
        slot, scalars, slots = 0, [], {}
        for i, k in enumerate(kinds):
            if k == _Kind.TEMPLATE:
                continue
            slots[i] = slot
            if k in (_Kind.FLOAT, _Kind.INT):
                scalars.append((i, (slot,), k == _Kind.FLOAT))
            slot += 1
        # each pack: (position, member names, its type, its members' slots after all others)
        packs = []
        for i, k in enumerate(kinds):
            if k == _Kind.PACK:
                names = tuple(annotations[i].members)
                packs.append((i, names, annotations[i], tuple(range(slot, slot + len(names)))))
                slot += len(names)
        # the first array argument, whose leading axis is the batch's B (serial or not)
        first = min([(i, None) for i in arrays] + [(p[0], k) for k, p in enumerate(packs)],
                    key=lambda f: f[0], default=None)
        supported = all(k >= 0 for k in kinds)
        self._layout = (supported, arrays, templates, tuple(scalars), slots, tuple(packs), first)

    def _packed(self, args, members):
        """args with each pack argument an ArgPack (for Taichi's own call)."""
        out = list(args)
        for (i, names, anno, _), mem in zip(self._layout[5], members):
            if not isinstance(args[i], ArgPack):
                out[i] = anno(**dict(zip(names, mem)))
        return out

    def __call__(self, *args):
        if self._layout is None:
            self._plan_layout()
        supported, arrays, templates, scalars, slots, packs, first = self._layout
        if packs:  # the packs' arrays count as array arguments, after the top-level ones
            members = [_members(args[i], names) for i, names, _, _ in packs]
            arrs = [args[i] for i in arrays]
            for mem in members:
                arrs.extend(mem)
        else:
            members = ()
        # one run: the serial compilation (on the CPU with several threads only)
        serial = False
        if self._serial_twin and not rt.SERIAL and rt.SERIAL_SMALL and first is not None:
            lead = args[first[0]] if first[1] is None else members[first[1]][0]
            serial = getattr(lead, "shape", (2,))[0] == 1
        variant = self._variant(serial)
        if not (ENABLED and supported) or len(args) != len(slots) + len(templates):
            with rt.serial_compilation(serial):
                return variant.fn(*(self._packed(args, members) if packs and len(args) == len(
                    slots) + len(templates) else args))
        if packs:
            key = (tuple(map(id, arrs)), tuple(args[i] for i in templates))
        else:
            key = (tuple(id(args[i]) for i in arrays), tuple(args[i] for i in templates))
        entry = variant.cache.get(key)
        if entry is None or entry[0] != rt.GENERATION or (
                any(w() is not a for w, a in zip(entry[1], arrs)) if packs else
                any(w() is not args[i] for w, i in zip(entry[1], arrays))):
            with rt.serial_compilation(serial):  # a compilation, if any, happens here
                try:
                    entry = variant.build(args, arrays, slots, packs, members)
                except (AttributeError, TypeError) as e:
                    return self._broken(variant, serial, args, members, e)
                if entry is None:
                    return variant.fn(*self._packed(args, members))
            if len(variant.cache) >= _MAX_ENTRIES:
                variant.cache.clear()
            variant.cache[key] = entry
        ctx, compiled, prog = entry[2], entry[3], entry[4]
        try:
            for i, index, is_float in scalars:
                if is_float:
                    ctx.set_arg_float(index, float(args[i]))
                else:
                    ctx.set_arg_int(index, int(args[i]))
            prog.launch_kernel(compiled, ctx)
        except (AttributeError, TypeError) as e:
            variant.cache.pop(key, None)
            return self._broken(variant, serial, args, members, e)

    def _broken(self, variant, serial, args, members, error):
        """A cached launch raised: Taichi's own call decides. If it raises too, the arguments
        were wrong (its error is the one to see); if not, Taichi's internals changed under the
        cache, which is off from now on."""
        with rt.serial_compilation(serial):
            out = variant.fn(*self._packed(args, members))
        _fall_back(f"the launch cache failed on kernel {self._py_fn.__name__} "
                   f"({type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''})"
                   f" on taichi {'.'.join(map(str, installed_version()))}")
        for v in self._variants.values():
            v.cache.clear()
        return out


class _Variant:
    """One compilation of a kernel (ti.kernel object) and its cached launch contexts."""

    def __init__(self, fn):
        self.fn = fn
        self.primal = fn._primal
        self.cache: dict = {}

    def build(self, args, arrays, slots, packs=(), members=()):
        flat = [a for mem in members for a in mem]
        for a in [args[i] for i in arrays] + flat:
            if not (isinstance(a, np.ndarray) and a.flags.c_contiguous):
                return None
        full = list(args)
        made = []  # the packs built here: the context points at their (empty) buffers
        for (i, names, anno, _), mem in zip(packs, members):
            if not isinstance(args[i], ArgPack):
                full[i] = anno(**dict(zip(names, mem)))
                made.append(full[i])
        primal = self.primal
        t_kernel = primal.compiled_kernels[primal.ensure_compiled(*full)]
        prog = impl.get_runtime().prog
        compiled = prog.compile_kernel(prog.config(), prog.get_device_caps(), t_kernel)
        ctx = t_kernel.make_launch_context()

        def put(slot, a):
            ctx.set_arg_external_array_with_shape((slot,), int(a.ctypes.data), a.nbytes,
                                                  a.shape, 0)

        for i in arrays:
            put(slots[i], args[i])
        for (i, _, _, member_slots), mem in zip(packs, members):
            ctx.set_arg_argpack((slots[i],), full[i]._ArgPack__argpack)
            for slot, a in zip(member_slots, mem):
                put(slot, a)
        for pack in made:  # keep the C++ pack, not its arrays (the cache holds weak references)
            entries = pack._ArgPack__entries
            for name in entries:
                entries[name] = None
        refs = tuple(weakref.ref(a) for a in [args[i] for i in arrays] + flat)
        return (rt.GENERATION, refs, ctx, compiled, prog, tuple(made))


def kernel(fn=None, *, serial_twin: bool = True):
    """``@ti.kernel`` whose calls reuse their launch context (see the module docstring).
    ``@kernel(serial_twin=False)``: batches of one run use the parallel compilation too, for a
    kernel whose serial twin LLVM optimises into other arithmetic (fast math reassociates the two
    differently), which would make a run alone differ from the same run in a batch."""
    if fn is None:
        return lambda f: PlannedKernel(f, serial_twin)
    return PlannedKernel(fn, serial_twin)


check_version()
