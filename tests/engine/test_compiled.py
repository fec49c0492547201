"""The compiled step against the numpy reference: same trajectories (within 1e-9 m), same events at the same steps.

Each case runs in a subprocess with numpy's SIMD dispatch off (NPY_DISABLE_CPU_FEATURES): numpy's AVX-512 hypot
(and pow and arctan2, which the kernel takes from numpy's own loops unless "libm") differ from the C library's
(which numba calls) in the last bit for a few % of arguments, and the fixed-time differentiator's
|e|^(1 - 2/k3) = |e|^0.2 amplifies last-bit differences near e = 0, so with them the two paths may drift apart
(both equally right). With the same elementary functions the kernel repeats the reference operation by operation.

Spans: 60 s for N = 1, 6 (the paper preset), 50 and a crowded fleet of 40 in an 80 m square (keep-apart and
keep-in rows planned most of the time, boats' QPs and their alerts, the kernel stopping inside steps for them);
20 s for N = 200 and 30 s for the harbour preset (coasts and islands); 60 s of the harbour with every boat near
its reserve (QPs at the docks, a dock queue, the queue-aware reserve) and 60 s of a channel too narrow for two
boats (one-way reservations, waits in the reserve) to keep the suite's time modest.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TOL_M = 1e-9
ROOT = Path(__file__).resolve().parents[2]


def _scenario(case: str):
    from rsv_engine.mission.presets import get_preset, random_fleet
    from rsv_engine.mission.scenario import VehicleSpec

    kind, _, opts = case.partition(":")
    if kind in ("harbour", "archipelago"):
        sc = get_preset(kind)  # islands, coasts and shared docks: keep-in rows, the boats' QPs near them
        if "queue" in opts:
            # every boat near its reserve: returns, QPs at the docks, a boat queued at a busy dock at 50.8 s
            # (the kernel steps the queue too: its reserve and charging mask are arrays it reads)
            veh = [v.model_copy(update={"energy_mv": 3580.0}) for v in sc.vehicles]
            sc = sc.model_copy(update={"vehicles": veh,
                                       "battery": sc.battery.model_copy(update={"charge_mv_per_s": 50.0})})
            sc = sc.model_validate(sc.model_dump())
    elif kind == "channel":
        from rsv_engine.mission.harbours import channel

        sc = channel(6.0)  # one-way narrow, ten boats on a capacity-2 dock: waits in the reserve
    elif kind == "paper":
        sc = get_preset("paper")
        # rsv1 starts next to its station just above its reserve: RETURN, CHARGE, LEAVE, COVER within 60 s.
        veh = list(sc.vehicles)
        veh[0] = VehicleSpec(id="rsv1", position=(5.0, 82.0), heading_rad=0.3, energy_mv=3530.0, station="base1")
        sc = sc.model_copy(update={"vehicles": veh, "battery": sc.battery.model_copy(update={"charge_mv_per_s": 50.0})})
        sc = sc.model_validate(sc.model_dump())
    else:
        n = int(kind[1:])
        sc = random_fleet(n, seed=3, mixture="mix" in opts, size_m=80.0 if "crowd" in opts else 1000.0)
        if n == 1:
            # below its reserve far from home: an alert at once, the |q*| saturation on the way home
            v = sc.vehicles[0].model_copy(update={"energy_mv": 3300.0})
            sc = sc.model_copy(update={"vehicles": [v]})
    if "sat" in opts:
        sc = sc.model_copy(update={"vessel": sc.vessel.model_copy(update={"tau_u_max_n": 2.0, "tau_r_max_nm": 0.3})})
    return sc


def _edits(sc):
    """Live edits (submitted while running): a station move with a gain change, then a density hotspot."""
    from rsv_engine.mission.edits import ParamEdit

    (x0, y0), (x1, y1) = np.min(sc.region, axis=0), np.max(sc.region, axis=0)
    st = sc.stations[-1]
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    move = ParamEdit.model_validate({
        "stations": [{"id": st.id, "position": [0.8 * st.position[0] + 0.2 * cx, 0.8 * st.position[1] + 0.2 * cy]}],
        "gains": {"guidance": {"k_q_m_per_s": 1.3, "centroid_tau_s": 0.4}, "observer": {"k0": 0.08}},
    })
    hotspot = ParamEdit.model_validate({"add_gaussians": [{"mean": [x0 + 0.7 * (x1 - x0), y0 + 0.6 * (y1 - y0)],
                                                           "sigma": [0.15 * (x1 - x0)] * 2, "weight": 3.0}]})
    return [(0.35, move), (0.7, hotspot)]


def run_case(case: str, duration_s: float) -> dict:
    """Both engines on one case; positions sampled every second, events with their steps."""
    from rsv_engine.sim import compiled
    from rsv_engine.sim.simulation import Simulation

    if "libm" in case:  # the kernel's fallback when numpy's loops are unavailable: the C library's pow, atan2
        compiled._POWER_LOOP[:] = 0
        compiled._ATAN2_LOOP[:] = 0
    compiled.warm_up()  # compiles now if numba's cache is stale (else "compiled" would take numpy steps meanwhile)
    sc = _scenario(case).model_copy(update={"duration_s": duration_s})
    out = {}
    for engine in ("numpy", "compiled"):
        sim = Simulation(sc.model_copy(update={"engine": engine}))
        samples = []
        edits = _edits(sc) if "edit" in case else []
        for t in np.arange(1.0, duration_s + 0.5, 1.0):
            for frac, edit in list(edits):
                if t > frac * duration_s:
                    sim.submit_edit(edit)
                    edits.remove((frac, edit))
            sim.run(until_s=float(t))
            samples.append(sim.positions.tolist())
        summary = sim.finish()
        out[engine] = {
            "positions": samples,
            "events": [(round(e.t_s / sc.dt_s), e.kind, e.vehicle, e.to_mode) for e in sim.events],
            "edits": [r["step"] for r in sim.edits],
            "steps": sim.step_index,
            "min_h_mv": summary["invariants"]["min_h_mv"],
            "qp_solves": sim.safety.qp_solves,
            "kernel": sim._stepper is not None,
            "modes": summary["final"]["modes"],
        }
    return out


def _compare(case: str, duration_s: float) -> dict:
    import numpy

    env = dict(os.environ)
    env["NPY_DISABLE_CPU_FEATURES"] = " ".join(numpy._core._multiarray_umath.__cpu_dispatch__)
    env.setdefault("NUMBA_NUM_THREADS", "1")
    proc = subprocess.run(
        [sys.executable, __file__, case, str(duration_s)], capture_output=True, text=True, env=env, cwd=ROOT,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


CASES = [
    ("paper:edit", 60.0),
    ("paper:sat", 60.0),
    ("n1:edit", 60.0),
    ("n6:sat,mix,edit", 60.0),
    ("n6:libm", 20.0),
    ("n50:edit", 60.0),
    ("n40:crowd", 60.0),
    ("n200:sat", 20.0),
    ("harbour:", 30.0),
    ("harbour:queue", 60.0),
    ("channel:", 60.0),
]


@pytest.mark.parametrize(("case", "duration_s"), CASES, ids=[c for c, _ in CASES])
def test_compiled_step_reproduces_the_numpy_reference(case, duration_s):
    r = _compare(case, duration_s)
    ref, got = r["numpy"], r["compiled"]
    assert got["kernel"] and not ref["kernel"]  # the comparison is not numpy against numpy
    assert got["steps"] == ref["steps"] == round(duration_s / 0.01)
    dev = np.abs(np.array(got["positions"]) - np.array(ref["positions"])).max()
    assert dev <= TOL_M, f"largest position deviation {dev:.3g} m"
    assert got["events"] == ref["events"]
    assert got["edits"] == ref["edits"]
    assert got["modes"] == ref["modes"]
    assert got["min_h_mv"] == pytest.approx(ref["min_h_mv"], abs=1e-9)
    if case.startswith("paper:edit"):  # the case really exercises the mode cycle and the edits
        assert {e[3] for e in ref["events"] if e[1] == "mode"} >= {"RETURN", "CHARGE", "LEAVE", "COVER"}
        assert len(ref["edits"]) == 2
    assert got["qp_solves"] == ref["qp_solves"]
    if "queue" in case:
        assert ref["qp_solves"] > 100 and any(e[1] == "queued" for e in ref["events"])
    if "crowd" in case:  # boats' own QPs, their alerts, while the compiled step runs
        assert ref["qp_solves"] > 20 and any(e[1] == "alert" for e in ref["events"])
    if case.startswith("n1"):
        assert any(e[1] == "alert" for e in ref["events"])


def test_runs_before_the_kernel_is_compiled_use_the_numpy_step_and_give_the_same_run():
    """A Simulation with engine "compiled" falls back to the numpy step when numba is unavailable."""
    from rsv_engine.mission.presets import get_preset
    from rsv_engine.sim import compiled
    from rsv_engine.sim.simulation import Simulation

    sc = get_preset("paper").model_copy(update={"duration_s": 2.0})
    ref = Simulation(sc.model_copy(update={"engine": "numpy"}))
    ref.run()
    saved = compiled.numba
    try:
        compiled.numba = None  # as without numba: available() is False
        sim = Simulation(sc)
        sim.run()
    finally:
        compiled.numba = saved
    assert sim._stepper is None
    assert np.array_equal(sim._z, ref._z)


def test_advance_takes_several_steps_per_call_and_stops_at_the_end():
    from rsv_engine.mission.presets import get_preset
    from rsv_engine.sim import compiled
    from rsv_engine.sim.simulation import Simulation

    compiled.warm_up()  # a stale numba cache would otherwise mean numpy steps while it compiles

    sc = get_preset("paper").model_copy(update={"duration_s": 1.0})
    ref = Simulation(sc)
    ref.run()
    sim = Simulation(sc)
    calls = 0
    while not sim.done:
        assert sim.advance(50) >= 1
        calls += 1
    assert sim.step_index == 100 and sim.advance(50) == 0
    assert calls < 40  # chunks end at CVT updates (10 steps), not after every step
    assert np.array_equal(sim._z, ref._z)


def test_nearest_distances_equal_the_k_d_tree_bit_for_bit():
    """The compiled engine's separation monitor (a grid search) against cKDTree's k=2 query it replaces."""
    from scipy.spatial import cKDTree

    from rsv_engine.sim.compiled import nearest_distances

    rng = np.random.default_rng(5)
    for trial in range(60):
        n = int(rng.integers(2, 400))
        p = rng.uniform(0.0, float(rng.choice([1.0, 80.0, 1000.0])), (n, 2))
        if trial % 3 == 0:
            p[: n // 2] = np.round(p[: n // 2], 1)  # coincident points and ties
        if trial % 4 == 0:
            p[:, 1] = 7.0  # all on a line
        ref = cKDTree(p).query(p, k=2)[0][:, 1]
        assert np.array_equal(nearest_distances(p[:, 0].copy(), p[:, 1].copy()), ref)


def test_compiled_safety_rows_equal_the_safety_filters_bit_for_bit():
    """The rows the compiled engine hands to the boats' QPs (compiled.safety_rows) against SafetyFilter.rows,
    in this process (numpy's SIMD dispatch on): a crowded fleet near the coast, keep-in and keep-apart rows."""
    from rsv_engine.sim import compiled
    from rsv_engine.sim.simulation import Simulation, X, Y

    sc = _scenario("n40:crowd").model_copy(update={"duration_s": 3.0})
    sim = Simulation(sc)
    compiled.warm_up()
    checked = 0
    while not sim.done:
        sim.advance(7)
        if sim._extra_constraints_near:
            p = sim._z[X:Y + 1].T
            planned = np.flatnonzero((sim.safety._seg >= 0).any(axis=1) | (sim.safety._nb >= 0).any(axis=1))
            for idx in (planned, np.arange(sim.n), planned[::3]):
                A, b = sim.safety.rows(p, sim._keep_clear, sim._on_land, idx=idx)
                A_c, b_c = compiled.safety_rows(sim, idx)
                assert np.array_equal(A, A_c) and np.array_equal(b, b_c)
                checked += int(np.isfinite(b).sum())
    assert checked > 100


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    print(json.dumps(run_case(sys.argv[1], float(sys.argv[2]))))
