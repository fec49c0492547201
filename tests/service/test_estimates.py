"""The fleet cards' time estimates against what the paper preset really does."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_engine.mission.presets import paper
from rsv_engine.sim.simulation import Simulation
from server.runs.estimates import estimates, frame_estimates

SAMPLE_S = 1.0
SETTLE_S = 15.0  # the paper preset's boats reach their cells in about this long


def _run_paper(engine: str | None = None) -> tuple[list[float], list[tuple[str, ...]], list[object], Simulation]:
    sc = paper()
    if engine:
        sc = sc.model_copy(update={"engine": engine})
    sim = Simulation(sc)
    ts, modes, est = [], [], []
    while not sim.done:
        target = sim.t_s + SAMPLE_S
        while sim.t_s < target - 1e-9 and not sim.done:
            sim.advance(max(1, round((target - sim.t_s) / sim.dt_s)))
        st = sim.state()
        ts.append(sim.t_s)
        modes.append(st.modes)
        est.append(estimates(sim, st))
    return ts, modes, est, sim


@pytest.fixture(scope="module")
def paper_run() -> tuple[list[float], list[tuple[str, ...]], list[object], Simulation]:
    from rsv_engine.sim import compiled

    compiled.warm_up()  # the compiled step (from numba's cache after `make install`): ~1 min for the 700 s
    return _run_paper()


pytestmark = pytest.mark.slow


def test_forced_return_estimate_matches_the_real_return(paper_run: tuple) -> None:
    """Once under 10 min, "to forced return" is within 10 % of when the boat really turned home (plus the 1 s
    sampling of this test), from the moment the fleet has spread to its cells (SETTLE_S); before, while the
    cells' centroids still move fast, within 15 % (measured: 10.9 % at worst, at t = 7 s)."""
    ts, modes, est, sim = paper_run
    sc = sim.scenario
    k_dis, trigger = sc.battery.discharge_mv_per_s, sc.gains.barrier.trigger_mv
    checked = 0
    for i, vid in enumerate(sim.ids):
        turned = next((ts[k] for k in range(1, len(ts)) if modes[k - 1][i] == "COVER" and modes[k][i] == "RETURN"),
                      None)
        if turned is None:
            continue
        for k, t in enumerate(ts):
            if t >= turned or modes[k][i] != "COVER":
                continue
            e = est[k].forced_return_s[i]
            assert np.isfinite(e)
            left = turned - t
            if e < 600.0 and left > 5 * SAMPLE_S:
                share = 0.10 if t >= SETTLE_S else 0.15
                assert abs(e - left) <= share * left + SAMPLE_S, (vid, t, e, left)
                checked += 1
    assert checked > 100  # the preset's boats do turn home within its 700 s
    # The bound: never more than (h_en - h_trig) / K_dis, so never the day-long estimates of an observed rate.
    for k in range(len(ts)):
        cover = np.array(modes[k]) == "COVER"
        bound = np.maximum(est[k].drain_mv_per_s, 0.0)  # the drain used is at least K_dis
        assert np.all(bound[cover] >= k_dis - 1e-12)
    assert trigger >= 0


def test_dock_estimate_matches_the_real_arrival(paper_run: tuple) -> None:
    """While returning, "to dock" is within 10 % of the time the boat really reached its charging disk, once
    under 10 min."""
    ts, modes, est, sim = paper_run
    checked = 0
    for i, vid in enumerate(sim.ids):
        k_ret = next((k for k in range(1, len(ts)) if modes[k - 1][i] == "COVER" and modes[k][i] == "RETURN"), None)
        if k_ret is None:
            continue
        k_chg = next((k for k in range(k_ret, len(ts)) if modes[k][i] == "CHARGE"), None)
        if k_chg is None:
            continue
        for k in range(k_ret, k_chg):
            left = ts[k_chg] - ts[k]
            e = est[k].dock_s[i]
            if np.isfinite(e) and e < 600.0 and left > 5 * SAMPLE_S:
                assert abs(e - left) <= 0.10 * left + SAMPLE_S, (vid, ts[k], e, left)
                checked += 1
    assert checked > 0


def test_review_estimates_agree_with_the_live_ones(paper_run: tuple) -> None:
    """A frame read back from a log (dicts, the barrier's own distance home) gives the live estimates."""
    _, _, _, sim = paper_run
    st = sim.state()
    live = estimates(sim, st)
    vehicles = [
        {"mode": st.modes[i], "x": st.x[i], "y": st.y[i], "psi": st.psi[i], "U": st.U[i], "E": st.E[i],
         "h_en": st.h_en[i], "station": list(st.station[i])}
        for i in range(len(st.ids))
    ]
    back = frame_estimates(vehicles, sim.scenario)
    for i, b in enumerate(back):
        for key, arr in (("forced_return_s", live.forced_return_s), ("dock_s", live.dock_s), ("full_s", live.full_s)):
            if np.isfinite(arr[i]):
                assert b[key] == pytest.approx(arr[i], rel=0.02, abs=0.5), (i, key)
            else:
                assert b[key] is None
