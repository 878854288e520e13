"""Metrics of Section 7.1.7 as tables: ISE (7.2), ISO of high-pass-filtered thrust, ratios.

The kernel accumulates the integrals online (rectangle rule at the control
step), so nothing here needs a trace; these helpers turn a batch result into the
ratio tables the thesis prints (ratio below 1 = better than the baseline).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpstation.sim.loop import BatchResult


@dataclass(frozen=True)
class StrategyMetrics:
    name: str
    ise: tuple[float, float, float]
    iso: tuple[float, float, float]
    max_pos_error: float
    diverged: bool

    def as_json(self) -> dict:
        return {"ise": list(self.ise), "iso": list(self.iso),
                "max_pos_error": self.max_pos_error, "diverged": self.diverged}


def metrics_of(result: BatchResult) -> list[StrategyMetrics]:
    return [
        StrategyMetrics(name=n, ise=tuple(map(float, result.ise[i])),
                        iso=tuple(map(float, result.iso[i])),
                        max_pos_error=float(result.max_pos_error[i]),
                        diverged=bool(result.diverged[i]))
        for i, n in enumerate(result.names())
    ]


def ratios(metrics: list[StrategyMetrics], baseline: str) -> dict[str, np.ndarray]:
    """ISE and ISO ratios against ``baseline``: {name: [xISE, yISE, psiISE, X, Y, N ISO]}."""
    base = next(m for m in metrics if m.name == baseline)
    b = np.array([*base.ise, *base.iso])
    return {m.name: np.array([*m.ise, *m.iso]) / b for m in metrics}


def format_ratio_table(metrics: list[StrategyMetrics], baseline: str) -> str:
    """Markdown table of the ratios, as in Table 7.1.1."""
    r = ratios(metrics, baseline)
    lines = ["| strategy | x ISE | y ISE | psi ISE | tau_x ISO | tau_y ISO | tau_N ISO |"
             " max pos err [m] |",
             "|---|---|---|---|---|---|---|---|"]
    for m in metrics:
        if m.name == baseline:
            continue
        flag = " (diverged)" if m.diverged else ""
        lines.append(f"| {m.name}{flag} | " + " | ".join(f"{v:.4g}" for v in r[m.name])
                     + f" | {m.max_pos_error:.3g} |")
    base = next(m for m in metrics if m.name == baseline)
    lines.append(f"| {baseline} (absolute) | " + " | ".join(f"{v:.4g}" for v in base.ise)
                 + " | " + " | ".join(f"{v:.4g}" for v in base.iso)
                 + f" | {base.max_pos_error:.3g} |")
    return "\n".join(lines)


def format_position_ise(metrics: list[StrategyMetrics], baseline: str) -> str:
    """One line: position ISE (surge + sway, (7.2) summed over x and y) per strategy and its
    ratio to ``baseline``."""
    base = next(m for m in metrics if m.name == baseline)
    b = base.ise[0] + base.ise[1]
    parts = [f"{m.name} {m.ise[0] + m.ise[1]:.4g}"
             + ("" if m.name == baseline else f" ({(m.ise[0] + m.ise[1]) / b:.3f})")
             for m in metrics]
    return f"position ISE x + y [m^2 s] (ratio to {baseline}): " + ", ".join(parts)
