"""The fast numerical paths against the plain Taichi kernels and the NumPy reference, several seeds,
f64 tight and f32 at the bounds stated in the code:

- ∇U∗ρ by FFT (kernels/fft.py) vs the direct sum (fields.conv_gradU_kernel) and reference.conv_gradU;
- exp_neg (fields.py), the vectorisable exponential, against its stated bound;
- the vectorised pair gather (humans.pair_accel) and the one-launch KDE (fields.kde_kernel) vs the
  plain kernels (humans.pair_accel_kernel, fields.kde_weights_kernel + kde_fields_kernel) and the
  reference.
"""
import numpy as np
import pytest

from conftest import SEEDS
from taichi_evac import HumanParams, Scenario, Simulator, tables
from taichi_evac import reference as ref
from taichi_evac.controllers.paper import cells
from taichi_evac.kernels import fft as kfft
from taichi_evac.kernels import fields as kf
from taichi_evac.kernels import humans as kh

# the bound of kernels/fft.py, relative to max |∇U∗ρ|
FFT_TOL = {"f64": 1e-12, "f32": 1e-5}


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.abs(a - b).max() / np.abs(b).max()


def test_fft_size_and_split():
    assert kfft.fft_size(30) == 64 and kfft.fft_size(32) == 64 and kfft.fft_size(33) == 128
    assert kfft.fft_size(1) == 2
    for P in (2, 4, 8, 64, 128, 256):
        R1, R2 = kfft.fft_split(P)
        assert R1 * R2 == P and R1 >= R2


def test_spectrum_is_the_exact_linear_convolution():
    """Host side alone: the zero-padded circular convolution with the stored spectrum equals the
    direct sum (so the FFT path is exact up to rounding)."""
    s = Scenario()
    G = s.grid
    P = kfft.fft_size(G)
    rho = np.random.default_rng(5).random((G, G))
    spec = kfft.gradU_spectrum(tables.gradU_table(s), G)
    pad = np.zeros((P, P))
    pad[:G, :G] = rho
    c = np.fft.ifft2(np.fft.fft2(pad) * (spec[..., 0] + 1j * spec[..., 1])) * P * P
    got = np.stack([c.real[:G, :G], c.imag[:G, :G]], axis=-1)
    want = ref.conv_gradU(rho, s.human, G)
    assert _rel(got, want) < 1e-13


def _fft(rho, khat, tw, work, kidx):
    """conv_gradU_fft into a new output (planar flat rows), viewed as (B, G, G, 2)."""
    B, G = rho.shape[0], rho.shape[1]
    out = np.zeros(B * 2 * G * G, rho.dtype)
    kfft.conv_gradU_fft(rho, khat, tw, work, out, kidx)
    return cells(out, G)


def _conv_all(precision, grid, seed, B=3, scale=5.0):
    sim = Simulator(Scenario(precision=precision, humans=20, robots=2, grid=grid), runs=B, seed=0)
    ws, s = sim.ws, sim.scenario
    rng = np.random.default_rng(seed)
    ws.outputs.rho[:] = (scale * rng.random(ws.outputs.rho.shape)).astype(ws.info.dtype)
    fft_out = _fft(ws.outputs.rho, ws.paper.conv_khat, ws.paper.conv_tw, ws.paper.conv_work,
                   ws.paper.conv_kidx)
    direct = np.zeros(ws.outputs.rho.shape + (2,), ws.info.dtype)
    kf.conv_gradU_kernel(ws.outputs.rho, ws.model.gradU_tab, direct)
    refs = [ref.conv_gradU(ws.outputs.rho[b].astype(float), s.human, s.grid) for b in range(B)]
    return fft_out, direct, refs


@pytest.mark.parametrize("seed", SEEDS + (11, 12))
def test_fft_conv_matches_direct_and_reference(precision, seed):
    fft_out, direct, refs = _conv_all(precision, 30, seed)
    tol = FFT_TOL[precision]
    for b, want in enumerate(refs):
        e_ref = _rel(fft_out[b], want)
        e_dir = _rel(fft_out[b], direct[b])
        assert e_ref < tol, f"seed {seed} run {b}: FFT vs reference rel. error {e_ref:.2e} > {tol:g}"
        assert e_dir < tol, f"seed {seed} run {b}: FFT vs direct rel. error {e_dir:.2e} > {tol:g}"


