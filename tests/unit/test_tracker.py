"""Wave-frequency tracker, Algorithm 6.1, on synthetic vessel motion."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import cont2discrete, dlsim, lfilter

from dpstation.environment.waves import discrete_wave_model, wave_spectrum_params
from dpstation.signal import tracker as tr

DT = 0.05
M_SURGE = 5.3122e6  # Eq. (B.3)
D_SURGE = 5.0242e4
K_WAVE = 3.0e5  # wave force per unit spectrum output [N]


def wave_force(hs: float, w0: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """JONSWAP wave force, Eq. (2.1), exactly discretised."""
    lam, sigma = wave_spectrum_params(hs, w0, 3.3)
    phi, chol, c = discrete_wave_model(lam, w0, sigma, DT)
    _, y, _ = dlsim((phi, chol, c[None, :], np.zeros((1, 2)), DT), rng.standard_normal((n, 2)))
    return K_WAVE * y[:, 0]


def vessel_position(force: np.ndarray, m: float = M_SURGE, d: float = D_SURGE) -> np.ndarray:
    """m x'' + d x' = F - Kp x - Kd x' (PD station keeping), ZOH-discretised."""
    kp, kd = 0.01 * m, 0.3 * m
    b, a, _ = cont2discrete(([1.0], [m, d + kd, kp]), DT, method="zoh")
    return lfilter(np.ravel(b), a, force)


def ice_force(t: np.ndarray, rng: np.random.Generator, t_on: float = 200.0,
              t_off: float = 400.0) -> np.ndarray:
    """Slowly varying ice load: offset 4e5 N + band-limited noise (std 2e5 N, 0.05 rad/s)."""
    a = np.exp(-0.05 * DT)
    g = lfilter([1.0], [1.0, -a], rng.standard_normal(t.size) * np.sqrt(1 - a * a) * 2e5)
    return np.where((t >= t_on) & (t < t_off), 4e5 + g, 0.0)


def _seed(w0: float, hs: float) -> int:
    return int(round(1000 * w0)) * 100 + int(hs)


W0S = (0.4, 0.6, 0.8, 1.0, 1.2)
HSS = (1.0, 4.0, 8.0)

# Cells measured to miss the requirement with the default tracker (see
# docs/wave_filter.md, "Measured"): strict xfail so a fix shows up as XPASS.
CFG: dict = {}
CONVERGE_FAILS: set[tuple[float, float]] = {
    (0.4, 1.0), (0.4, 4.0), (0.4, 8.0), (0.6, 8.0), (0.8, 8.0), (1.0, 4.0), (1.0, 8.0),
    (1.2, 1.0), (1.2, 4.0), (1.2, 8.0),
}
ICE_FAILS: set[tuple[float, float]] = {
    (0.4, 1.0), (0.4, 4.0), (0.4, 8.0), (0.8, 1.0), (0.8, 4.0), (0.8, 8.0), (1.0, 1.0),
    (1.0, 4.0), (1.0, 8.0), (1.2, 1.0), (1.2, 4.0), (1.2, 8.0),
}


def _grid(fails):
    return [
        pytest.param(w0, hs, marks=pytest.mark.xfail(strict=True, raises=AssertionError,
                                                    reason="docs/wave_filter.md"))
        if (w0, hs) in fails else (w0, hs)
        for w0 in W0S for hs in HSS
    ]


def run_case(w0: float, hs: float, ice: bool, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(_seed(w0, hs))
    t = np.arange(int(round(t_end / DT))) * DT
    force = wave_force(hs, w0, t.size, rng)
    if ice:
        force = force + ice_force(t, rng)
    om = tr.tracker_run(tr.make_tracker_cfg(**CFG), vessel_position(force), DT)
    return t, om


@pytest.mark.parametrize(("w0", "hs"), _grid(CONVERGE_FAILS))
def test_converges_within_5_percent_in_200_s(w0, hs):
    t, om = run_case(w0, hs, ice=False, t_end=400.0)
    err = np.abs(om[t >= 200.0] / w0 - 1.0)
    assert err.max() < 0.05


@pytest.mark.parametrize(("w0", "hs"), _grid(ICE_FAILS))
def test_holds_within_10_percent_under_varying_ice(w0, hs):
    t, om = run_case(w0, hs, ice=True, t_end=500.0)
    err = np.abs(om[t >= 200.0] / w0 - 1.0)
    assert err.max() < 0.10


# ---- deterministic behaviour ------------------------------------------------------------


def _run_sine(w: float, t_end: float, cfg=None, offset: float = 0.0):
    cfg = tr.make_tracker_cfg() if cfg is None else cfg
    t = np.arange(int(round(t_end / DT))) * DT
    return t, tr.tracker_run(cfg, offset + 0.5 * np.sin(w * t), DT)


@pytest.mark.parametrize("w", [0.35, 0.7, 1.25])
def test_pure_sine_is_tracked_exactly(w):
    """A sinusoid's half period is pi / w; only the sample grid limits the estimate."""
    t, om = _run_sine(w, 300.0, offset=20.0)
    # A half period is quantised to the step: relative error <= dt / (pi / w).
    assert abs(om[-1] / w - 1.0) <= DT * w / np.pi


