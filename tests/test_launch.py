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


@pytest.mark.parametrize("precision", ["f32", "f64"])
@pytest.mark.parametrize("setup,controller", [("static", "paper"), ("dynamic", "herd")])
def test_simulation_equals_plain_taichi_calls(precision, setup, controller, monkeypatch):
    s = Scenario(humans=40, robots=4, T=1.5, setup=setup, controller=controller,
                 precision=precision)
    planned = Simulator(s, runs=3, seed=5).run()
    monkeypatch.setattr(launch, "ENABLED", False)
    plain = Simulator(s, runs=3, seed=5).run()
    np.testing.assert_array_equal(planned.evacuation_rate, plain.evacuation_rate)
    np.testing.assert_array_equal(planned.l2_error, plain.l2_error)
    np.testing.assert_array_equal(planned.peak_speed, plain.peak_speed)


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
    np.testing.assert_array_equal(one.ws.l2[0], three.ws.l2[2])
