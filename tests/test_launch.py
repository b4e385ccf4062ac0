"""Cached launch contexts (kernels/launch.py) give exactly what Taichi's own call gives."""
import gc

import numpy as np
import pytest
import taichi as ti

from taichi_evac import Scenario, runtime
from taichi_evac.kernels import launch
from taichi_evac.simulation import Simulator


@launch.kernel
def _affine(
    a: ti.types.ndarray(ndim=2),  # (B, K)
    h: float,
    n: int,
    shift: ti.template(),
    # outputs
    out: ti.types.ndarray(ndim=2),  # (B, K)
):
    for b, i in ti.ndrange(a.shape[0], a.shape[1]):
        out[b, i] = a[b, i] * h + n + shift


_IN = ti.types.argpack(a=ti.types.ndarray(ndim=2), c=ti.types.ndarray(ndim=1))
_OUT = ti.types.argpack(out=ti.types.ndarray(ndim=2))


@launch.kernel
def _packed(
    x: ti.types.ndarray(ndim=1),  # (B,)
    p: _IN,  # a (B, K), c (K,)
    h: float,
    q: _OUT,  # out (B, K)
    n: int,
):
    for b, i in ti.ndrange(p.a.shape[0], p.a.shape[1]):
        q.out[b, i] = p.a[b, i] * h + p.c[i] + x[b] + n


class _Part:
    """A part: more arrays than the pack takes."""

    def __init__(self, rng, B=3, K=4):
        self.a, self.c = rng.random((B, K)), rng.random(K)
        self.unused = np.zeros(2)
        self.out = np.zeros((B, K))


@pytest.fixture
def taichi64():
    runtime.ensure("cpu", "f64")


def test_scalars_are_set_on_every_call(taichi64):
    a, out = np.arange(6.0).reshape(2, 3), np.zeros((2, 3))
    for h, n in [(2.0, 1), (0.5, -3), (0.0, 7)]:
        _affine(a, h, n, 1.0, out)
        np.testing.assert_array_equal(out, a * h + n + 1.0)
    _affine(a, 1.0, 0, 5.0, out)  # another template value: another compiled kernel
    np.testing.assert_array_equal(out, a + 5.0)


def test_new_arrays_are_never_served_a_stale_context(taichi64):
    a = np.ones((2, 3))
    out = np.zeros((2, 3))
    _affine(a, 1.0, 0, 0.0, out)
    for k in range(20):  # freed arrays whose ids Python recycles
        del a, out
        gc.collect()
        a, out = np.full((2, 4), float(k)), np.zeros((2, 4))
        _affine(a, 2.0, 0, 0.0, out)
        np.testing.assert_array_equal(out, 2.0 * a)


def test_views_and_stale_generations_fall_back_or_rebuild(taichi64):
    base = np.arange(12.0).reshape(2, 6)
    view = base[:, ::2]  # not contiguous: Taichi's own call (which copies or refuses)
    out = np.zeros((2, 3))
    with pytest.raises(ValueError):
        _affine(view, 1.0, 0, 0.0, out)
    a = np.ones((2, 3))
    _affine(a, 1.0, 0, 0.0, out)
    runtime.GENERATION += 1  # as after a re-initialisation
    _affine(a, 3.0, 0, 0.0, out)
    np.testing.assert_array_equal(out, 3.0 * a)


def _arrays(sim) -> dict:
    """Every array of a simulator's workspace (state, outputs, scratch, the controller's)."""
    return sim.ws.arrays()


def _assert_same(a, b):
    got, want = _arrays(a), _arrays(b)
    assert got.keys() == want.keys()
    for k in got:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)


@pytest.mark.parametrize("precision", ["f32", "f64"])
@pytest.mark.parametrize("setup,controller", [("static", "paper"), ("dynamic", "herd")])
def test_simulation_equals_plain_taichi_calls(precision, setup, controller, monkeypatch):
    """Whole steps to T, bit for bit: every array of the workspace and every result."""
    from taichi_evac.kernels import fields as kf

    s = Scenario(humans=40, robots=4, T=1.5, setup=setup, controller=controller,
                 precision=precision)
    planned = Simulator(s, runs=3, seed=5)
    res_planned = planned.run()
    assert any(v.cache for v in kf.kde_kernel._variants.values())  # the cached path ran
    monkeypatch.setattr(launch, "ENABLED", False)
    plain = Simulator(s, runs=3, seed=5)
    res_plain = plain.run()
    _assert_same(planned, plain)
    for k in ("evacuation_rate", "l2_error", "peak_speed", "kinetic_energy", "eta_max_raw",
              "safeguard_events", "violations"):
        np.testing.assert_array_equal(getattr(res_planned, k), getattr(res_plain, k), err_msg=k)


@pytest.fixture
def cache_state(monkeypatch):
    """launch.ENABLED and its warning flag, restored after the test."""
    monkeypatch.setattr(launch, "ENABLED", True)
    monkeypatch.setattr(launch, "_warned", False)
    for v in _affine._variants.values():
        v.cache.clear()


def test_another_taichi_version_falls_back_with_one_warning(taichi64, cache_state, monkeypatch):
    assert launch.installed_version() in launch.SUPPORTED  # this environment's Taichi (1.7.4)
    assert launch.check_version() and launch.ENABLED
    monkeypatch.setattr(launch, "installed_version", lambda: (1, 8, 0))
    with pytest.warns(RuntimeWarning) as rec:
        assert launch.check_version() is False
        assert launch.check_version() is False  # warned once
    msgs = [str(w.message) for w in rec]
    assert len(msgs) == 1 and "\n" not in msgs[0]
    assert "written for taichi 1.7.4, found taichi 1.8.0" in msgs[0]
    assert "Taichi's own call" in msgs[0]
    assert launch.ENABLED is False
    a, out = np.arange(6.0).reshape(2, 3), np.zeros((2, 3))
    _affine(a, 2.0, 1, 0.5, out)
    np.testing.assert_array_equal(out, a * 2.0 + 1 + 0.5)
    assert not any(v.cache for v in _affine._variants.values())  # Taichi's own call, uncached


