"""Stream frames carry the one-way narrows and each boat's waiting times (what the dashboard's cards and map
show), and they agree with the engine's narrows and the run's summary."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from harbours import narrow_channel
from rsv_server_testing import ServerProcess, start_run
from shapely.geometry import Polygon
from websockets.sync.client import connect

from rsv_engine.mission.scenario import Scenario
from rsv_engine.sim.feasibility import water_of
from rsv_engine.world.traffic import find_narrows

WAITS = ("queued_s", "blocked_s", "yielding_s")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Any:
    srv = ServerProcess(tmp_path_factory.mktemp("srv") / "data", env={"RSV_LOG_LEVEL": "info"}).start(timeout=120)
    yield srv
    srv.stop()


def _frames(srv: ServerProcess, rid: str) -> list[dict[str, Any]]:
    frames = []
    with connect(f"{srv.ws_url}/api/runs/{rid}/stream", open_timeout=10) as ws:
        while True:
            msg = json.loads(ws.recv(timeout=120))
            if msg["type"] == "end":
                return frames
            frames.append(msg)


@pytest.mark.timeout(600)
def test_frames_carry_the_engines_narrows_and_monotone_waiting_times(server: ServerProcess, tmp_path: Path) -> None:
    h = narrow_channel(np.random.default_rng(3), 0, 30.0)  # a 6 m channel between two basins
    sc = Scenario.model_validate(h.scenario)
    expected = find_narrows(water_of(sc), sc.d_safe_m)
    assert expected, "the case must have a one-way narrow"
    with server.client() as c:
        rid = start_run(c, preset=None, scenario=h.scenario, speed=0, duration_s=30.0, allow_infeasible=True)["id"]
        frames = _frames(server, rid)
        summary = c.get(f"/api/runs/{rid}/summary").json()
    assert len(frames) >= 2
    last = frames[-1]
    assert [n["id"] for n in last["narrows"]] == [n.id for n in expected]
    for got, want in zip(last["narrows"], expected, strict=True):
        assert Polygon(got["outline"]).symmetric_difference(want.poly).area < 1e-3 * want.poly.area
    ids = [v["id"] for v in last["vehicles"]]
    names = {n.id for n in expected}
    before: dict[str, dict[str, float]] = {}
    for f in frames:
        for nr in f["narrows"]:
            assert set(nr["holders"]) <= set(ids)
        for v in f["vehicles"]:
            w = v["wait"]
            assert w["narrow"] is None or w["narrow"] in names
            assert not w["yielding"] or w["narrow"] is not None
            for k in WAITS:
                assert w[k] >= 0.0
                assert w[k] >= before.get(v["id"], {}).get(k, 0.0) - 1e-9  # time waited only grows
            before[v["id"]] = {k: w[k] for k in WAITS}
    per = summary["traffic"]["per_vehicle"]
    assert sorted(per) == sorted(ids)
    for v in last["vehicles"]:
        for k in WAITS:
            assert per[v["id"]][k] >= v["wait"][k] - 0.05  # the summary counts to the end of the run