@pytest.mark.parametrize("precision, grid", [
    ("f64", 8), ("f32", 8), ("f64", 17),
    # each further grid compiles the batched transforms for most of a minute a precision: in CI
    # P = 16 both ways and an odd G at P = 64 (G = 30 is every other test's), the rest slow
    pytest.param("f32", 17, marks=pytest.mark.slow),
    pytest.param("f64", 33, marks=pytest.mark.slow),
    pytest.param("f32", 33, marks=pytest.mark.slow),
], indirect=["precision"])
def test_fft_conv_other_grids(precision, grid):
    """P = 16 (4·4), 64 (8·8) with G = 17 ≥ P/4, and P = 128 (16·8)."""
    fft_out, direct, refs = _conv_all(precision, grid, seed=grid)
    for b, want in enumerate(refs):
        assert _rel(fft_out[b], want) < FFT_TOL[precision], f"grid {grid} run {b}"
        assert _rel(fft_out[b], direct[b]) < FFT_TOL[precision], f"grid {grid} run {b}"


def test_fft_conv_realistic_density(precision):
    """A KDE density of clustered humans (large dynamic range) rather than uniform noise."""
    sim = Simulator(Scenario(precision=precision, humans=200, robots=4), runs=2, seed=1)
    ws, s = sim.ws, sim.scenario
    rng = np.random.default_rng(3)
    ws.state.human_pos[:] = np.clip(0.2 + 0.05 * rng.standard_normal(ws.state.human_pos.shape), 0, 1).astype(ws.info.dtype)
    kf.estimate(ws.info, ws.model, ws.state, ws.scratch, ws.outputs)
    out = _fft(ws.outputs.rho, ws.paper.conv_khat, ws.paper.conv_tw, ws.paper.conv_work,
               ws.paper.conv_kidx)
    for b in range(2):
        want = ref.conv_gradU(ws.outputs.rho[b].astype(float), s.human, s.grid)
        assert _rel(out[b], want) < FFT_TOL[precision]


def test_fft_conv_batch_independent(precision):
    """Run b's result is bitwise the same alone or inside a batch (each thread owns its rows)."""
    fft_out, _, _ = _conv_all(precision, 30, seed=4, B=5)
    sim = Simulator(Scenario(precision=precision, humans=20, robots=2), runs=1, seed=0)
    ws = sim.ws
    ws.outputs.rho[:] = (5.0 * np.random.default_rng(4).random((5, 30, 30))).astype(ws.info.dtype)[3:4]
    one = _fft(ws.outputs.rho, ws.paper.conv_khat, ws.paper.conv_tw, ws.paper.conv_work,
               ws.paper.conv_kidx)
    assert np.array_equal(one[0], fft_out[3])


def test_fft_conv_per_run_spectrum(precision):
    """Run b is convolved with its own spectrum (ws.paper.conv_khat, conv_kidx): runs of other
    human–human forces, each against the reference with its own values, and bitwise the same as
    the run in a batch of its own."""
    from dataclasses import replace

    sim = Simulator(Scenario(precision=precision, humans=20, robots=2), runs=3, seed=0)
    ws, s = sim.ws, sim.scenario
    humans = [s.human, replace(s.human, C_r=0.05, sigma_r=0.03),
              replace(s.human, C_a=0.02, sigma_a=0.2)]
    tabs = [tables.gradU_table(replace(s, human=h)) for h in humans]
    khat, kidx = kfft.gradU_spectra(tabs, s.grid)
    assert list(kidx) == [0, 1, 2]
    ws.upload(ws.paper.conv_khat, khat)
    ws.upload(ws.paper.conv_kidx, kidx)
    ws.outputs.rho[:] = (5.0 * np.random.default_rng(8).random(ws.outputs.rho.shape)).astype(ws.info.dtype)
    out = _fft(ws.outputs.rho, ws.paper.conv_khat, ws.paper.conv_tw, ws.paper.conv_work,
               ws.paper.conv_kidx)
    for b, h in enumerate(humans):
        want = ref.conv_gradU(ws.outputs.rho[b].astype(float), h, s.grid)
        assert _rel(out[b], want) < FFT_TOL[precision], f"run {b}"
        # alone: its own spectrum at index 0, a scratch of one run
        P = kfft.fft_size(s.grid)
        own, own_idx = kfft.gradU_spectra([tabs[b]], s.grid)
        one = _fft(np.ascontiguousarray(ws.outputs.rho[b:b + 1]), own.astype(ws.info.dtype),
                   ws.paper.conv_tw, np.zeros(kfft.work_shape(1, s.grid, P), ws.info.dtype), own_idx)
        assert np.array_equal(one[0], out[b]), f"run {b}"


