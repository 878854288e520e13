"""The fast (clipped weighted pseudo-inverse) allocation against an independent KKT solve."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpstation.control.allocation import allocate_pinv_nb, make_alloc_params
from dpstation.model.thrusters import KIND_AZIMUTH, KIND_MAIN, KIND_TUNNEL, supply_vessel

P = make_alloc_params(supply_vessel())
NT, M = P.kind.shape[0], P.B.shape[1]
ARGS = (P.pinv, P.kind, P.var0, P.f_min, P.f_max)


def _used(mask: np.ndarray) -> np.ndarray:
    use = np.zeros(M, dtype=bool)
    for i in range(NT):
        if mask[i]:
            use[P.var0[i]] = True
            if P.kind[i] == KIND_AZIMUTH:
                use[P.var0[i] + 1] = True
    return use


def _kkt(tau: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """min sum (w/s^2) f^2 s.t. B f = tau over the used variables, by the KKT system."""
    use = _used(mask)
    B = P.B[:, use]
    W = np.diag(P.w[use] / P.f_scale[use] ** 2)
    n = B.shape[1]
    A = np.block([[2 * W, B.T], [B, np.zeros((3, 3))]])
    x = np.linalg.solve(A, np.concatenate([np.zeros(n), tau]))
    f = np.zeros(M)
    f[use] = x[:n]
    return f


masks = st.lists(st.sampled_from([1.0, 1.0, 1.0, 0.0]), min_size=NT, max_size=NT)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), masks)
def test_unsaturated_demand_is_met_exactly_at_least_weighted_norm(u, mask) -> None:
    mask = np.array(mask)
    use = _used(mask)
    if np.linalg.matrix_rank(P.B[:, use]) < 3:
        return  # this failure set cannot span all three DOFs (see the next test)
    f_ref = _kkt(np.array(u), mask)
    # scale the demand down until no thruster bound is hit, so clipping is inactive
    head = []
    for i in range(NT):
        v = P.var0[i]
        if P.kind[i] == KIND_AZIMUTH:
            head.append(np.hypot(f_ref[v], f_ref[v + 1]) / P.f_max[i])
        else:
            lim = P.f_max[i] if f_ref[v] >= 0 else -P.f_min[i]
            head.append(abs(f_ref[v]) / lim)
    scale = 0.9 / max(max(head), 1e-12)
    tau = np.array(u) * scale
    f = np.zeros(M)
    allocate_pinv_nb(tau, mask, *ARGS, f)
    assert np.allclose(P.B @ f, tau, rtol=1e-9, atol=1e-6)
    assert np.allclose(f, f_ref * scale, rtol=1e-7, atol=1e-6)
    assert np.all(f[~use] == 0.0)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3), masks)
def test_bounds_hold_for_any_demand(u, mask) -> None:
    mask = np.array(mask)
    tau = np.array(u) * P.tau_scale
    f = np.zeros(M)
    allocate_pinv_nb(tau, mask, *ARGS, f)
    for i in range(NT):
        v = P.var0[i]
        if mask[i] == 0.0:
            assert f[v] == 0.0
            continue
        if P.kind[i] == KIND_AZIMUTH:
            assert np.hypot(f[v], f[v + 1]) <= P.f_max[i] * (1 + 1e-12)
        else:
            assert P.f_min[i] <= f[v] <= P.f_max[i]
        if P.kind[i] == KIND_MAIN:
            assert f[v + 1] == 0.0  # rudders are not used by the fast allocation


def test_rank_deficient_set_gives_the_least_squares_demand() -> None:
    """Only the two tunnels left: sway and yaw are met, surge is not (least squares)."""
    mask = np.array([1.0 if k == KIND_TUNNEL else 0.0 for k in P.kind])
    tau = np.array([1e4, 2e4, 1e5])
    f = np.zeros(M)
    allocate_pinv_nb(tau, mask, *ARGS, f)
    got = P.B @ f
    assert got[0] == pytest.approx(0.0, abs=1e-9)
    assert got[1:] == pytest.approx(tau[1:], rel=1e-9)
