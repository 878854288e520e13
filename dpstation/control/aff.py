"""Disturbance rejection by acceleration feedforward (AFF) and acceleration feedback.

AFF, Section 4.2.1, Eq. (4.2) in the IMU form (7.1):

    tau_FF(t) = M_bar a(t - delta) + D_bar nu(t - delta) - tau(t - delta)
    tau       = tau_PID - tau_FF                                        (4.1)

where ``a = [u_dot, v_dot, 0]``: the IMU measures linear accelerations only, so
the yaw row of (7.1) carries no inertia term. ``M_bar = mass_factor * M`` and
``D_bar = damping_factor * D`` model the "AFF w/ error" case (0.75 and 0.9);
``diagonal = True`` keeps only the diagonals (the MT simulator's form, Eq. (7.1)
of Section 7.2).

Acceleration feedback of Chapter 3: ``tau_AFB = -K_m h(s) a`` with ``h`` one of

* constant gain (3.3)/(3.14): h = 1, K_m any 3x3 with a zero yaw column (3.15);
* low-pass (3.8): h = 1 / (T_m s + 1);
* notch (3.11): h = (s^2 + w_n^2) / (s^2 + 2 zeta w_n s + w_n^2);
* inertia reshaping (3.17): K_m = [[X_udot + dK11, 0, 0], [0, Y_vdot + dK22, 0],
  [0, N_vdot - Y_rdot, 0]], which makes H = M + K_m symmetric (3.18).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import bilinear

IMU_ACCEL_MASK = np.array([1.0, 1.0, 0.0])  # no yaw acceleration from the IMU


@dataclass(frozen=True)
class AFFConfig:
    """Acceleration feedforward of (4.2)/(7.1)."""

    enabled: bool = False
    delay: float = 0.1
    mass_factor: float = 1.0
    damping_factor: float = 1.0
    diagonal: bool = False

    def matrices(self, M: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M_bar, D_bar) as used in (7.1); M_bar's yaw column is dropped by the IMU mask."""
        m_bar = self.mass_factor * np.asarray(M, dtype=float)
        d_bar = self.damping_factor * np.asarray(D, dtype=float)
        if self.diagonal:
            m_bar, d_bar = np.diag(np.diag(m_bar)), np.diag(np.diag(d_bar))
        return m_bar * IMU_ACCEL_MASK[None, :], d_bar


@dataclass(frozen=True)
class AFBConfig:
    """Acceleration feedback of Chapter 3: ``tau_AFB = -K_m h(s) a``.

    ``kind``: "none", "constant", "lowpass" (3.8), "notch" (3.11) or "reshape" (3.17).
    ``gain`` is the diagonal of K_m [kg, kg, kg m] for constant/lowpass/notch; for
    "reshape" K_m follows (3.17) from the added-mass derivatives and ``delta_k``.
    """

    kind: str = "none"
    gain: tuple[float, float, float] = (0.0, 0.0, 0.0)
    t_m: float = 5.0
    w_n: float = 1.1
    zeta: float = 0.2
    # (3.17): hydrodynamic derivatives X_udot, Y_vdot, Y_rdot, N_vdot (added mass, negative)
    added_mass: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    delta_k: tuple[float, float] = (0.0, 0.0)

    KINDS = ("none", "constant", "lowpass", "notch", "reshape")

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"afb.kind must be one of {self.KINDS}, got {self.kind!r}")

    def k_m(self) -> np.ndarray:
        """The 3x3 gain K_m (3.15); yaw column zero (no yaw acceleration)."""
        if self.kind == "none":
            return np.zeros((3, 3))
        if self.kind == "reshape":
            x_ud, y_vd, y_rd, n_vd = self.added_mass
            return np.array(
                [
                    [x_ud + self.delta_k[0], 0.0, 0.0],
                    [0.0, y_vd + self.delta_k[1], 0.0],
                    [0.0, n_vd - y_rd, 0.0],
                ]
            )
        return np.diag(self.gain) * IMU_ACCEL_MASK[None, :]

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        """Normalised h(s) (K_m factored out) as (num, den) in s, highest power first."""
        if self.kind == "lowpass":
            return np.array([1.0]), np.array([self.t_m, 1.0])
        if self.kind == "notch":
            w, z = self.w_n, self.zeta
            return np.array([1.0, 0.0, w * w]), np.array([1.0, 2.0 * z * w, w * w])
        return np.array([1.0]), np.array([1.0])

    def biquad(self, dt: float) -> np.ndarray:
        """Tustin discretisation of h(s) (pre-warped at w_n for the notch) as [b0,b1,b2,a1,a2]."""
        num, den = self.transfer_function()
        return tf_to_biquad(num, den, dt, self.w_n if self.kind == "notch" else None)


def tf_to_biquad(num, den, dt: float, w_warp: float | None = None) -> np.ndarray:
    """Bilinear transform of a TF of order <= 2 to biquad coefficients [b0, b1, b2, a1, a2].

    With ``w_warp`` the frequency axis is pre-warped so the discrete filter matches
    the continuous one exactly at ``w_warp``.
    """
    fs = 1.0 / dt
    if w_warp is not None and w_warp > 0:
        # Pre-warp: s -> s * (w / tan(w dt / 2)) * dt / 2, i.e. use an equivalent fs.
        fs = w_warp / (2.0 * np.tan(w_warp * dt / 2.0))
    b, a = bilinear(np.atleast_1d(num), np.atleast_1d(den), fs=fs)
    b = np.concatenate([b, np.zeros(3 - len(b))])
    a = np.concatenate([a, np.zeros(3 - len(a))])
    return np.array([b[0], b[1], b[2], a[1], a[2]]) / a[0]