def test_spectra_deduplicated():
    """Equal ∇U tables share one packed spectrum; kidx maps each run to its own."""
    s = Scenario()
    from dataclasses import replace
    t0 = tables.gradU_table(s)
    t1 = tables.gradU_table(replace(s, human=replace(s.human, C_r=0.05)))
    khat, kidx = kfft.gradU_spectra([t0, t1, t0, t1, t0], s.grid)
    P = kfft.fft_size(s.grid)
    KS = kfft.layout(s.grid, P)["KS"]
    assert list(kidx) == [0, 1, 0, 1, 0] and khat.shape == kfft.khat_shape(5, P)
    assert np.array_equal(khat[:KS], kfft.pack_spectrum(kfft.gradU_spectrum(t0, s.grid)))
    assert np.array_equal(khat[KS:2 * KS], kfft.pack_spectrum(kfft.gradU_spectrum(t1, s.grid)))
    assert not khat[2 * KS:].any()


def test_paper_shapes_match_layout():
    """PaperArrays' conv_khat / conv_work shapes (strings in Dims' names) match the layout."""
    from taichi_evac.model import Dims
    for G in (1, 2, 5, 8, 17, 30, 33, 64):
        P = kfft.fft_size(G)
        d = Dims(B=3, N=1, Np=1, n=1, L=1, P=1, G=G, M=1, E=1, S=1, K=1, F=P)
        assert d.shape(kfft.KHAT_SHAPE) == kfft.khat_shape(3, P), G
        assert d.shape(kfft.WORK_SHAPE) == kfft.work_shape(3, G, P), G


def test_paper_controller_uses_fft(precision):
    """Paper.update writes the FFT convolution into ws.paper.conv."""
    sim = Simulator(Scenario(precision=precision, humans=50, robots=4), runs=2, seed=2)
    sim.step(1)
    ws, s = sim.ws, sim.scenario
    for b in range(2):
        want = ref.conv_gradU(ws.outputs.rho[b].astype(float), s.human, s.grid)
        assert _rel(cells(ws.paper.conv, s.grid)[b], want) < FFT_TOL[precision]


# ----------------------------------------------------------------------------- exp_neg
def test_exp_neg_bound(precision):
    """|exp_neg(x) - e^x| <= (4 + 2|x|) u e^x on [x_min, 0]; 0 below x_min (fields.exp_neg)."""
    dt = np.float32 if precision == "f32" else np.float64
    u = np.finfo(dt).eps / 2
    x_min = -87.0 if precision == "f32" else -708.0
    x = np.concatenate([-np.linspace(0.0, 30.0, 300001), -np.logspace(-10, np.log10(-x_min), 20001),
                        [0.0, -0.5, -1e-30, x_min]]).astype(dt)
    x = x[x >= x_min]
    y = np.zeros_like(x)
    kf.exp_neg_kernel(x, y)
    exact = np.exp(x.astype(np.float64))
    ratio = np.abs(y / exact - 1.0) / ((4 + 2 * np.abs(x.astype(np.float64))) * u)
    worst = int(np.argmax(ratio))
    assert ratio[worst] <= 1.0, f"x = {x[worst]!r}: error {ratio[worst]:.2f} x the bound"
    below = np.array([x_min - 0.5, -1e4, -np.inf], dt)
    yb = np.zeros_like(below)
    kf.exp_neg_kernel(below, yb)
    assert np.all(yb == 0.0)


# ----------------------------------------------------------------------------- pair forces, KDE
def _random_sim(precision, seed, N=97, B=3):
    """N not a multiple of the KDE chunk, so the padded tails are exercised."""
    sim = Simulator(Scenario(precision=precision, humans=N, robots=3), runs=B, seed=0)
    ws = sim.ws
    rng = np.random.default_rng(seed)
    ws.state.human_pos[:] = rng.random(ws.state.human_pos.shape).astype(ws.info.dtype)
    ws.state.human_vel[:] = (0.1 * rng.standard_normal(ws.state.human_vel.shape)).astype(ws.info.dtype)
    ws.state.human_pos[0, 1] = ws.state.human_pos[0, 0]  # a coincident pair: no force between them
    return sim


