"""Hostile and careless input on a real `rsv serve`: nothing a client names is opened on the server, every size is
refused before the work it multiplies, and no input is a 500."""

from __future__ import annotations

import concurrent.futures
import json
import os
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from rsv_testing import ServerProcess, wait_for


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    s = ServerProcess(tmp_path_factory.mktemp("hostile") / "data", clean_env=True,
                      env={"RSV_BATCH_EXECUTOR": "thread", "RSV_BATCH_WORKERS": "1"}).start(timeout=120)
    yield s
    s.stop()


def _sweep(base: dict[str, Any], **kw: Any) -> dict[str, Any]:
    return {"name": "probe", "base": base, "set": {"duration_s": 1.0}, "axes": [{"path": "seed", "values": [0]}],
            **kw}


def _dock_plan(base: dict[str, Any]) -> dict[str, Any]:
    return {"base": base, "docks": 1, "maxiter": 0, "popsize": 1, "duration_s": 1.0}


def test_no_file_named_by_a_client_is_opened(srv: ServerProcess, tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)  # opening it for reading would block until a writer comes: none will
    sparse = tmp_path / "big.json"
    with sparse.open("wb") as f:
        f.truncate(1 << 30)  # 1 GiB, no block written
    scenario_elsewhere = tmp_path / "scenario.json"
    from rsv_engine.mission.presets import get_preset

    scenario_elsewhere.write_text(get_preset("paper").model_dump_json())
    names = ["/etc/passwd", "/proc/self/environ", str(fifo), str(sparse), str(scenario_elsewhere),
             "../../../../etc/passwd", "scenario.json", str(srv.data_dir / "runs.sqlite3")]
    calls = [("/api/sweeps", _sweep({"file": n})) for n in names]
    calls += [("/api/plan-docks", _dock_plan({"file": n})) for n in names]
    with srv.client() as c, concurrent.futures.ThreadPoolExecutor(len(calls)) as pool:
        answers = list(pool.map(lambda call: c.post(call[0], json=call[1]), calls))
        for (route, _), r in zip(calls, answers, strict=True):
            assert r.status_code == 422, (route, r.text)
            (err,) = r.json()["detail"]
            assert err["loc"] == ["body", "base", "file"], err
            assert "opens no file" in err["msg"] and "base.scenario" in err["msg"]
            assert "root:" not in r.text and "RSV_" not in r.text  # nothing of the files came back
        assert c.get("/api/sweeps").json()["total"] == 0 and c.get("/api/plan-docks").json() == []
        assert c.get("/api/health").status_code == 200
        # The API does not offer the field at all.
        schema = c.get("/openapi.json").json()["components"]["schemas"]
        assert "file" not in schema["ServiceBaseSpec"]["properties"]


def _post_raw(c: Any, path: str, text: str, **headers: str) -> httpx.Response:
    """POST `text` as the body byte for byte (json= would re-encode it)."""
    return c.post(path, content=text.encode("utf-8", "surrogatepass"),
                  headers={"content-type": "application/json", **headers})


def test_sizes_are_refused_from_the_numbers_before_any_run_is_built(srv: ServerProcess) -> None:
    from rsv_engine.mission.presets import random_fleet

    count = lambda n: [{"path": "vehicles.count", "values": [n]}]  # noqa: E731
    probes = {
        # (route, body): the loc the 422 names
        "fleet 10^6": ("/api/sweeps", _sweep({"preset": "paper"}, axes=count(10**6)), ["body", "axes", 0, "values"]),
        "fleet 10^9": ("/api/sweeps", _sweep({"preset": "paper"}, axes=count(10**9)), ["body", "axes", 0, "values"]),
        "fleet range": ("/api/sweeps", _sweep({"preset": "paper"}, axes=[
            {"path": "vehicles.count", "low": 2, "high": 1e6, "num": 3}]), ["body", "axes", 0, "high"]),
        "fleet in set": ("/api/sweeps", {**_sweep({"preset": "paper"}), "set": {"vehicles.count": 10**6}},
                         ["body", "set", "vehicles.count"]),
        "10 000 points of 200 boats": ("/api/sweeps", _sweep({"preset": "paper"}, axes=[
            *count(200), {"path": "seed", "low": 0, "high": 9999, "num": 10_000, "integer": True}]),
            ["body", "axes"]),
        "lhs 10 000 samples": ("/api/sweeps", _sweep({"preset": "paper"}, axes=[
            {"path": "seed", "low": 0, "high": 10, "integer": True}], mode="lhs", samples=10_000), ["body", "samples"]),
        "dock budget": ("/api/plan-docks", {**_dock_plan({"preset": "paper"}), "docks": 50, "maxiter": 100,
                                            "popsize": 50}, ["body", "maxiter"]),
        "dock fleet": ("/api/plan-docks", {**_dock_plan({"preset": "paper"}), "fleet": [1, 10**6]}, ["body", "fleet"]),
        "base 201 boats": ("/api/sweeps", _sweep({"scenario": random_fleet(201, size_m=2000.0).model_dump(
            mode="json")}), ["body", "base", "scenario", "vehicles"]),
        "run 201 boats": ("/api/runs", {"scenario": random_fleet(201, size_m=2000.0).model_dump(mode="json"),
                                        "mode": "batch", "duration_s": 1.0}, ["body", "scenario", "vehicles"]),
    }
    with srv.client() as c:
        for what, (route, body, loc) in probes.items():
            r = c.post(route, json=body)
            assert r.status_code == 422, (what, r.text)
            assert r.json()["detail"][0]["loc"] == loc, (what, r.json())
        assert c.get("/api/sweeps").json()["total"] == 0 and c.get("/api/plan-docks").json() == []
        assert c.get("/api/runs").json()["total"] == 0


