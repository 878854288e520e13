"""Wave-filter building blocks against scipy.signal and the closed forms of Chapter 6."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal as ss
from hypothesis import given, settings
from hypothesis import strategies as st

from dpstation.signal import filters as f

DT = 0.05


def _scipy_tustin(num, den, dt, w_warp):
    """Independent reference: scipy.signal.bilinear with the pre-warped sample rate."""
    k = w_warp / np.tan(0.5 * w_warp * dt)
    b, a = ss.bilinear(num, den, fs=k / 2.0)
    b = np.atleast_1d(b) / a[0]
    a = np.atleast_1d(a) / a[0]
    b = np.pad(b, (0, 3 - b.size))
    a = np.pad(a, (0, 3 - a.size))
    return np.array([b[0], b[1], b[2], a[1], a[2]])


def _sos(c):
    c = np.atleast_2d(c)
    return np.column_stack([c[:, :3], np.ones(len(c)), c[:, 3:]])


# ---- continuous prototypes -----------------------------------------------------------


def test_prototypes_closed_forms():
    w = np.logspace(-3, 1, 200)
    s = 1j * w
    wn, q, z = 0.3, 1.0, 0.1
    np.testing.assert_allclose(f.tf_response(*f.lowpass1(0.2), w), 1 / (1 + s / 0.2))
    np.testing.assert_allclose(f.tf_response(*f.highpass1(0.3), w), s / (s + 0.3))
    np.testing.assert_allclose(
        f.tf_response(*f.notch_n1(wn, q), w), (s**2 + wn**2) / (s**2 + wn / q * s + wn**2)
    )
    np.testing.assert_allclose(
        f.tf_response(*f.notch_n2(wn, 0.2), w), (s**2 + 0.4 * wn * s + wn**2) / (s + wn) ** 2
    )
    np.testing.assert_allclose(
        f.tf_response(*f.notch_n3(wn, z, q), w),
        (s**2 + 2 * z * wn * s + wn**2) / (s**2 + wn / q * s + wn**2),
    )
    np.testing.assert_allclose(f.tf_response(*f.afb_lowpass(10.0, 5.0), w), 10 / (5 * s + 1))
    np.testing.assert_allclose(
        f.tf_response(*f.afb_notch(10.0, 0.2, 0.2), w),
        10 * (s**2 + 0.04) / (s**2 + 0.08 * s + 0.04),
    )


def test_prototypes_match_scipy_freqs_and_special_cases():
    w = np.logspace(-2, 1, 50)
    for num, den in [f.notch_n3(0.5, 0.15, 1.0), f.lowpass1(0.1), f.afb_notch(3.0, 1.1, 0.3)]:
        _, h = ss.freqs(num, den, worN=w)
        np.testing.assert_allclose(f.tf_response(num, den, w), h, rtol=1e-12)
    # h_n3 contains h_n1 (zeta = 0) and h_n2 (Q = 1/2), Section 6.1.2.
    for a, b in [(f.notch_n3(0.3, 0.0, 1.0), f.notch_n1(0.3, 1.0)),
                 (f.notch_n3(0.3, 0.2, 0.5), f.notch_n2(0.3, 0.2))]:
        np.testing.assert_allclose(a[0], b[0])
        np.testing.assert_allclose(a[1], b[1])
    # Gain at the notch: 0 for h_n1, 2 zeta Q for h_n3.
    assert abs(f.tf_response(*f.notch_n1(0.3, 1.0), np.array([0.3]))[0]) < 1e-12
    np.testing.assert_allclose(abs(f.tf_response(*f.notch_n3(0.3, 0.1, 1.0), [0.3])), 0.2)


def test_cascade_is_product_of_sections():
    ws = (0.3, 0.5, 0.83)
    secs = f.notch_cascade(ws, 0.15, 1.0)
    w = np.logspace(-2, 1, 80)
    expect = np.prod([f.tf_response(*f.notch_n3(wi, 0.15, 1.0), w) for wi in ws], axis=0)
    np.testing.assert_allclose(f.cascade_response(secs, w), expect)
    num = np.polymul(np.polymul(secs[0][0], secs[1][0]), secs[2][0])
    den = np.polymul(np.polymul(secs[0][1], secs[1][1]), secs[2][1])
    _, h = ss.freqs(num, den, worN=w)
    np.testing.assert_allclose(f.cascade_response(secs, w), h, rtol=1e-10)
    with pytest.raises(ValueError):
        f.notch_cascade(ws, (0.1, 0.2), 1.0)


# ---- discretisation -------------------------------------------------------------------

w_st = st.floats(0.05, 3.0)
dt_st = st.sampled_from([0.01, 0.05, 0.1, 0.2])


@settings(max_examples=60, deadline=None)
@given(w=w_st, zeta=st.floats(0.0, 1.0), q=st.floats(0.2, 5.0), dt=dt_st)
def test_notch_coeffs_equal_scipy_bilinear(w, zeta, q, dt):
    c = np.empty(5)
    f.notch_coeffs(w, zeta, q, dt, c)
    np.testing.assert_allclose(c, _scipy_tustin(*f.notch_n3(w, zeta, q), dt, w), atol=1e-12)
    np.testing.assert_allclose(
        c, f.biquad_coeffs_from_tf(*f.notch_n3(w, zeta, q), dt, w), atol=1e-12
    )
    # Pre-warping: the discrete gain at w equals the continuous one (2 zeta Q).
    np.testing.assert_allclose(abs(f.freq_response(c, dt, np.array([w]))[0]), 2 * zeta * q,
                               atol=1e-7)  # cancellation near z = 1


@settings(max_examples=40, deadline=None)
@given(w=w_st, dt=dt_st)
def test_first_order_coeffs_equal_scipy_bilinear(w, dt):
    c = np.empty(5)
    f.lowpass1_coeffs(w, dt, c)
    np.testing.assert_allclose(c, _scipy_tustin(*f.lowpass1(w), dt, w), atol=1e-12)
    np.testing.assert_allclose(c, f.biquad_coeffs_from_tf(*f.lowpass1(w), dt, w), atol=1e-12)
    assert c[2] == 0.0 and c[4] == 0.0
    np.testing.assert_allclose(abs(f.freq_response(c, dt, np.array([w]))), 2**-0.5)
    f.highpass1_coeffs(w, dt, c)
    np.testing.assert_allclose(c, _scipy_tustin(*f.highpass1(w), dt, w), atol=1e-12)
    np.testing.assert_allclose(abs(f.freq_response(c, dt, np.array([w]))), 2**-0.5)


def test_freq_response_matches_freqz_and_identity():
    c = np.empty((2, 5))
    f.notch_coeffs(0.8, 0.1, 1.0, DT, c[0])
    f.lowpass1_coeffs(0.3, DT, c[1])
    w = np.linspace(0.01, 0.99 * np.pi / DT, 300)
    _, h = ss.sosfreqz(_sos(c), worN=w * DT)
    np.testing.assert_allclose(f.freq_response(c, DT, w), h, rtol=1e-10, atol=1e-12)
    # Close to the continuous prototype well below Nyquist.
    wl = np.logspace(-2, 0, 40)
    h_c = f.tf_response(*f.notch_n3(0.8, 0.1, 1.0), wl) * f.tf_response(*f.lowpass1(0.3), wl)
    np.testing.assert_allclose(f.freq_response(c, DT, wl), h_c, atol=2e-3)
    ident = np.empty(5)
    f.identity_coeffs(ident)
    np.testing.assert_array_equal(f.freq_response(ident, DT, w), np.ones_like(w))


def test_biquad_coeffs_from_tf_rejects_improper():
    with pytest.raises(ValueError):
        f.biquad_coeffs_from_tf([1.0, 0.0, 0.0, 1.0], [1.0, 1.0, 1.0, 1.0], DT)
    with pytest.raises(ValueError):
        f.biquad_coeffs_from_tf([1.0, 0.0], [1.0], DT)


# ---- streaming ------------------------------------------------------------------------


def _stable_biquads(draw_real, k):
    """k stable biquads from poles inside the unit circle, zeros anywhere."""
    rng = np.random.default_rng(draw_real)
    c = np.empty((k, 5))
    for i in range(k):
        r, th = rng.uniform(0.0, 0.98), rng.uniform(0.0, np.pi)
        c[i, 3], c[i, 4] = -2 * r * np.cos(th), r * r
        c[i, :3] = rng.normal(size=3)
    return c


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), k=st.integers(1, 3), n=st.integers(1, 4),
       t_len=st.integers(1, 300))
def test_sosfilt_stream_equals_scipy_and_single_steps(seed, k, n, t_len):
    rng = np.random.default_rng(seed)
    c = _stable_biquads(seed, k)
    x = rng.normal(size=(n, t_len))
    z0 = rng.normal(size=(n, k, 2))
    y, z = f.sosfilt_stream(c, x, z0)
    for i in range(n):
        yr, zr = ss.sosfilt(_sos(c), x[i], zi=z0[i])
        np.testing.assert_allclose(y[i], yr, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(z[i], zr, rtol=1e-9, atol=1e-9)
    # Batched == single-step loop, bit for bit.
    for i in range(n):
        zi = z0[i].copy()
        ys = np.array([f.sos_step(c, zi, xv) for xv in x[i]])
        np.testing.assert_array_equal(y[i], ys)
        np.testing.assert_array_equal(z[i], zi)
    # Chunked == one shot, bit for bit.
    cut = t_len // 2
    y1, z1 = f.sosfilt_stream(c, x[:, :cut], z0)
    y2, z2 = f.sosfilt_stream(c, x[:, cut:], z1)
    np.testing.assert_array_equal(np.concatenate([y1, y2], axis=1), y)
    np.testing.assert_array_equal(z2, z)


def test_biquad_step_single_channel_and_steady_state():
    c = np.empty(5)
    f.notch_coeffs(0.6, 0.1, 1.0, DT, c)
    x = np.random.default_rng(1).normal(size=500)
    y, _ = f.sosfilt_stream(c, x)
    np.testing.assert_allclose(y, ss.lfilter(c[:3], np.r_[1.0, c[3:]], x), atol=1e-12)
    z = np.zeros(2)
    f.biquad_steady_state(c, 7.0, z)
    out = [f.biquad_step(c, z, 7.0) for _ in range(50)]
    np.testing.assert_allclose(out, 7.0, rtol=1e-12)  # notch DC gain 1, no transient


# ---- time-varying notch ---------------------------------------------------------------


def test_notch_tv_fixed_frequency_equals_tustin_biquad():
    x = np.random.default_rng(2).normal(size=2000)
    for w, z, q in [(0.8, 0.1, 1.0), (0.3, 0.0, 1.0), (1.2, 0.2, 0.5), (0.5, 0.15, 3.0)]:
        ref = ss.lfilter(*ss.bilinear(*f.notch_n3(w, z, q), fs=w / np.tan(w * DT / 2) / 2), x)
        s = np.zeros(2)
        y = np.array([f.notch_tv_step(w, z, q, DT, s, xv) for xv in x])
        np.testing.assert_allclose(y, ref, atol=1e-10)


def _ramp_run(step_fn, w_of_t, x):
    out = np.empty_like(x)
    for k in range(x.size):
        out[k] = step_fn(w_of_t[k], x[k])
    return out


def test_notch_tv_ramp_has_no_spike():
    """Slow notch-frequency ramp on a position-like signal (large offset + slow motion).

    The passband content (offset and 0.02 rad/s motion) must come through the
    retuned notch as it does through a fixed notch: the difference stays at the
    size of the fixed notch's own passband error, not the size of the offset
    times the coefficient change (which is what a naive per-step DF2T
    coefficient swap produces).
    """
    t = np.arange(0.0, 400.0, DT)
    x = 50.0 + 2.0 * np.sin(0.02 * t)
    w = np.interp(t, [0.0, 100.0, 300.0, 400.0], [0.5, 0.5, 1.1, 1.1])
    zeta, q = 0.1, 1.0
    s = np.zeros(2)
    f.notch_tv_steady_state(x[0], s)
    y_tv = _ramp_run(lambda wk, xk: f.notch_tv_step(wk, zeta, q, DT, s, xk), w, x)

    c = np.empty(5)
    f.notch_coeffs(0.5, zeta, q, DT, c)
    z = np.zeros(2)
    f.biquad_steady_state(c, x[0], z)
    y_fixed = np.array([f.biquad_step(c, z, xk) for xk in x])
    # The fixed notch's own deviation from its input (passband phase/gain error).
    own = np.abs(y_fixed - x).max()
    dev_tv = np.abs(y_tv - y_fixed).max()
    assert dev_tv <= own

    # Naive retune of DF2T coefficients every step: visibly worse.
    z = np.zeros(2)
    f.biquad_steady_state(c, x[0], z)

    def naive(wk, xk):
        f.notch_coeffs(wk, zeta, q, DT, c)
        return f.biquad_step(c, z, xk)

    y_naive = _ramp_run(naive, w, x)
    assert np.abs(y_naive - y_fixed).max() > 10.0 * dev_tv


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_notch_tv_random_frequency_stream_is_bounded(seed):
    """Random retuning within the wave band never amplifies a bounded input unboundedly.

    Bound: |y| <= |x| + |2(R - zeta)| |bp|, and the TPT band-pass state of a
    passive structure stays below the input bound times the peak band-pass gain
    of the slowest and fastest settings; we check a conservative 10x margin.
    """
    rng = np.random.default_rng(seed)
    n = 3000
    x = rng.uniform(-1.0, 1.0, n)
    w = rng.uniform(0.3, 1.3, n)
    s = np.zeros(2)
    y = np.array([f.notch_tv_step(w[k], 0.1, 1.0, DT, s, x[k]) for k in range(n)])
    assert np.all(np.isfinite(y))
    assert np.abs(y).max() < 10.0


def test_filter_figures_written(tmp_path):
    from dpstation.reports.filters import inverted_jonswap, write_filter_figures

    paths = write_filter_figures(tmp_path)
    assert len(paths) == 3
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The inverted spectrum has its minimum, 1 / sigma, at the modal frequency.
    from dpstation.environment.waves import wave_spectrum_params

    w = np.array([0.3])
    np.testing.assert_allclose(inverted_jonswap(w), 1.0 / wave_spectrum_params(4.8, 0.3)[1])


def test_notch_with_shared_gain_equals_notch_tv_step_bitwise():
    # the kernel computes tan(w dt / 2) once per DOF and runs five notches with it
    import math

    from dpstation.signal.filters import notch_tv_step, notch_tv_step_g

    rng = np.random.default_rng(5)
    s1, s2 = np.zeros(2), np.zeros(2)
    for k in range(2000):
        w = 0.5 + 0.6 * np.sin(0.001 * k)
        x = rng.normal()
        y1 = notch_tv_step(w, 0.1, 1.0, 0.05, s1, x)
        y2 = notch_tv_step_g(math.tan(0.5 * w * 0.05), 0.1, 1.0, s2, 0, x)
        assert y1 == y2
    assert np.array_equal(s1, s2)