@pytest.mark.parametrize("seed", SEEDS)
def test_fast_pair_gather(precision, seed):
    sim = _random_sim(precision, seed)
    ws, s = sim.ws, sim.scenario
    fast = np.zeros_like(ws.state.human_pos)
    plain = np.zeros_like(ws.state.human_pos)
    kh.pair_accel(ws.info, ws.model, ws.state, ws.scratch, fast)
    kh.pair_accel_kernel(ws.state.human_pos, s.human.C_r, s.human.sigma_r, s.human.C_a, s.human.sigma_a,
                         plain)
    tol = {"f64": 1e-13, "f32": 1e-5}[precision]
    for b in range(ws.info.dims.B):
        want = ref.pair_accel(ws.state.human_pos[b].astype(float), s.human)
        assert _rel(fast[b], want) < tol, f"seed {seed} run {b}: vs reference"
        assert _rel(fast[b], plain[b]) < tol, f"seed {seed} run {b}: vs pair_accel_kernel"
    assert np.isfinite(fast).all()


@pytest.mark.parametrize("N", [1, 31, 33, 64])
@pytest.mark.parametrize("sigmas", [(0.1, 0.2), (0.1, 0.35), (3000.0, 6000.0)])
def test_blocked_pair_loop_sizes_and_paths(precision, N, sigmas):
    """Every block shape (one human, a partial block, a block and one, whole blocks), both the
    one- and the two-exponential paths, and ranges so long that the padding humans at FAR would
    not vanish by themselves (the mask must remove them)."""
    sr, sa = sigmas
    hp = HumanParams(sigma_r=sr, sigma_a=sa)
    sim = Simulator(Scenario(precision=precision, humans=N, robots=1, controller="none",
                             human=hp), runs=2, seed=0)
    ws = sim.ws
    ws.state.human_pos[:] = np.random.default_rng(N).random(ws.state.human_pos.shape).astype(ws.info.dtype)
    out = np.zeros_like(ws.state.human_pos)
    kh.pair_accel(ws.info, ws.model, ws.state, ws.scratch, out)
    if N == 1:  # alone: no force at all
        assert np.all(out == 0)
        return
    tol = {"f64": 1e-12, "f32": 2e-5}[precision]
    for b in range(ws.info.dims.B):
        want = ref.pair_accel(ws.state.human_pos[b].astype(float), hp)
        assert _rel(out[b], want) < tol, f"N {N} sigmas {sigmas} run {b}"


@pytest.mark.parametrize("seed", SEEDS)
def test_fast_kde(precision, seed):
    sim = _random_sim(precision, seed)
    ws, s = sim.ws, sim.scenario
    est = s.estimator
    kf.estimate(ws.info, ws.model, ws.state, ws.scratch, ws.outputs)
    N, G = s.humans, s.grid
    Np = ws.scratch.human_x.shape[0] // ws.info.dims.B
    assert Np % kf.KDE_CHUNK == 0 and Np % kh.PAIR_BLOCK == 0 and Np >= N
    for name in ("kde_wx", "kde_wy"):
        rows = getattr(ws.scratch, name).reshape(ws.info.dims.B, G, Np)
        assert np.all(rows[:, :, N:] == 0), f"{name}: padded tail not zero"
    wx = np.zeros((ws.info.dims.B, N, G), ws.info.dtype)
    wy = np.zeros_like(wx)
    rho = np.zeros_like(ws.outputs.rho)
    u = np.zeros_like(ws.outputs.u)
    kf.kde_weights_kernel(ws.state.human_pos, est.bandwidth, wx, wy)
    kf.kde_fields_kernel(wx, wy, ws.state.human_vel, est.bandwidth, est.velocity_eps, rho, u)
    tol = {"f64": 1e-13, "f32": 1e-5}[precision]
    for b in range(ws.info.dims.B):
        r_ref, u_ref = ref.kde(ws.state.human_pos[b].astype(float), ws.state.human_vel[b].astype(float), G,
                               est.bandwidth, est.velocity_eps)
        assert _rel(ws.outputs.rho[b], r_ref) < tol and _rel(ws.outputs.u[b], u_ref) < tol, f"seed {seed} run {b}"
        assert _rel(ws.outputs.rho[b], rho[b]) < tol and _rel(ws.outputs.u[b], u[b]) < tol, f"seed {seed} run {b}"
