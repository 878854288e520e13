"""Figures of the case study: deviations and thrust of all strategies (Figs. 7.1.3-7.1.12).

Plots go to files through matplotlib's Agg backend; nothing here opens a window.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dpstation.sim.kernel import LOG_COLUMNS  # noqa: E402

_IDX = {c: i for i, c in enumerate(LOG_COLUMNS)}


def _col(log: np.ndarray, name: str) -> np.ndarray:
    return log[:, _IDX[name]]


def _three_panels(logs: dict[str, np.ndarray], series, labels: tuple[str, str, str],
                  path: str | Path, title: str) -> Path:
    """One panel per DOF, one line per strategy; ``series(log) -> (x, y, psi) arrays``."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for name, log in logs.items():
        t = _col(log, "t")
        for ax, y in zip(axes, series(log), strict=True):
            ax.plot(t, y, label=name, lw=1)
    for ax, lab in zip(axes, labels, strict=True):
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _deviations(log: np.ndarray):
    dpsi = (_col(log, "psi") - _col(log, "psi_d") + np.pi) % (2 * np.pi) - np.pi
    return (_col(log, "north") - _col(log, "north_d"), _col(log, "east") - _col(log, "east_d"),
            np.degrees(dpsi))


def _thrust(log: np.ndarray):
    return _col(log, "tau_x") / 1e3, _col(log, "tau_y") / 1e3, _col(log, "tau_n") / 1e6


def plot_deviations(logs: dict[str, np.ndarray], path: str | Path, title: str) -> Path:
    """North, east and heading deviation from the reference, one line per strategy."""
    return _three_panels(logs, _deviations, ("x (north) [m]", "y (east) [m]", "psi [deg]"),
                         path, title)


def plot_thrust(logs: dict[str, np.ndarray], path: str | Path, title: str) -> Path:
    """Applied thrust (thruster feedback) per DOF, one line per strategy."""
    return _three_panels(logs, _thrust, ("tau_x [kN]", "tau_y [kN]", "tau_N [MN m]"), path,
                         title)


def plot_wave_filter(logs: dict[str, np.ndarray], baseline: str, path: str | Path,
                     title: str) -> Path:
    """Chapter 6 figures in one sheet: thrust with/without filter (6.2.4, 6.3.4), posture
    difference to the unfiltered run (6.2.5, 6.3.5), tracked wave frequency (6.2.3), and
    jerk with the switch state (6.3.3)."""
    base = logs[baseline]
    t = _col(base, "t")
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    axes[0].plot(t, _col(base, "tau_x") / 1e3, lw=0.8, color="k", label=f"{baseline} (no filter)")
    for name, log in logs.items():
        if name == baseline:
            continue
        axes[0].plot(t, _col(log, "tau_x") / 1e3, lw=0.8, label=name)
        axes[1].plot(t, _col(log, "east") - _col(base, "east"), lw=0.8, label=f"{name}: y")
        axes[2].plot(t, _col(log, "omega_hat"), lw=0.8, label=name)
        axes[3].plot(t, _col(log, "jerk_x"), lw=0.6, label=f"{name}: surge jerk")
        axes[3].plot(t, _col(log, "wf_on") * 0.8, lw=1.2, label=f"{name}: filter on (x0.8)")
    axes[0].set_ylabel("tau_x [kN]")
    axes[1].set_ylabel("y - y_unfiltered [m]")
    axes[2].set_ylabel("omega_hat [rad/s]")
    axes[3].set_ylabel("jerk [m/s^3]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
