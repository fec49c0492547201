"""Figures in the style of the paper's Fig. 1 and the paper-vs-this-run timeline table."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from rsv_engine.control.modes import MODE_NAMES  # noqa: E402
from rsv_engine.sim.simulation import SimObserverBase, Simulation  # noqa: E402

__all__ = ["History", "figure_coverage", "figure_energy", "timeline_table"]

MODE_SHADE = {"RETURN": "#f4a261", "CHARGE": "#2a9d8f", "LEAVE": "#8ecae6"}
# The paper's Fig. 1 has RSV 1 in red; the rest follow matplotlib's qualitative cycle.
COLOURS = ["#d62828", "#1d3557", "#2a9d8f", "#e9c46a", "#6a4c93", "#f77f00"]


def vehicle_colour(i: int) -> str | tuple[float, float, float, float]:
    return COLOURS[i] if i < len(COLOURS) else plt.get_cmap("tab20")(i % 20)


class History(SimObserverBase):
    """Samples positions, energies and modes at `rate_hz` of sim time, for figures."""

    def __init__(self, rate_hz: float = 5.0) -> None:
        self.period_s = 1.0 / rate_hz
        self._next = 0.0
        self.t: list[float] = []
        self.p: list[npt.NDArray[np.float64]] = []
        self.e: list[npt.NDArray[np.float64]] = []
        self.modes: list[npt.NDArray[np.int8]] = []

    def on_step(self, sim: Simulation) -> None:
        if sim.t_s + 1e-9 >= self._next:
            self._next += self.period_s
            self.t.append(sim.t_s)
            self.p.append(sim.positions)
            self.e.append(sim.state().E)
            self.modes.append(sim.modes.copy())

    def steps_until_due(self, sim: Simulation) -> int:
        s = sim.step_index + 1
        while s * sim.dt_s + 1e-9 < self._next:
            s += 1
        return s - sim.step_index

    def arrays(self) -> tuple[npt.NDArray[np.float64], ...]:
        """t (T,), positions (T, N, 2), energies (T, N), modes (T, N)."""
        return np.array(self.t), np.array(self.p), np.array(self.e), np.array(self.modes)


def figure_coverage(sim: Simulation, history: History, path: Path) -> None:
    """Fig. 1(a): area, trajectories, final Voronoi cells and centroids, charging stations."""
    t, p, _, _ = history.arrays()
    fig, ax = plt.subplots(figsize=(7.2, 7.2), dpi=130)
    for ring in [sim.scenario.exterior(), *sim.scenario.holes()]:
        closed = np.array(ring + ring[:1])
        ax.plot(closed[:, 0], closed[:, 1], color="black", lw=1.5)
    if sim.partition is not None:
        for rings in sim.partition.cells:
            for cell_ring in rings:
                closed = np.vstack([cell_ring, cell_ring[:1]])
                ax.plot(closed[:, 0], closed[:, 1], color="0.45", lw=0.9, ls="--")
        c = sim.partition.centroids
        ax.scatter(c[:, 0], c[:, 1], marker="x", s=60, color="black", zorder=5, label="centroids (final)")
    for i, vid in enumerate(sim.ids):
        col = vehicle_colour(i)
        ax.plot(p[:, i, 0], p[:, i, 1], color=col, lw=1.2, label=vid)
        ax.scatter(p[0, i, 0], p[0, i, 1], color=col, marker="o", s=25, facecolors="none")
        ax.scatter(p[-1, i, 0], p[-1, i, 1], color=col, marker="^", s=55, zorder=6)
    for s in sim.scenario.stations:
        ax.add_patch(plt.Circle(s.position, max(s.radius_m, 1.2), color="#2a9d8f", alpha=0.35))
        ax.scatter(*s.position, marker="s", color="#264653", s=30, zorder=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Coverage behaviour, t = 0 to {sim.t_s:.0f} s (o start, ^ end, squares: stations)")
    ax.legend(loc="upper right", fontsize=8, ncols=2, framealpha=0.9)
    ax.grid(alpha=0.25)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def figure_energy(sim: Simulation, history: History, path: Path) -> None:
    """Fig. 1(b): E_i(t) per vehicle with E_min / E_max and shaded RETURN / CHARGE / LEAVE intervals."""
    t, _, e, modes = history.arrays()
    b = sim.scenario.battery
    fig, ax = plt.subplots(figsize=(9, 4.8), dpi=130)
    names = list(MODE_NAMES)
    shaded: set[str] = set()
    for i, vid in enumerate(sim.ids):
        col = vehicle_colour(i)
        ax.plot(t, e[:, i], color=col, lw=1.6, label=vid)
        for code, name in enumerate(names):
            if name not in MODE_SHADE:
                continue
            on = modes[:, i] == code
            if not on.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
            for a, z in zip(edges[::2], edges[1::2], strict=True):
                ax.axvspan(t[a], t[min(z, len(t) - 1)], color=MODE_SHADE[name], alpha=0.25,
                           label=None if name in shaded else f"{name} ({vid})")
                shaded.add(name)
    ax.axhline(b.e_max_mv, color="black", ls="--", lw=1, label="E_max")
    ax.axhline(b.e_min_mv, color="black", ls=":", lw=1, label="E_min")
    starts: list[float] = []
    for tc in sim.summary()["coverage_achieved_s"]:
        if not starts or tc - starts[-1] > 30.0:  # "all within tolerance" flickers; mark each episode once
            starts.append(tc)
    for tc in starts:
        ax.axvline(tc, color="0.3", lw=0.8)
        ax.text(tc, b.e_max_mv - 60, f" optimal coverage {tc:.0f} s", fontsize=8, rotation=90, va="top")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("battery energy E (mV)")
    ax.set_xlim(0, t[-1] if len(t) else 1)
    ax.set_ylim(b.e_min_mv - 100, b.e_max_mv + 100)
    ax.set_title("Battery energy of each RSV")
    ax.legend(loc="lower left", fontsize=8, ncols=4, framealpha=0.9)
    ax.grid(alpha=0.25)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _first(events: list[dict[str, Any]], vehicle: str, to: str, after: float = -1.0) -> float | None:
    for ev in events:
        if ev["vehicle"] == vehicle and ev["to"] == to and ev["t_s"] > after:
            return float(ev["t_s"])
    return None


def timeline_table(summary: dict[str, Any]) -> str:
    """SPEC 13: what the paper reports, the prototype, this run, and the acceptance window."""
    ev = summary["events"]
    cov = summary["coverage_achieved_s"]
    ret = _first(ev, "rsv1", "RETURN")
    chg = _first(ev, "rsv1", "CHARGE")
    lea = _first(ev, "rsv1", "LEAVE")
    others = [e for e in ev if e["to"] == "RETURN" and e["vehicle"] != "rsv1" and e["t_s"] < 630.0]
    second = next((t for t in cov if ret is not None and t > ret), None)
    inv = summary["invariants"]

    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.1f} s"

    def ok(cond: bool) -> str:
        return "ok" if cond else "FAIL"

    rows = [
        ("first optimal coverage", "~125 s", "~34 s", f(cov[0] if cov else None), "< 130 s",
         ok(bool(cov) and cov[0] < 130)),
        ("rsv1 returns (first RETURN)", "~220 s", "219.8 s", f(ret), "200-240 s",
         ok(ret is not None and 200 <= ret <= 240 and ev[0]["vehicle"] == "rsv1")),
        ("no other RETURN before 630 s", "-", "-", str(len(others)), "0", ok(not others)),
        ("rsv1 reaches its station", "-", "305 s", f(chg), "after RETURN", ok(chg is not None)),
        ("rsv1 leaves charged", "-", "618 s", f(lea), "after CHARGE", ok(lea is not None)),
        ("second optimal coverage", "~630 s", "638 s", f(second), "600-670 s",
         ok(second is not None and 600 <= second <= 670)),
        ("E range", "[3000, 4200]", "-", f"[{inv['min_energy_mv']:.1f}, {inv['max_energy_mv']:.1f}] mV",
         "[3000, 4200]", ok(inv["min_energy_mv"] >= 3000 and inv["max_energy_mv"] <= 4200 + 1e-6)),
        ("min h", "-", "-0.7 mV", "-" if inv["min_h_mv"] is None else f"{inv['min_h_mv']:.2f} mV", ">= -1 mV",
         ok(inv["min_h_mv"] is not None and inv["min_h_mv"] >= -1.0)),
        ("max distance outside area", "-", "-", f"{inv['max_outside_m']:.3f} m", "<= 0.5 m",
         ok(inv["max_outside_m"] <= 0.5)),
    ]
    head = ("event", "paper", "prototype", "this run", "required", "")
    widths = [max(len(str(r[k])) for r in [head, *rows]) for k in range(len(head))]
    line = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [line.format(*head), line.format(*["-" * w for w in widths])]
    out += [line.format(*r) for r in rows]
    return "\n".join(out)
