"""Bode figures of the wave filters, thesis Figures 6.1.1-6.1.3.

"Inverted JONSWAP approximation" is read as ``1 / |h(j w)|`` of Eq. (2.1) with
``lambda, sigma`` from :func:`dpstation.environment.waves.wave_spectrum_params`
(``Hs = 4.8 m, w0 = 0.3 rad/s, gamma = 3.3``), in dB with no further scaling:
its minimum, ``-20 log10(sigma)`` at ``w0``, is the attenuation a filter needs
there for the filtered wave force to stay below a unit spectrum gain. Only its
magnitude is drawn (its phase is not a filter property).

Run as ``python -m dpstation.reports.filters OUTDIR``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # never opens a window; figures are files
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dpstation.environment.waves import wave_spectrum_params  # noqa: E402
from dpstation.signal import filters as f  # noqa: E402

W = np.logspace(-2, 1, 800)  # [rad/s]


def inverted_jonswap(w: np.ndarray, hs: float = 4.8, w0: float = 0.3,
                     gamma: float = 3.3) -> np.ndarray:
    """``1 / |h(j w)|`` of Eq. (2.1) (see the module docstring)."""
    lam, sigma = wave_spectrum_params(hs, w0, gamma)
    num = [2.0 * lam * w0 * sigma, 0.0]
    den = [1.0, 2.0 * lam * w0, w0**2]
    return 1.0 / np.abs(f.tf_response(num, den, w))


def _bode(curves: list[tuple[str, np.ndarray]], title: str, path: Path) -> Path:
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 6.0))
    ax_m.semilogx(W, 20.0 * np.log10(inverted_jonswap(W)), "k--", label="inverted JONSWAP")
    for label, h in curves:
        ax_m.semilogx(W, 20.0 * np.log10(np.abs(h)), label=label)
        ax_p.semilogx(W, np.degrees(np.angle(h)), label=label)
    ax_m.set_ylim(-40.0, 20.0)
    ax_m.set_ylabel("magnitude [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [rad/s]")
    ax_m.set_title(title)
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_filter_figures(out_dir: str | Path) -> list[Path]:
    """Write Figures 6.1.1, 6.1.2 and 6.1.3 as PNG files into ``out_dir``.

    Returns
    -------
    The written paths, in figure order.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        _bode(
            [(f"low-pass $\\omega_c$ = {wc}", f.tf_response(*f.lowpass1(wc), W))
             for wc in (0.3, 0.1)],
            "Fig. 6.1.1: first-order low-pass vs inverted JONSWAP",
            out / "fig_6_1_1_lowpass.png",
        ),
        _bode(
            [
                ("$h_{n1}$, Q1 = 1", f.tf_response(*f.notch_n1(0.3, 1.0), W)),
                ("$h_{n2}$, $\\zeta_2$ = 0.2", f.tf_response(*f.notch_n2(0.3, 0.2), W)),
                ("$h_{n3}$, Q3 = 1, $\\zeta_3$ = 0.1",
                 f.tf_response(*f.notch_n3(0.3, 0.1, 1.0), W)),
            ],
            "Fig. 6.1.2: notch filters, $\\omega_n$ = 0.3 rad/s",
            out / "fig_6_1_2_notches.png",
        ),
        _bode(
            [
                ("$h_{n3}$", f.tf_response(*f.notch_n3(0.3, 0.1, 1.0), W)),
                ("$h_{n4}$: 0.3, 0.5, 0.83 rad/s",
                 f.cascade_response(f.notch_cascade((0.3, 0.5, 0.83), 0.15, 1.0), W)),
            ],
            "Fig. 6.1.3: single vs cascaded notch",
            out / "fig_6_1_3_cascade.png",
        ),
    ]
    return paths


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m dpstation.reports.filters OUTDIR", file=sys.stderr)
        return 2
    for p in write_filter_figures(args[0]):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
