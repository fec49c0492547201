"""Run semantics shared by the CLI and the service: whole-step durations, lossless concurrent edits,
feed-forward off, coverage hysteresis, finiteness every step, the first sample's h."""

import hashlib
import json
import sys
import threading
import time

import numpy as np
import pytest
from pydantic import ValidationError

from rsv_engine.log.logfile import load_log, replay
from rsv_engine.log.recorder import McapRecorder
from rsv_engine.mission.edits import ParamEdit
from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import DensitySpec, GaussianSpec, Scenario, StationSpec, VehicleSpec
from rsv_engine.sim.simulation import SimObserverBase, Simulation, SimulationError

SQUARE = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]


def small(**update) -> Scenario:
    base = dict(
        name="small", region=SQUARE, duration_s=1.0,
        stations=[StationSpec(id="home", position=(10.0, 10.0))],
        vehicles=[VehicleSpec(id=f"b{k}", position=(20.0 + 25 * k, 40.0), energy_mv=4000.0, station="home")
                  for k in range(3)],
    )
    return Scenario(**{**base, **update})


def digest(scenario: Scenario) -> str:
    return hashlib.sha256(scenario.model_dump_json().encode()).hexdigest()


# --- duration -------------------------------------------------------------------------------------------


def test_duration_that_is_not_whole_steps_is_refused_naming_duration_s():
    with pytest.raises(ValidationError, match=r"duration_s\s+0.344 s is not a whole number .* \(use 0.34 or 0.35 s\)"):
        small(duration_s=0.344)
    assert small(duration_s=0.34, dt_s=0.01).duration_s == 0.34


@pytest.mark.parametrize(("duration_s", "dt_s"), [(0.34, 0.01), (0.3, 0.1), (1.05, 0.05)])
def test_cli_and_service_loops_take_the_same_steps_and_end_exactly_at_duration(duration_s, dt_s):
    sc = small(duration_s=duration_s, dt_s=dt_s, cvt_rate_hz=min(10.0, 1 / dt_s))
    cli = Simulation(sc)
    summary = cli.run()  # Simulation.run, as `rsv simulate`
    service = Simulation(sc)
    while not service.done:  # the loop of server/runs/live.py and executor.py
        service.step()
    assert cli.step_index == service.step_index == cli.steps_total == round(duration_s / dt_s)
    assert summary["sim_time_s"] == pytest.approx(duration_s, abs=1e-12)
    assert summary["status"] == "finished" and cli._finished is summary  # run() finished the run
    assert np.array_equal(cli._z, service._z)


# --- edits ----------------------------------------------------------------------------------------------


class SlowEditObserver(SimObserverBase):
    """An observer that blocks briefly on each edit (as a recorder flushing to a slow disk would): the step
    thread then gives up the GIL while it applies a batch of edits, where submissions used to be lost."""

    def on_edit(self, sim, record):
        time.sleep(0.0002)


def test_1000_concurrent_edits_from_4_threads_are_neither_lost_nor_reordered(tmp_path):
    """Each thread alternates adding a Gaussian tagged (thread, index) and removing the oldest one: the number
    of components is 4 + (adds - removes) applied, so one edit built on a stale scenario (which undoes the
    edits before it) changes the final scenario for good, as does a reordering (the remove order)."""
    comps = [GaussianSpec(mean=(50.0, 50.0), sigma=(10.0, 10.0), weight=1.0 + k) for k in range(4)]
    sc = small(duration_s=1000.0, density=DensitySpec(kind="gaussian_mixture", components=comps))
    log_path = tmp_path / "run.mcap"
    sim = Simulation(sc, observers=[McapRecorder(log_path), SlowEditObserver()])
    errors: list[Exception] = []
    go = threading.Event()

    def submit(j: int) -> None:
        go.wait()
        for i in range(250):
            tag = GaussianSpec(mean=(20.0 + 15 * j, 10.0 + 0.3 * i), sigma=(8.0, 8.0), weight=1.0 + j + i / 1000)
            edit = ParamEdit(add_gaussians=[tag]) if i % 2 == 0 else ParamEdit(remove_gaussians=[0])
            try:
                sim.submit_edit(edit)
            except Exception as exc:  # noqa: BLE001 - any failure fails the test below
                errors.append(exc)

    threads = [threading.Thread(target=submit, args=(j,)) for j in range(4)]
    for t in threads:
        t.start()
    sim.step()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # switch threads often, so submissions land inside the step's edit handling
    try:
        go.set()
        while any(t.is_alive() for t in threads):
            sim.step()
    finally:
        sys.setswitchinterval(interval)
    for t in threads:
        t.join()
    for _ in range(3):
        sim.step()
    sim.finish()
    assert not errors
    assert len(sim.edits) == 1000
    assert len({r["step"] for r in sim.edits}) > 2  # the edits really arrived while the run was stepping
    # Within each thread the order is kept: its tags appear in increasing index.
    weights = [r["edit"]["add_gaussians"][0]["weight"] for r in sim.edits if "add_gaussians" in r["edit"]]
    for j in range(4):
        mine = [w for w in weights if int(w) == 1 + j]
        assert mine == sorted(mine) and len(mine) == 125
    assert len(sim.scenario.density.components) == 4  # as many adds as removes, none lost
    # The live run's final scenario is the sequential application of its recorded edits (what replay does).
    expected = sc
    from rsv_engine.mission.edits import apply_edit

    for r in sim.edits:
        expected = apply_edit(expected, ParamEdit.model_validate(r["edit"]))
    assert sim.scenario == expected
    report = replay(load_log(log_path))
    assert report["n_edits"] == 1000
    assert report["final_scenario_sha256"] == digest(sim.scenario)
    assert report["max_position_deviation_m"] == 0.0


