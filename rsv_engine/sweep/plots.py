"""PNG plots of a sweep's table: metrics vs each axis, a heat map over two axes, the availability/boats front."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.cm import ScalarMappable

__all__ = ["PLOTTED_METRICS", "pareto_front", "plot_sweep"]

PLOTTED_METRICS = ("availability", "coverage_fraction", "h_mean_rel", "energy_margin_mv")


def _numeric(vals: list[Any]) -> np.ndarray | None:
    try:
        arr = np.array([np.nan if v is None else float(v) for v in vals])
    except (TypeError, ValueError):
        return None
    return arr


def pareto_front(boats: np.ndarray, availability: np.ndarray) -> np.ndarray:
    """Indices (sorted by boats) of the runs no other run beats: fewer-or-equal boats and higher availability.

    boats, availability (M,); NaN availabilities are never on the front.
    """
    order = np.lexsort((-availability, boats))
    front, best = [], -np.inf
    for i in order:
        a = availability[i]
        if np.isfinite(a) and a > best:
            front.append(int(i))
            best = a
    return np.array(front, dtype=int)


def plot_sweep(rows: list[dict[str, Any]], axes: list[str], out: Path) -> list[Path]:
    """Write the plots of `rows` (the tidy table) to `out`; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    ok = [r for r in rows if r.get("status") == "ok"]
    written: list[Path] = []
    if not ok:
        return written
    numeric_axes = [a for a in axes if _numeric([r.get(a) for r in ok]) is not None]
    for a in numeric_axes:
        x = _numeric([r.get(a) for r in ok])
        assert x is not None
        fig, axs = plt.subplots(2, 2, figsize=(8, 6), squeeze=False)
        for ax, m in zip(axs.ravel(), PLOTTED_METRICS, strict=True):
            y = _numeric([r.get(m) for r in ok])
            assert y is not None
            ax.scatter(x, y, s=14, alpha=0.6)
            ux = np.unique(x[np.isfinite(x)])
            if 1 < ux.size <= 50:  # the mean over the other axes at each value
                means = [np.nanmean(y[x == v]) if np.isfinite(y[x == v]).any() else np.nan for v in ux]
                ax.plot(ux, means, "-o", ms=3, color="C3")
            ax.set_xlabel(a)
            ax.set_ylabel(m)
            ax.grid(alpha=0.3)
        fig.tight_layout()
        path = out / f"metrics_vs_{_slug(a)}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    if len(numeric_axes) >= 2:
        a, b = numeric_axes[:2]
        xa = _numeric([r.get(a) for r in ok])
        xb = _numeric([r.get(b) for r in ok])
        z = _numeric([r.get("availability") for r in ok])
        assert xa is not None and xb is not None and z is not None
        ua, ub = np.unique(xa), np.unique(xb)
        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        im: ScalarMappable  # an image over a grid, or coloured points
        if ua.size * ub.size <= 4 * len(ok):  # a grid: cells are the mean over the other axes
            grid = np.full((ub.size, ua.size), np.nan)
            for i, vb in enumerate(ub):
                for j, va in enumerate(ua):
                    sel = (xa == va) & (xb == vb) & np.isfinite(z)
                    if sel.any():
                        grid[i, j] = z[sel].mean()
            im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis",
                           extent=_extent(ua, ub))
        else:  # samples: coloured points
            im = ax.scatter(xa, xb, c=z, cmap="viridis", s=30)
        fig.colorbar(im, ax=ax, label="availability")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.set_title("availability")
        fig.tight_layout()
        path = out / f"heatmap_{_slug(a)}_{_slug(b)}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    boats = _numeric([r.get("n_vehicles") for r in ok])
    avail = _numeric([r.get("availability") for r in ok])
    assert boats is not None and avail is not None
    if np.unique(boats).size > 1:
        front = pareto_front(boats, avail)
        fig, ax = plt.subplots(figsize=(5.5, 4))
        ax.scatter(boats, avail, s=16, alpha=0.5, label="runs")
        ax.plot(boats[front], avail[front], "-o", color="C3", label="Pareto front")
        ax.set_xlabel("boats")
        ax.set_ylabel("availability")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        path = out / "pareto_availability_boats.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def _extent(ua: np.ndarray, ub: np.ndarray) -> tuple[float, float, float, float]:
    def half(u: np.ndarray) -> float:
        return float(np.min(np.diff(u)) / 2) if u.size > 1 else 0.5

    return (float(ua[0] - half(ua)), float(ua[-1] + half(ua)), float(ub[0] - half(ub)), float(ub[-1] + half(ub)))


def _slug(s: str) -> str:
    out = "".join(c if c.isalnum() else "_" for c in s)
    return out[:60] or "axis"

