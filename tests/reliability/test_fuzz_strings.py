"""Hostile strings in every string of every route of the OpenAPI, against a real `rsv serve` (uvicorn on 127.0.0.1).

The operations and their string fields are read from the server's own `/openapi.json`, so a route or field added
later is fuzzed without touching this test (and the coverage check below fails if a string field of a request body
is not reached from the templates). Each string field -- path and query parameters, body properties at any depth,
keys and values of free-form objects -- gets, in turn: lone surrogates, NUL, right-to-left marks, 4-byte emoji with
combining marks, and a very long string; everything else of the request stays valid (a template that alone is
accepted), so an answer names what it refuses:

- never a 5xx, always a JSON body (or the route's own binary/CSV type on a 200);
- a lone surrogate or NUL in a body is a 422 whose `loc` is exactly that field;
- any other 422 names the field (its last key is in the `loc`).

Then schemathesis generates whole requests (strings of any kind, numbers, nesting) for every operation over HTTP
against the same server: never a 5xx. A bounded number of examples per operation here; `-m slow` runs more.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from typing import Any
from urllib.parse import quote

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from rsv_testing import ServerProcess, wait_for
from schemathesis.checks import not_a_server_error

from rsv_engine.mission.presets import get_preset

pytestmark = pytest.mark.reliability

# name -> the string; the URL form is the UTF-8 percent-encoding (surrogates as their 3 bytes: invalid UTF-8).
HOSTILE = {
    "surrogate_hi": "a\ud800b",
    "surrogate_lo": "\udfff",
    "nul": "a\x00b",
    "rtl": "\u202eevil\u200f\u061c",
    "emoji": "\U0001f6a4\U0001f30a\u0301\U0001f9d1\u200d\U0001f680",
    "long": "x" * 100_000,
}
URL_LONG = "y" * 6000  # request lines above ~8 KiB meet the HTTP parser's own limit (tested as such elsewhere)
REFUSED_IN_BODY = {"surrogate_hi", "surrogate_lo", "nul"}
Path_ = list[str | int]


def url_form(value: str) -> str:
    return quote(URL_LONG if len(value) > 10_000 else value, safe="", errors="surrogatepass")


# ---- the OpenAPI walk ----------------------------------------------------------------------------------------


class Schema:
    def __init__(self, doc: dict[str, Any]) -> None:
        self.doc = doc
        self.components = doc["components"]["schemas"]

    def resolve(self, s: dict[str, Any]) -> dict[str, Any]:
        while "$ref" in s:
            s = self.components[s["$ref"].rsplit("/", 1)[1]]
        return s

    def variants(self, s: dict[str, Any]) -> list[dict[str, Any]]:
        s = self.resolve(s)
        out = []
        for key in ("anyOf", "oneOf", "allOf"):
            for sub in s.get(key, []):
                out += self.variants(sub)
        return out or [s]

    def is_string(self, s: dict[str, Any]) -> bool:
        return any(v.get("type") == "string" or "const" in v and isinstance(v["const"], str)
                   or "enum" in v and all(isinstance(e, str) for e in v["enum"]) for v in self.variants(s))

    def string_props(self, root: dict[str, Any]) -> set[tuple[str, str]]:
        """(schema title, property) of every string property of every object schema reachable from `root`."""
        seen: set[int] = set()
        out: set[tuple[str, str]] = set()
        stack = [root]
        while stack:
            s = self.resolve(stack.pop())
            if id(s) in seen:
                continue
            seen.add(id(s))
            for v in self.variants(s):
                for name, prop in v.get("properties", {}).items():
                    if self.is_string(prop):
                        out.add((v.get("title", "?"), name))
                    stack.append(prop)
                if isinstance(v.get("items"), dict):
                    stack.append(v["items"])
                stack += v.get("prefixItems", [])
                if isinstance(v.get("additionalProperties"), dict):
                    stack.append(v["additionalProperties"])
        return out

    def string_paths(self, s: dict[str, Any], value: Any, path: Path_, reached: set[tuple[str, str]]
                     ) -> Iterator[Path_]:
        """Paths of the string fields of `value` (a valid document of schema `s`), including absent optional
        ones, and the keys of free-form objects (as `[*path, None]`)."""
        if isinstance(value, dict):
            objs = [v for v in self.variants(s) if v.get("type") == "object" or "properties" in v]
            props: dict[str, Any] = {}
            free = False
            for v in objs:
                for name, prop in v.get("properties", {}).items():
                    props.setdefault(name, prop)
                    if self.is_string(prop):
                        reached.add((v.get("title", "?"), name))
                free |= v.get("additionalProperties") is True or (not v.get("properties") and
                                                                  v.get("additionalProperties") is not False)
            for name, prop in props.items():
                if self.is_string(prop) and not isinstance(value.get(name), dict | list):
                    yield [*path, name]
                elif name in value:
                    yield from self.string_paths(prop, value[name], [*path, name], reached)
            if free and objs:
                yield [*path, None]  # a free-form object: a hostile key, and a hostile value under a new key
        elif isinstance(value, list) and value:
            for v in self.variants(s):
                if isinstance(v.get("items"), dict):
                    yield from self.string_paths(v["items"], value[0], [*path, 0], reached)
                    return
                if v.get("prefixItems"):
                    for k, item in enumerate(v["prefixItems"][: len(value)]):
                        yield from self.string_paths(item, value[k], [*path, k], reached)
                    return


def with_value(doc: Any, path: Path_, value: str, *, as_key: bool = False) -> Any:
    doc = copy.deepcopy(doc)
    node = doc
    for part in path[:-1]:
        node = node[part]
    last = path[-1]
    if last is None:
        node[value if as_key else "fuzz"] = "v" if as_key else value
    else:
        node[last] = value
    return doc


# ---- the server and what the templates point at --------------------------------------------------------------


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    s = ServerProcess(tmp_path_factory.mktemp("fuzz-strings") / "data", clean_env=True,
                      env={"RSV_BATCH_EXECUTOR": "thread", "RSV_BATCH_WORKERS": "1", "RSV_MAX_CONCURRENT_RUNS": "64",
                           "RSV_MAX_ACTIVE_SWEEPS": "1", "RSV_MAX_ACTIVE_DOCK_PLANS": "1"}).start(timeout=120)
    yield s
    s.stop()


def _paper(duration_s: float = 0.3) -> dict[str, Any]:
    return json.loads(get_preset("paper").model_copy(update={"duration_s": duration_s}).model_dump_json())


def _scenario_with_everything() -> dict[str, Any]:
    """The paper scenario with its optional string-bearing parts filled: docks, hole, named fields."""
    doc = _paper()
    harbour = json.loads(get_preset("harbour").model_copy(update={"duration_s": 0.3}).model_dump_json())
    for key, value in harbour.items():  # the harbour has what the paper's open square lacks (water, docks, ...)
        if doc.get(key) in (None, [], {}) and value not in (None, [], {}):
            doc[key] = value
    out = harbour if len(json.dumps(harbour)) > len(json.dumps(doc)) else doc
    out["geo"] = {"lon_deg": 10.7, "lat_deg": 59.88, "projection": "aeqd"}  # a region placed on the map
    return out


@pytest.fixture(scope="module")
def targets(srv: ServerProcess) -> dict[str, Any]:
    """Ids that exist (a finished run, a plan, an ended sweep, a dock plan) and a valid body for each operation."""
    with httpx.Client(base_url=srv.base_url, timeout=120) as c:
        run = c.post("/api/runs", json={"preset": "paper", "mode": "batch", "duration_s": 0.3})
        assert run.status_code == 201, run.text
        run_id = run.json()["id"]
        wait_for(lambda: c.get(f"/api/runs/{run_id}").json()["status"] == "finished", 120, period=0.2,
                 what="the run's end")
        plan = c.post("/api/scenarios", json={"name": "p", "scenario": _paper()})
        assert plan.status_code == 201, plan.text
        plan_id = plan.json()["id"]
        sweep_body = {"name": "s", "base": {"preset": "paper"}, "set": {"duration_s": 0.3},
                      "axes": [{"path": "duration_s", "values": [0.3]}]}
        sweep = c.post("/api/sweeps", json=sweep_body)
        assert sweep.status_code == 201, sweep.text
        sweep_id = sweep.json()["id"]
        wait_for(lambda: c.get(f"/api/sweeps/{sweep_id}").json()["status"] not in ("queued", "running"), 120,
                 period=0.3, what="the sweep's end")
        dock_body = {"base": {"preset": "paper"}, "docks": 1, "maxiter": 0, "popsize": 1, "duration_s": 0.3}
        job = c.post("/api/plan-docks", json=dock_body)
        assert job.status_code == 201, job.text
        job_id = job.json()["id"]
        wait_for(lambda: c.get(f"/api/plan-docks/{job_id}").json()["status"] != "running", 300, period=0.5,
                 what="the dock plan's end")
    geojson = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "water", "name": "w"},
         "geometry": {"type": "Polygon", "coordinates": [[[10.0, 59.0], [10.01, 59.0], [10.01, 59.01],
                                                          [10.0, 59.01], [10.0, 59.0]]]}},
        {"type": "Feature", "properties": {"role": "dock"}, "geometry": {"type": "Point",
                                                                          "coordinates": [10.002, 59.002]}},
        {"type": "Feature", "properties": {"role": "boat"}, "geometry": {"type": "Point",
                                                                          "coordinates": [10.005, 59.005]}}]}
    scenario = _scenario_with_everything()
    return {
        "path": {"run_id": run_id, "plan_id": plan_id, "sweep_id": sweep_id, "job_id": job_id, "name": "paper",
                 "index": 0},
        "query": {"lon_deg": 10.0, "lat_deg": 59.0, "t": 0.1, "bbox": "-100,-100,100,100"},
        "bodies": {
            ("POST", "/api/runs"): [{"preset": "paper", "mode": "batch", "duration_s": 0.3, "name": "n"},
                                    {"scenario": scenario, "mode": "batch", "allow_infeasible": True}],
            ("PATCH", "/api/runs/{run_id}"): [{"name": "n"}],
            ("PATCH", "/api/runs/{run_id}/params"): [{"speed": 1.0}, {"stations": [{"id": "d1", "radius_m": 2.0}]}],
            ("POST", "/api/scenarios/check"): [{"scenario": scenario}],
            ("POST", "/api/scenarios/geojson"): [{"geojson": geojson, "name": "g"}],
            ("POST", "/api/scenarios"): [{"name": "n", "description": "d", "scenario": scenario}],
            ("PUT", "/api/scenarios/{plan_id}"): [{"name": "n", "description": "d"}],
            ("POST", "/api/sweeps"): [sweep_body, {**sweep_body, "base": {"plan": plan_id}},
                                      {**sweep_body, "base": {"scenario": _paper()}}],
            ("POST", "/api/plan-docks"): [dock_body],
            ("POST", "/api/coast/import"): [{"filename": "c.geojson", "data_base64": _coast_base64(),
                                             "bbox": [10.70, 59.88, 10.71, 59.885]}],
        },
    }


def _coast_base64() -> str:
    """A shore and an island in lon/lat as a GeoJSON file, base64 (what the browser uploads)."""
    import base64

    def box(x0: float, y0: float, x1: float, y1: float) -> dict[str, Any]:
        return {"type": "Polygon", "coordinates": [[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]]}

    land = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": g}
        for g in (box(10.704, 59.882, 10.706, 59.883), box(10.69, 59.87, 10.72, 59.881))]}
    return base64.b64encode(json.dumps(land).encode()).decode()


# String properties no template reaches, each with why.
UNREACHED: dict[tuple[str, str], str] = {}


def _operations(schema: Schema) -> list[tuple[str, str, dict[str, Any]]]:
    return [(m.upper(), p, op) for p, ops in schema.doc["paths"].items() for m, op in ops.items()]


def _check_answer(r: httpx.Response, what: str, field: Path_ | None, hostile: str) -> None:
    assert r.status_code < 500, (what, r.status_code, r.text[:500])
    ctype = r.headers.get("content-type", "")
    if ctype.startswith("application/json"):
        body = r.json()
        if r.status_code == 422 and field is not None:
            locs = [e["loc"] for e in body["detail"]]
            want = ["body", *field]
            if hostile in REFUSED_IN_BODY:
                assert any(loc[: len(want)] == want for loc in locs) or field[-1] is None and any(
                    loc[: len(want) - 1] == want[:-1] for loc in locs), (what, locs)
            else:
                key = next((p for p in reversed(field) if isinstance(p, str)), None)
                assert key is None or any(key in loc for loc in locs) or any(
                    loc[: len(want) - 1] == want[:-1] for loc in locs), (what, locs)
    elif r.status_code >= 400:
        raise AssertionError((what, r.status_code, ctype, r.text[:300]))


def _fill_url(path: str, op: dict[str, Any], targets: dict[str, Any], hostile: tuple[str, str] | None
              ) -> tuple[str, dict[str, Any]]:
    """The URL with real ids (or `hostile` in one parameter) and the query (required ones valid)."""
    params = {}
    url = path
    for p in op.get("parameters", []):
        name, where = p["name"], p["in"]
        value = hostile[1] if hostile is not None and hostile[0] == name else None
        if where == "path":
            url = url.replace("{" + name + "}", value if value is not None else quote(str(targets["path"][name])))
        elif where == "query" and (value is not None or p.get("required")):
            params[name] = value if value is not None else targets["query"][name]
    return url, params


def _send(c: httpx.Client, method: str, url: str, params: dict[str, Any], body: Any = None) -> httpx.Response:
    query = "&".join(f"{k}={v if isinstance(v, str) and '%' in v else quote(str(v), safe='')}"
                     for k, v in params.items())
    full = url + ("?" + query if query else "")
    content = None if body is None else json.dumps(body).encode()
    headers = {"content-type": "application/json"} if content is not None else {}
    return c.request(method, httpx.URL(full) if not full.startswith("/") else full, content=content,
                     headers=headers)


def _cases(fast: bool) -> list[str]:
    return list(HOSTILE) if not fast else ["surrogate_hi", "nul", "rtl", "emoji", "long"]


# Fast: 5 of the texts, and for templates of more than 40 string fields (a whole scenario) every other text per
# field (each field still gets one refused and one stored kind). Slow: every text in every field.
@pytest.mark.parametrize("fast", [True, pytest.param(False, marks=pytest.mark.slow, id="every-text")],
                         ids=lambda f: "bounded" if f is True else None)
def test_every_string_of_every_route_takes_hostile_text_without_a_500(srv: ServerProcess, targets: dict[str, Any],
                                                                        fast: bool) -> None:
    with httpx.Client(base_url=srv.base_url, timeout=120) as c:
        schema = Schema(c.get("/openapi.json").json())
        probes = 0
        reached: set[tuple[str, str]] = set()
        wanted: set[tuple[str, str]] = set()
        for method, path, op in _operations(schema):
            what = f"{method} {path}"
            # Parameters (path and query) with every hostile text, in URL form.
            for p in op.get("parameters", []):
                if not schema.is_string(p["schema"]):
                    continue
                for case in HOSTILE:
                    url, params = _fill_url(path, op, targets, (p["name"], url_form(HOSTILE[case])))
                    if method == "DELETE":
                        continue  # aimed at a real id, a DELETE removes it: hostile ids below do not
                    body = None
                    if "requestBody" in op:
                        body = targets["bodies"][(method, path)][0]
                    r = _send(c, method, url, params, body)
                    probes += 1
                    _check_answer(r, f"{what} {p['name']}={case}", None, case)
            # DELETE with hostile ids (never a real one).
            if method == "DELETE":
                for case in HOSTILE:
                    names = [p["name"] for p in op.get("parameters", []) if p["in"] == "path"]
                    url = path
                    for name in names:
                        url = url.replace("{" + name + "}", url_form(HOSTILE[case]))
                    r = _send(c, method, url, {})
                    probes += 1
                    assert r.status_code in (404, 422), (what, case, r.status_code, r.text[:300])
            # The body: every string field of every template.
            if "requestBody" not in op:
                continue
            ref = op["requestBody"]["content"]["application/json"]["schema"]
            wanted |= schema.string_props(ref)
            url, params = _fill_url(path, op, targets, None)
            for template in targets["bodies"][(method, path)]:
                r = _send(c, method, url, params, template)
                assert r.status_code in (200, 201, 202, 409, 429), (what, "template", r.status_code, r.text[:800])
                fields = list(schema.string_paths(ref, template, [], reached))
                for k, field in enumerate(fields):
                    cases = _cases(fast)
                    for case in cases if len(fields) < 40 or not fast else cases[k % 2::2]:
                        for as_key in ((False, True) if field[-1] is None else (False,)):
                            body = with_value(template, field, HOSTILE[case], as_key=as_key)
                            r = _send(c, method, url, params, body)
                            probes += 1
                            _check_answer(r, f"{what} {field} {case} key={as_key}", field, case)
        missing = wanted - reached - set(UNREACHED)
        assert not missing, f"string fields no template reaches: {sorted(missing)}"
        assert c.get("/api/health").status_code == 200
        print(f"{probes} probes")


# ---- schemathesis over HTTP ------------------------------------------------------------------------------------

EXAMPLES = 6  # per operation (x ~45 operations); `-m slow` runs SLOW_EXAMPLES
SLOW_EXAMPLES = 60


def _schemathesis_case(case: Any, targets: dict[str, Any], k: int) -> None:
    # Half of the examples aim at ids that exist (the rest keep the generated ones: unknown ids, bad shapes).
    if k % 2 == 0 and case.method != "DELETE":
        for name in list(case.path_parameters or {}):
            if name in targets["path"]:
                case.path_parameters[name] = targets["path"][name]
    case.call_and_validate(checks=[not_a_server_error], timeout=120)


def _schemathesis_over_http(srv: ServerProcess, targets: dict[str, Any], examples: int, derandomize: bool) -> None:
    """Every operation of the live server's schema, `examples` generated requests each, over HTTP.

    (Driven per operation from here: schemathesis's pytest fixture loader does not run under this pytest.)"""
    schema = schemathesis.openapi.from_url(f"{srv.base_url}/openapi.json")
    failures: list[str] = []
    n_ops = 0
    calls = iter(range(10**9))
    for result in schema.get_all_operations():
        op = result.ok()
        n_ops += 1

        @given(case=op.as_strategy())
        @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck),
                  derandomize=derandomize, database=None, phases=[Phase.explicit, Phase.generate])
        def run(case: Any) -> None:
            _schemathesis_case(case, targets, next(calls))

        try:
            run()
        except Exception as exc:  # collect every operation's failure, then fail once with all of them
            failures.append(f"{op.method.upper()} {op.path}: {type(exc).__name__}: {str(exc)[:600]}")
    sent = next(calls)
    print(f"schemathesis: {n_ops} operations, {sent} requests")
    assert n_ops >= 40 and sent >= n_ops, (n_ops, sent)
    assert not failures, "\n".join(failures)
    with srv.client() as c:
        assert c.get("/api/health").status_code == 200


def test_schemathesis_requests_over_http_are_never_a_500(srv: ServerProcess, targets: dict[str, Any]) -> None:
    _schemathesis_over_http(srv, targets, EXAMPLES, derandomize=True)


@pytest.mark.slow
def test_schemathesis_requests_over_http_are_never_a_500_at_length(srv: ServerProcess, targets: dict[str, Any]
                                                                   ) -> None:
    _schemathesis_over_http(srv, targets, SLOW_EXAMPLES, derandomize=False)
