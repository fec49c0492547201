"""`rsv replay`: re-simulating a log from /scenario and its /params timeline reproduces /fleet exactly."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from jsonschema.validators import validator_for
from mcap.reader import make_reader

from rsv_engine.log.logfile import load_log, replay
from rsv_engine.log.recorder import McapRecorder
from rsv_engine.mission.edits import ParamEdit
from rsv_engine.mission.presets import get_preset
from rsv_engine.sim.simulation import SimObserverBase, Simulation

BIN = Path(sys.executable).parent
RSV = (
    [str(BIN / "rsv")] if (BIN / "rsv").exists() else [sys.executable, "-m", "rsv_engine.cli"]
)
DURATION_S = 60.0
EDITS = {
    15.0: ParamEdit.model_validate({"gains": {"guidance": {"k_q_m_per_s": 1.5}}}),
    35.0: ParamEdit.model_validate(
        {
            "add_gaussians": [{"mean": [70.0, 70.0], "sigma": [10.0, 10.0], "weight": 3.0}],
            "stations": [{"id": "base1", "position": [2.0, 80.0]}],
        }
    ),  # fmt: skip
}


class LiveEditor(SimObserverBase):
    """Submits edits while the run goes, as the server's PATCH /params does."""

    def __init__(self) -> None:
        self.pending = sorted(EDITS.items())

    def on_step(self, sim) -> None:
        if self.pending and sim.t_s >= self.pending[0][0]:
            sim.submit_edit(self.pending.pop(0)[1])


@pytest.fixture(scope="module")
def edited_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("edited")
    scenario = get_preset("paper").model_copy(update={"duration_s": DURATION_S})
    sim = Simulation(scenario, observers=[McapRecorder(out / "run.mcap"), LiveEditor()])
    sim.run()
    assert len(sim.edits) == 2
    return out / "run.mcap"


def test_replay_of_a_run_with_two_live_edits_deviates_by_zero(edited_run, tmp_path):
    proc = subprocess.run([*RSV, "replay", str(edited_run), "--out", str(tmp_path), "--tolerance", "0"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    report = json.loads((tmp_path / "replay.json").read_text())
    assert report["engine_fingerprint"] == report["engine_fingerprint_recorded"], "the engine changed meanwhile"
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "largest position deviation 0.0 m" in proc.stdout
    assert report["max_position_deviation_m"] == 0.0
    assert report["n_edits"] == 2
    assert report["n_compared"] == report["n_samples"] == round(DURATION_S * 20) + 1
    assert report["n_not_reached"] == 0 and report["engine_version"] == report["engine_version_recorded"]


def test_the_comparison_detects_a_missing_edit(edited_run):
    log = load_log(edited_run)
    log.edits = log.edits[:1]  # drop the second edit: the replay must drift from the record after t = 35 s
    report = replay(log)
    assert report["max_position_deviation_m"] > 0.05
    assert report["worst"]["t_s"] > 35.0


def test_params_records_hold_time_step_and_change(edited_run):
    with open(edited_run, "rb") as f:
        reader = make_reader(f)
        records = [(json.loads(m.data), m.log_time, s) for s, _c, m in reader.iter_messages(topics=["/params"])]
    assert len(records) == 2
    validator = validator_for(json.loads(records[0][2].data))(json.loads(records[0][2].data))
    for (record, log_time, _), (t_edit, edit) in zip(records, sorted(EDITS.items()), strict=True):
        validator.validate(record)
        assert record["t_s"] == pytest.approx(t_edit, abs=0.02) and log_time == round(record["t_s"] * 1e9)
        assert record["step"] == round(record["t_s"] / 0.01)
        assert ParamEdit.model_validate(record["edit"]) == edit
