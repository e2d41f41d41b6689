"""Torque over time per joint, as a PNG, with each joint's max and min marked (the seed's §4 use).

Each panel's torque axis is scaled to that joint's data (a wrist's 0.1 N m is not flattened by a
shoulder's 300 N m limit); the effort limits are drawn as dashed lines where they fall in view and
written in the panel's corner otherwise. Every axis says its unit (N m or N per joint, s).

Short replays are drawn sample by sample. Long ones (more than ``exact_limit`` samples) are drawn as
a min/max envelope over ``bins`` time bins, accumulated chunk by chunk, so an hour at 1 kHz needs
no more memory than a short one; the marked extremes are the exact ones either way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["TorquePlot"]


class TorquePlot:
    """Args: names (n), limits (n,) [N m | N], start_ns/end_ns: the time span, bins, exact_limit,
    units (n): each joint's effort unit (default "N m | N")."""

    def __init__(self, names: Sequence[str], limits: np.ndarray, start_ns: int, end_ns: int,
                 bins: int = 2000, exact_limit: int = 20_000, units: Sequence[str] | None = None) -> None:
        self.names, self.limits = list(names), np.asarray(limits, float)
        self.units = list(units) if units is not None else ["N m | N"] * len(self.names)
        self.start_ns, self.span_ns = start_ns, max(end_ns - start_ns, 1)
        n = len(names)
        self._bins = bins
        self._lo, self._hi = np.full((bins, n), np.inf), np.full((bins, n), -np.inf)
        self._exact_limit = exact_limit
        self._exact: list[tuple[np.ndarray, np.ndarray]] = []
        self._count = 0

    def add(self, stamp_ns: np.ndarray, effort: np.ndarray) -> None:
        """Take one chunk: stamps (N,), torques (N, n)."""
        self._count += len(stamp_ns)
        if self._count <= self._exact_limit:
            self._exact.append((stamp_ns.copy(), effort.copy()))
        else:
            self._exact = []
        b = np.clip(((stamp_ns - self.start_ns) * self._bins // self.span_ns).astype(np.int64), 0, self._bins - 1)
        np.minimum.at(self._lo, b, effort)
        np.maximum.at(self._hi, b, effort)

    def save(self, path: str | Path, statistics, title: str = "") -> Path:
        """Write the PNG: one panel per joint; ``statistics``: a TorqueStatistics for the extremes."""
        import matplotlib.pyplot as plt
        fig = self.figure(statistics, title)
        path = Path(path)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path

    def figure(self, statistics, title: str = ""):
        """The matplotlib figure: one panel (axes) per joint."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = len(self.names)
        cols = 2 if n > 4 else 1
        rows = -(-n // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(7 * cols, 1.9 * rows + 0.8), sharex=True, squeeze=False)
        t0 = statistics.first_ns or self.start_ns
        for k, name in enumerate(self.names):
            ax = axes[k % rows][k // rows]
            if self._exact:
                t = np.concatenate([s for s, _ in self._exact])
                p = np.concatenate([e for _, e in self._exact])[:, k]
                ax.plot((t - t0) * 1e-9, p, lw=0.8, color="tab:blue")
            else:
                filled = np.isfinite(self._lo[:, k])
                centers = self.start_ns + (np.arange(self._bins) + 0.5) * self.span_ns / self._bins
                x = (centers[filled] - t0) * 1e-9
                ax.fill_between(x, self._lo[filled, k], self._hi[filled, k], color="tab:blue", lw=0.5)
            for value, at, colour, label in ((statistics.max[k], statistics.t_max[k], "tab:red", "max"),
                                             (statistics.min[k], statistics.t_min[k], "tab:green", "min")):
                x = (at - t0) * 1e-9
                ax.plot([x], [value], marker="o", color=colour, ms=5)
                ax.annotate(f"{label} {value:.3g} @ {x:.2f} s", (x, value), textcoords="offset points",
                            xytext=(4, 4 if label == "max" else -10), fontsize=7, color=colour)
            low, high = float(statistics.min[k]), float(statistics.max[k])
            pad = max(0.08 * (high - low), 1e-3 * max(abs(low), abs(high)), 1e-6)
            ax.set_ylim(low - pad, high + pad)
            unit, limit = self.units[k], float(self.limits[k])
            if np.isfinite(limit):
                shown = [s * limit for s in (1, -1) if low - pad <= s * limit <= high + pad]
                for value in shown:
                    ax.axhline(value, color="grey", ls="--", lw=0.8)
                if len(shown) < 2:
                    ax.text(0.99, 0.04, f"effort limit ±{limit:.4g} {unit}" + ("" if shown else " (off scale)"),
                            transform=ax.transAxes, ha="right", va="bottom", fontsize=6, color="grey")
            ax.set_ylabel(f"{name}\n[{unit}]", fontsize=7)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        for extra in range(n, rows * cols):
            axes[extra % rows][extra // rows].set_visible(False)
        for ax in axes[-1]:
            ax.set_xlabel("time [s]", fontsize=8)
        fig.suptitle(title or "joint torque over time", fontsize=9)
        fig.tight_layout()
        return fig