def test_before_first_estimate_returns_w_init_and_flag():
    cfg = tr.make_tracker_cfg(w_init=0.77)
    state = tr.tracker_init(cfg)
    assert not tr.tracker_initialised(state)
    t = np.arange(4000) * DT
    x = np.sin(0.9 * t)
    assert tr.tracker_step(state, cfg, x[0], t[0], DT) == 0.77
    seen = []
    for k in range(1, t.size):
        om = tr.tracker_step(state, cfg, x[k], t[k], DT)
        seen.append((tr.tracker_initialised(state), om))
    first = next(i for i, (ok, _) in enumerate(seen) if ok)
    assert all(om == 0.77 for _, om in seen[:first])
    # The first estimate needs three sign changes of the derivative: under two
    # periods (the high-pass start-up transient included).
    assert t[first + 1] < 2 * (2 * np.pi / 0.9)


def test_output_saturated_to_wave_band():
    cfg = tr.make_tracker_cfg(reject=False)  # literal step 6: clip
    for w, lo_hi in [(0.15, 0.3), (2.5, 1.3)]:
        _, om = _run_sine(w, 300.0, cfg=cfg)
        assert om[-1] == lo_hi
    _, om = _run_sine(2.5, 300.0)  # default: discarded, w_init kept
    assert om[-1] == tr.make_tracker_cfg()[tr.C_W_INIT]


def test_smoother_schedules():
    for t_decay in (0.0, 300.0):
        cfg = tr.make_tracker_cfg(t_decay=t_decay)
        taus = np.linspace(0.0, 5000.0, 1001)
        w = np.array([tr.smoother_cutoff(cfg, x) for x in taus])
        assert w[0] == cfg[tr.C_W_LP_START]
        assert w[-1] == cfg[tr.C_W_LP_END]
        assert np.all(np.diff(w) <= 0.0)
    cfg = tr.make_tracker_cfg(t_decay=300.0)
    np.testing.assert_allclose(tr.smoother_cutoff(cfg, 150.0), np.sqrt(0.1 * 0.001))


def test_reset_follows_a_sea_state_change():
    """Without reset the late smoother is slow; a periodic reset re-converges quickly."""
    t = np.arange(int(3000.0 / DT)) * DT
    x = np.where(t < 1500.0, np.sin(0.5 * t), np.sin(1.0 * t))
    no_reset = tr.tracker_run(tr.make_tracker_cfg(), x, DT)
    reset = tr.tracker_run(tr.make_tracker_cfg(reset_period=300.0), x, DT)
    assert abs(no_reset[-1] - 1.0) > 0.05
    assert abs(reset[-1] - 1.0) < 0.01


# ---- force (disturbance-estimate) input: building blocks --------------------------------
# The requirement grid is NOT yet met with source="force" (docs/wave_filter.md, "Force
# input"); these tests pin the maths the estimator rests on.


@pytest.mark.parametrize("w0", [0.4, 0.8, 1.2])
def test_energy_ratio_is_w0_without_prefilter(w0):
    """Rice for Eq. (2.1): E[u^2] / E[(u/s)^2] = w0^2 exactly (P = 1)."""
    r = tr.energy_ratio_frequency(w0, w_hp=1e-6, w_noise=1e6)
    np.testing.assert_allclose(r, w0, rtol=2e-3)


def test_bias_table_inverts():
    cfg = tr.make_tracker_cfg(source="force")
    for w0 in (0.35, 0.6, 1.1):
        r = tr.energy_ratio_frequency(w0, cfg[tr.C_W_HP], cfg[tr.C_W_NOISE])[0]
        np.testing.assert_allclose(tr.invert_ratio(cfg, r), w0, rtol=2e-3)


@pytest.mark.parametrize("w0", [0.4, 0.8, 1.2])
def test_force_input_is_unbiased_on_a_long_record(w0):
    """4000 s of Eq. (2.1) force, detector off: the bias-corrected ratio is within 3 %."""
    rng = np.random.default_rng(_seed(w0, 4.0))
    t = np.arange(int(4000.0 / DT)) * DT
    u = wave_force(4.0, w0, t.size, rng)
    om = tr.tracker_run(tr.make_tracker_cfg(source="force", det_ratio=1e9), u, DT)
    assert abs(om[-1] / w0 - 1.0) < 0.03


def test_a_negative_hysteresis_is_refused():
    with pytest.raises(ValueError, match="hyst"):
        tr.make_tracker_cfg(hyst=-0.1)
