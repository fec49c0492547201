"""Fuzz every numeric field of POST /api/runs and PATCH /params with NaN, Infinity, 1e999 and +-1e308.

The fields are walked from a preset's JSON (plus a region with a hole and the request's own fields), so fields
added to the schema later are fuzzed without touching this test; ParamEdit's template must list every field.

Against a real `rsv serve` on 127.0.0.1, over ONE keep-alive connection (http.client: the test sees a reconnect as a
new local port): every answer is a 4xx with a valid JSON body (no NaN) naming the field, the connection survives,
a rejected POST starts nothing, and the runs recorded before the fuzz keep their logs and summaries.
"""

from __future__ import annotations

import http.client
import json
from collections.abc import Iterator
from typing import Any

import pytest
from rsv_testing import ServerProcess, wait_for

from rsv_engine.mission.edits import ParamEdit, StationEdit
from rsv_engine.mission.presets import get_preset

# Raw JSON text spliced in for the field ("NaN"/"Infinity" are not JSON, Python's parser takes them; 1e999 overflows).
NON_FINITE = ["NaN", "Infinity", "1e999"]  # -Infinity takes the path of Infinity (tests/server/test_error_bodies.py)
HUGE = ["1e308", "-1e308"]
SENTINEL = "__fuzz__"

Path_ = list[str | int]


def numeric_paths(value: Any, prefix: Path_ | None = None) -> Iterator[Path_]:
    """Paths of every number (and every null: optional numbers) in a JSON document."""
    prefix = prefix or []
    if isinstance(value, dict):
        for key, item in value.items():
            yield from numeric_paths(item, [*prefix, key])
    elif isinstance(value, list):
        for k, item in enumerate(value):
            yield from numeric_paths(item, [*prefix, k])
    elif value is None or (isinstance(value, int | float) and not isinstance(value, bool)):
        yield prefix


def with_raw(doc: Any, path: Path_, raw: str) -> str:
    """`doc` as JSON text with the value at `path` replaced by the raw text `raw`."""
    doc = json.loads(json.dumps(doc))
    node = doc
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = SENTINEL
    text = json.dumps(doc)
    assert text.count(f'"{SENTINEL}"') == 1
    return text.replace(f'"{SENTINEL}"', raw)


def names_field(loc: list[Any], path: Path_) -> bool:
    """Whether `loc` points at `path` or at the object holding it (union branches may add tags in between)."""
    it = iter(loc)
    matched = 0
    for part in path:
        if any(p == part for p in it):
            matched += 1
        else:
            break
    # The whole path (field-level errors), or all but the last component or two (model-level checks such as
    # "vehicles.0.position: outside the region" for a coordinate, "battery: e_min >= e_max" for a bound).
    return matched >= max(1, len(path) - 2)


class Conn:
    """One keep-alive HTTP/1.1 connection; fails the test if the server ever closes it."""

    def __init__(self, port: int) -> None:
        self.http = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        self.http.connect()
        self.local = self.http.sock.getsockname()

    def request(self, method: str, url: str, body: str | None = None) -> tuple[int, Any]:
        headers = {"Content-Type": "application/json"} if body is not None else {}
        self.http.request(method, url, body=body, headers=headers)
        resp = self.http.getresponse()
        raw = resp.read()
        assert resp.getheader("connection", "").lower() != "close", (method, url, resp.status, raw[:200])
        assert self.http.sock is not None and self.http.sock.getsockname() == self.local, "the connection was reset"
        # Valid JSON: the strict parser refuses NaN/Infinity.
        data = json.loads(raw, parse_constant=lambda c: pytest.fail(f"{c} in a {resp.status} body")) if raw else None
        return resp.status, data


def base_scenario() -> dict[str, Any]:
    """The hotspot preset (a Gaussian density) cut to two vehicles and stations: every kind of numeric field."""
    doc = get_preset("hotspot").model_dump(mode="json")
    doc["stations"] = doc["stations"][:2]
    doc["vehicles"] = doc["vehicles"][:2]
    return doc