# --- guidance ---------------------------------------------------------------------------------------------


def test_zero_centroid_rate_max_switches_the_feed_forward_off():
    sc = small(duration_s=3.0)
    off = sc.model_copy(update={"gains": sc.gains.model_copy(update={"guidance": sc.gains.guidance.model_copy(
        update={"centroid_rate_max_m_per_s": 0.0})})})
    sim_off, sim_on = Simulation(off), Simulation(sc)
    sim_off.run()
    sim_on.run()
    assert np.isfinite(sim_off._z).all()
    assert not np.array_equal(sim_off._z, sim_on._z)  # the feed-forward is real when on ...
    assert np.abs(sim_on._pc_filter.rate).max() > 0  # ... driven by the moving centroids


def test_first_sample_carries_the_computed_energy_barrier():
    sim = Simulation(get_preset("paper"))
    state = sim.state()  # before any step: what on_start observers see
    h_en, _, h = sim.barrier.evaluate(sim.positions, state.E, sim.stations_xy, state.station_radius)
    assert np.array_equal(state.h_en, h_en) and np.array_equal(state.h, h)
    assert (state.h > 40.0).all()  # the paper fleet starts with 46-300 mV of margin, not 0


# --- failure ----------------------------------------------------------------------------------------------


def blow_up() -> Scenario:
    """Valid but numerically unstable: stiff kinetic gains at the coarsest control step."""
    sc = get_preset("paper")
    control = sc.gains.control.model_copy(update={"k1": 1000.0, "k2": 1000.0})
    data = sc.model_dump()
    data.update(duration_s=5.0, dt_s=0.05, gains={**data["gains"], "control": control.model_dump()})
    return Scenario.model_validate(data)


class FiniteWatcher(SimObserverBase):
    def __init__(self):
        self.steps = 0

    def on_step(self, sim):
        s = sim.state()
        for name in ("x", "y", "psi_b", "u", "v", "r", "E", "h_en", "h", "tau_u", "tau_r", "U_c", "r_c", "U_hat",
                     "g_u_hat"):
            assert np.isfinite(getattr(s, name)).all(), name
        self.steps += 1


def test_blow_up_is_caught_the_step_it_happens_and_observers_never_see_it():
    watcher = FiniteWatcher()
    sim = Simulation(blow_up(), observers=[watcher])
    with pytest.raises(SimulationError, match=r"non-finite state for rsv"):
        sim.run()
    assert watcher.steps == sim.step_index  # every committed step was seen, and was finite
    summary = sim.finish()
    assert summary["status"] == "failed" and "non-finite" in summary["reason"]
    json.dumps(summary, allow_nan=False)  # still valid JSON


# --- coverage events --------------------------------------------------------------------------------------


def test_paper_run_reports_each_optimal_coverage_once(paper_reproduction):
    """Hysteresis: one 'achieved' near 36 s, one near 641 s, one 'lost' when rsv1 returns (was 19 of 37
    events toggling every 0.1 s near the threshold)."""
    out, _ = paper_reproduction
    s = json.loads((out / "summary.json").read_text())
    achieved, lost = s["coverage_achieved_s"], s["coverage_lost_s"]
    assert len(achieved) == 2 and 30.0 < achieved[0] < 40.0 and 630.0 < achieved[1] < 650.0
    assert len(lost) == 1 and lost[0] == pytest.approx(next(e["t_s"] for e in s["events"] if e["to"] == "RETURN"))