def test_unicode_of_every_kind_is_refused_naming_the_field_or_stored_as_given(srv: ServerProcess) -> None:
    from rsv_engine.mission.presets import get_preset

    paper = get_preset("paper").model_dump(mode="json")
    plan = json.dumps({"name": "P", "scenario": paper})
    with srv.client() as c:
        # A lone surrogate (not a character) and NUL: 422 naming the field, on every route with a body.
        for bad in ("\\ud800", "a\\udfffb", "x\\u0000y"):
            for route, text, loc in (
                ("/api/scenarios", plan.replace('"name": "P"', f'"name": "{bad}"'), ["body", "name"]),
                ("/api/runs", f'{{"preset": "paper", "name": "{bad}", "duration_s": 1.0}}', ["body", "name"]),
                ("/api/sweeps", json.dumps(_sweep({"preset": "paper"})).replace('"probe"', f'"{bad}"'),
                 ["body", "name"]),
                ("/api/scenarios/check", json.dumps({"scenario": paper}).replace(
                    '"id": "rsv1"', f'"id": "{bad}"'), ["body", "scenario", "vehicles", 0, "id"]),
                ("/api/plan-docks", f'{{"base": {{"preset": "{bad}"}}, "docks": 1}}', ["body", "base", "preset"]),
            ):
                r = _post_raw(c, route, text)
                assert r.status_code == 422, (route, bad, r.text)
                assert r.json()["detail"][0]["loc"] == loc, (route, bad, r.json())
        # A lone surrogate as a key.
        r = _post_raw(c, "/api/runs", '{"preset": "paper", "\\ud800": 1}')
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][0] == "body"
        # Right-to-left marks, 4-byte emoji, combining marks: stored and served back as given.
        name = "\u202eharbour\u200f \U0001f6a4\U0001f30a e\u0301"
        r = c.post("/api/scenarios", json={"name": name, "scenario": paper})
        assert r.status_code == 201, r.text
        pid = r.json()["id"]
        assert c.get(f"/api/scenarios/{pid}").json()["name"] == name
        assert name in [p["name"] for p in c.get("/api/scenarios").json()["items"]]
        r = c.post("/api/runs", json={"plan": pid, "name": name, "mode": "batch", "duration_s": 0.5})
        assert r.status_code == 201, r.text
        assert c.get(f"/api/runs/{r.json()['id']}").json()["name"] == name
        # Query strings: a lone surrogate percent-encoded (not UTF-8) and NUL are no 500.
        for q in ("%ED%A0%80", "%00", "%FF", "\u202e"):
            assert c.get(f"/api/runs?search={q}").status_code in (200, 422)
            assert c.get(f"/api/scenarios?search={q}").status_code in (200, 422)