def base_edit(scenario: dict[str, Any]) -> dict[str, Any]:
    """One valid edit touching every numeric field ParamEdit has (each key is fuzzed on its own)."""
    station = scenario["stations"][0]
    return {
        "density": scenario["density"],
        "add_gaussians": [scenario["density"]["components"][0]],
        "remove_gaussians": [0],
        "stations": [{"id": station["id"], "position": station["position"], "radius_m": station["radius_m"]}],
        "gains": scenario["gains"],
        "speed": 1.0,
    }


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = ServerProcess(tmp_path_factory.mktemp("fuzz") / "data", clean_env=True).start()
    yield srv
    srv.stop()


def _start(conn: Conn, body: dict[str, Any]) -> str:
    status, data = conn.request("POST", "/api/runs", json.dumps(body))
    assert status == 201, data
    return str(data["id"])


def _wait_ended(conn: Conn, run_id: str) -> dict[str, Any]:
    def ended() -> dict[str, Any] | None:
        status, data = conn.request("GET", f"/api/runs/{run_id}")
        assert status == 200
        return data if data["status"] not in ("queued", "running", "paused") else None

    return wait_for(ended, 60.0, period=0.1, what="run end")


def test_fuzz_every_numeric_field(server: ServerProcess) -> None:
    values = NON_FINITE + HUGE
    conn = Conn(server.port)
    scenario = base_scenario()
    # Recorded before the fuzz: a finished batch run (log + summary) and an active live run (the PATCH target).
    done = _start(conn, {"scenario": scenario, "mode": "batch", "duration_s": 2.0})
    assert _wait_ended(conn, done)["status"] == "finished"
    _, summary_before = conn.request("GET", f"/api/runs/{done}/summary")
    log_before = (server.data_dir / "logs" / f"{done}.mcap").read_bytes()
    live = _start(conn, {"scenario": scenario, "mode": "live", "speed": 1.0, "duration_s": 3600.0})
    _, listed = conn.request("GET", "/api/runs?limit=500")
    n_runs = listed["total"]

    gaps: list[str] = []  # accepted 1e308 values (the schema's missing ranges)
    unnamed: list[str] = []
    crashed: list[str] = []  # 5xx (the connection must survive them too)
    n_requests = 0

    def check(status: int, data: Any, what: str, path: Path_, raw: str) -> None:
        if 200 <= status < 300:
            assert raw in HUGE, f"{what} accepted {raw}"
            gaps.append(f"{what} = {raw}")
            return
        if status >= 500:
            crashed.append(f"{what} = {raw}: {status}")
            return
        assert status == 422, (what, raw, status, data)
        locs = [d["loc"] for d in data["detail"]]
        for d in data["detail"]:
            assert len(d.get("input", "")) <= 80, d
            # The loc is the field's path, as the CLI prints it: no pydantic union-member labels in it.
            assert not any(isinstance(p, str) and ("[" in p or p == "RegionSpec") for p in d["loc"]), d["loc"]
        if raw in NON_FINITE:
            assert any(names_field(loc, path) for loc in locs), (what, raw, locs)
        elif not any(names_field(loc, path) for loc in locs):
            unnamed.append(f"{what} = {raw}: {locs}")

    # POST /api/runs: the scenario's fields and the request's own.
    create = {"scenario": scenario, "mode": "live", "speed": 1.0, "duration_s": 5.0}
    paths = [["scenario", *p] for p in numeric_paths(scenario)] + [["speed"], ["duration_s"]]
    assert len(paths) > 80
    # The region as exterior + holes too (the same scenario with an island away from boats, docks and bumps).
    hole = [[80, 10], [90, 10], [90, 20], [80, 20]]
    island = {**scenario, "region": {"exterior": scenario["region"], "holes": [hole]}}
    status, data = conn.request("POST", "/api/runs", json.dumps({**create, "scenario": island, "mode": "bogus"}))
    assert status == 422 and [d["loc"] for d in data["detail"]] == [["body", "mode"]], data  # the island is valid
    with_island = {**create, "scenario": island}
    bodies = [(create, path) for path in paths]
    bodies += [(with_island, ["scenario", "region", *p]) for p in numeric_paths(island["region"])]
    for body, path in bodies:
        for raw in values:
            status, data = conn.request("POST", "/api/runs", with_raw(body, path, raw))
            n_requests += 1
            what = "POST " + ".".join(map(str, path))
            if 200 <= status < 300:  # a gap: the run started, take it away again
                conn.request("DELETE", f"/api/runs/{data['id']}")
            check(status, data, what, ["body", *path], raw)
    # A rejected POST starts nothing.
    _, listed = conn.request("GET", "/api/runs?limit=500")
    assert listed["total"] == n_runs

    # PATCH /params: every numeric field of ParamEdit, one top-level key at a time.
    edit = base_edit(scenario)
    assert set(edit) == set(ParamEdit.model_fields)  # a new edit field must join the fuzz
    assert set(edit["stations"][0]) == set(StationEdit.model_fields)
    for key, part in edit.items():
        for sub in numeric_paths(part):
            path = [key, *sub]
            for raw in values:
                status, data = conn.request("PATCH", f"/api/runs/{live}/params", with_raw({key: part}, path, raw))
                n_requests += 1
                what = "PATCH " + ".".join(map(str, path))
                if 200 <= status < 300:  # a gap: the edit is applied; a fresh live run for the rest
                    conn.request("POST", f"/api/runs/{live}/stop")
                    live = _start(conn, {"scenario": scenario, "mode": "live", "speed": 1.0, "duration_s": 3600.0})
                check(status, data, what, ["body", *path], raw)

    # Nothing recorded is lost: the finished run keeps its log and summary, the live run still runs.
    status, summary_after = conn.request("GET", f"/api/runs/{done}/summary")
    assert status == 200 and summary_after == summary_before
    assert (server.data_dir / "logs" / f"{done}.mcap").read_bytes() == log_before
    status, data = conn.request("GET", f"/api/runs/{live}")
    assert status == 200 and data["status"] == "running", data
    status, _ = conn.request("POST", f"/api/runs/{live}/stop")
    assert status == 200
    print(f"\n{n_requests} fuzz requests, one connection: {len(crashed)} 5xx, {len(gaps)} 2xx, {len(unnamed)} unnamed")
    for line in crashed + gaps + unnamed:
        print("  ", line)
    assert not crashed, "5xx answers:\n" + "\n".join(crashed)
    assert not gaps, "fields without a physical range (1e308 accepted):\n" + "\n".join(gaps)
    assert not unnamed, "422s not naming the fuzzed field:\n" + "\n".join(unnamed)


def test_error_bodies_echo_an_excerpt(server: ServerProcess) -> None:
    conn = Conn(server.port)
    scenario = base_scenario()
    scenario["name"] = "x" * 200_000  # a 200 KB name: the 422 must not send it back
    status, data = conn.request("POST", "/api/runs", json.dumps({"scenario": scenario}))
    assert status == 422
    (err,) = data["detail"]
    assert err["loc"] == ["body", "scenario", "name"]
    assert len(err["input"]) <= 80 and err["input"].startswith("xxx")
    assert len(json.dumps(data)) < 1000
    # Not JSON at all, and JSON that is not an object: 422 (FastAPI) with a short excerpt, same connection.
    for body in ["{" * 5000, '"' + "y" * 5000 + '"', "[NaN, Infinity]"]:
        status, data = conn.request("POST", "/api/runs", body)
        assert status == 422, data
        assert len(json.dumps(data)) < 2000
