import numpy as np
import pytest

from taichi_evac import runtime

SEEDS = (0, 1, 2)
# Tolerances per dtype: f64 compares to round-off, f32 to its ~1e-7 epsilon times the
# conditioning of each quantity (sums over a few hundred terms).
TOL = {"f64": dict(rtol=1e-9, atol=1e-11), "f32": dict(rtol=2e-4, atol=2e-5)}


@pytest.fixture(params=["f64", "f32"], scope="module")
def precision(request):
    """Runs the module's tests once per precision (Taichi's float type is process-wide)."""
    runtime.ensure("cpu", request.param)
    return request.param


def dtype_of(precision):
    return np.float32 if precision == "f32" else np.float64


def close(actual, expected, precision, scale=1.0, what=""):
    """assert_allclose with the dtype's tolerance; atol scaled by the quantity's magnitude."""
    tol = TOL[precision]
    np.testing.assert_allclose(np.asarray(actual, float), np.asarray(expected, float),
                               rtol=tol["rtol"], atol=tol["atol"] * scale, err_msg=what)