def test_a_changed_internal_falls_back_with_one_warning_and_the_same_numbers(cache_state,
                                                                              monkeypatch):
    """taichi.lang.impl without get_runtime (as if a release had moved it): setting up a cached
    context raises AttributeError; every launch goes through Taichi's own call from then on."""
    from types import SimpleNamespace

    s = Scenario(humans=30, robots=3, T=1.0, setup="static")
    monkeypatch.setattr(launch, "ENABLED", False)
    plain = Simulator(s, runs=2, seed=1)
    plain.run()
    monkeypatch.setattr(launch, "ENABLED", True)
    monkeypatch.setattr(launch, "impl", SimpleNamespace())
    with pytest.warns(RuntimeWarning) as rec:
        broken = Simulator(s, runs=2, seed=1)
        broken.run()
    msgs = [str(w.message) for w in rec if "launch cache" in str(w.message)]
    assert len(msgs) == 1, msgs
    assert "failed on kernel" in msgs[0] and "AttributeError" in msgs[0] and "\n" not in msgs[0]
    assert launch.ENABLED is False
    _assert_same(broken, plain)


def test_a_cached_context_that_breaks_falls_back(taichi64, cache_state):
    a, out = np.arange(6.0).reshape(2, 3), np.zeros((2, 3))
    _affine(a, 1.0, 0, 0.0, out)  # a cached context
    variant = _affine._variants[False]
    (key, entry), = variant.cache.items()
    variant.cache[key] = entry[:2] + (object(),) + entry[3:]  # its context lost set_arg_float
    with pytest.warns(RuntimeWarning, match="launch cache failed on kernel _affine"):
        _affine(a, 3.0, 2, 0.0, out)
    np.testing.assert_array_equal(out, 3.0 * a + 2)
    assert launch.ENABLED is False and not variant.cache


def test_wrong_arguments_get_taichis_error_and_keep_the_cache(taichi64, cache_state):
    import warnings

    out = np.zeros((2, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fall-back warning
        with pytest.raises(Exception) as err:
            _affine(np.ones(3), 1.0, 0, 0.0, out)  # ndim 1 for an ndim=2 argument
    assert "launch cache" not in str(err.value)
    assert launch.ENABLED is True


def test_one_run_uses_the_serial_compilation_and_gets_the_same_numbers():
    """With two threads a batch of one run launches the serial twin of each kernel; its numbers
    are those of the same run in a batch of three (parallel loops)."""
    from taichi_evac.kernels import fields as kf

    runtime.ensure("cpu", "f64")
    s = Scenario(humans=37, robots=3, T=1.0, setup="static")
    one = Simulator(s, runs=1, seed=3, run_indices=[2])
    three = Simulator(s, runs=3, seed=3)
    one.step(5)
    three.step(5)
    if not runtime.SERIAL:  # several threads: both compilations exist
        assert True in kf.kde_kernel._variants and False in kf.kde_kernel._variants
    np.testing.assert_array_equal(one.state.human_pos[0], three.state.human_pos[2])
    np.testing.assert_array_equal(one.ws.outputs.l2[0], three.ws.outputs.l2[2])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_packs_of_parts_equal_taichis_own_call_with_argpacks(taichi64, cache_state, seed):
    """A pack argument given a part: the cached launch (its arrays' slots after the top-level
    arguments') equals Taichi's own call with real ArgPacks, bit for bit, over changing scalars,
    changing array values and new arrays."""
    rng = np.random.default_rng(seed)
    part, x = _Part(rng), rng.random(3)
    for h, n in [(0.3, 1), (-2.5, 0), (1e-3, -4)]:
        part.a *= 1.5
        _packed(x, part, h, part, n)
        want = np.zeros_like(part.out)
        launch.ENABLED = False
        _packed(x, _IN(a=part.a, c=part.c), h, _OUT(out=want), n)
        launch.ENABLED = True
        np.testing.assert_array_equal(part.out, want)
        np.testing.assert_array_equal(want, part.a * h + part.c + x[:, None] + n)
    other = _Part(rng, B=2, K=5)  # new arrays of other shapes: a new context
    _packed(rng.random(2), other, 2.0, other, 1)
    assert not np.array_equal(other.out, 0)


def test_a_part_whose_array_is_replaced_gets_a_new_context(taichi64):
    """The cache keys on the pack's arrays, not on the part: a replaced field is seen."""
    rng = np.random.default_rng(5)
    part, x = _Part(rng), np.zeros(3)
    _packed(x, part, 1.0, part, 0)
    part.out = np.zeros_like(part.out)
    _packed(x, part, 1.0, part, 0)
    np.testing.assert_array_equal(part.out, part.a + part.c)


def test_packs_hold_no_strong_reference_to_their_arrays(taichi64):
    """A cached context does not keep a part's arrays alive (freed workspaces are freed)."""
    import weakref

    part, x = _Part(np.random.default_rng(6)), np.zeros(3)
    _packed(x, part, 1.0, part, 0)
    ref = weakref.ref(part.a)
    del part
    gc.collect()
    assert ref() is None