def test_geojson_outside_lon_lat_or_not_finite_is_422(srv: ServerProcess) -> None:
    ring = [[10.0, 50.0], [10.01, 50.0], [10.01, 50.01], [10.0, 50.01], [10.0, 50.0]]

    def doc(bad: str) -> str:
        text = json.dumps({"geojson": {"type": "FeatureCollection", "features": [
            {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": [ring]}}]}})
        return text.replace("[10.01, 50.01]", bad, 1)

    with srv.client() as c:
        assert _post_raw(c, "/api/scenarios/geojson", doc("[10.01, 50.01]")).status_code == 200
        for bad in ("[NaN, 50.01]", "[10.01, Infinity]", "[1e999, 50]", "[10.01, 95]", "[1e308, 50]",
                    "[-181, 50]", "[10.01]", '["10", "50"]', "[true, 50]"):
            r = _post_raw(c, "/api/scenarios/geojson", doc(bad))
            assert r.status_code == 422, (bad, r.text)
            loc = r.json()["detail"][0]["loc"]
            assert loc[:5] == ["body", "geojson", "features", 0, "geometry"], (bad, loc)
        # A Point's properties of the wrong type: 422 naming it, not a 500.
        point = {"type": "Feature", "properties": {"kind": "dock", "radius_m": "wide"},
                 "geometry": {"type": "Point", "coordinates": [10.005, 50.005]}}
        body = json.loads(doc("[10.01, 50.01]"))
        body["geojson"]["features"].append(point)
        r = c.post("/api/scenarios/geojson", json=body)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "radius_m", r.text
        body["geojson"]["features"][1]["properties"] = ["not", "an", "object"]
        assert c.post("/api/scenarios/geojson", json=body).status_code == 200


def test_smaller_doors(srv: ServerProcess) -> None:
    from rsv_engine.mission.presets import get_preset

    with srv.client() as c:
        before = c.get("/api/runs").json()["total"]
        # A UTF-16 body is not UTF-8 JSON: 400 (json.loads(bytes) alone would decode and run it).
        for enc in ("utf-16", "utf-16-le", "utf-32"):
            r = c.post("/api/runs", content='{"preset": "paper", "duration_s": 1.0}'.encode(enc),
                       headers={"content-type": "application/json"})
            assert r.status_code == 400 and "UTF-8" in r.json()["detail"], (enc, r.text)
        r = c.post("/api/runs", content=b'{"preset": "\xff"}', headers={"content-type": "application/json"})
        assert r.status_code == 400
        assert c.get("/api/runs").json()["total"] == before
        # /check refuses unknown fields like every other route.
        r = c.post("/api/scenarios/check", json={"scenario": get_preset("paper").model_dump(mode="json"),
                                                 "sneaky": 1})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "sneaky"], r.text
    # Two Host headers (raw socket: clients merge them): 400.
    for second in (b"evil.example", b"127.0.0.1"):
        with socket.create_connection(("127.0.0.1", srv.port), timeout=30) as s:
            s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nHost: " + second + b"\r\n\r\n")
            head = s.recv(4096).split(b"\r\n", 1)[0]
        assert head.startswith(b"HTTP/1.1 400"), head


# Whether the run is still in its set-up when health answers depends on how long the set-up takes (the navigation
# mesh made it fast) and on the machine: an ordering observed in wall time, so the timing tier.
@pytest.mark.timing
def test_a_runs_set_up_is_not_on_the_requests_path(srv: ServerProcess) -> None:
    """A geometry near RSV_MAX_PATH_NODES takes seconds to set up (its path graph): the POST answers before the
    set-up is done, and health and the run list are answered meanwhile (ordering, not timing)."""
    import math

    from rsv_engine.mission.presets import get_preset

    n = 100  # a star-shaped coast: ~350 path nodes (benchmarks/path_graph_bench.py: seconds to build)
    star = [[round((500.0 if k % 2 == 0 else 420.0) * math.cos(2 * math.pi * k / n), 3),
             round((500.0 if k % 2 == 0 else 420.0) * math.sin(2 * math.pi * k / n), 3)] for k in range(n)]
    paper = get_preset("paper").model_dump(mode="json")
    scenario = {**paper, "region": star, "density": {"kind": "uniform"},
                "stations": [{"id": "d1", "position": [0.0, 0.0], "radius_m": 1.0}],
                "vehicles": [{"id": "b1", "position": [10.0, 0.0], "energy_mv": 3900.0, "station": "d1"}]}
    with srv.client() as c:
        r = c.post("/api/runs", json={"scenario": scenario, "mode": "live", "speed": 0, "duration_s": 2.0})
        assert r.status_code == 201, r.text
        rid = r.json()["id"]
        setting_up = c.get(f"/api/runs/{rid}").json()
        assert setting_up["status"] == "running" and setting_up["sim_time_s"] == 0.0
        assert c.get("/api/health").status_code == 200 and c.get("/api/runs").status_code == 200
        # Still in its set-up after both answers: nothing was simulated yet.
        assert c.get(f"/api/runs/{rid}").json()["sim_time_s"] == 0.0
        wait_for(lambda: c.get(f"/api/runs/{rid}").json()["status"] == "finished", 300, period=0.5, what="run")


def test_an_empty_or_cut_log_is_a_409_with_the_recover_hint_on_review_routes(srv: ServerProcess) -> None:
    with srv.client() as c:
        ids = []
        for _ in range(2):
            r = c.post("/api/runs", json={"preset": "paper", "mode": "batch", "duration_s": 3.0})
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
        for rid in ids:
            wait_for(lambda rid=rid: c.get(f"/api/runs/{rid}").json()["status"] == "finished", 120, what="run")
        empty, cut = (srv.data_dir / "logs" / f"{rid}.mcap" for rid in ids)
        empty.write_bytes(b"")
        data = cut.read_bytes()
        cut.write_bytes(data[: len(data) // 2])
        for rid in ids:
            for route in (f"/api/runs/{rid}/series", f"/api/runs/{rid}/frame?t=1.0"):
                r = c.get(route)
                assert r.status_code == 409, (route, r.text)
                assert "rsv log recover" in r.json()["detail"], r.text
        assert "empty" in c.get(f"/api/runs/{ids[0]}/series").json()["detail"]
        assert c.get("/api/health").status_code == 200
