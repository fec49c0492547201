"""schemathesis over every route (in-process): no server errors, undocumented codes or schema violations."""

from __future__ import annotations

import atexit
import itertools
import shutil
import tempfile
from pathlib import Path
from typing import Any

import schemathesis
from hypothesis import HealthCheck, settings
from rsv_server_testing import make_settings, wait_for
from schemathesis.checks import not_a_server_error
from schemathesis.python.asgi import get_client
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
    unsupported_method,
)

from rsv_engine.mission.presets import get_preset
from server.main import create_app

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
    response_headers_conformance,
    negative_data_rejection,
    unsupported_method,
]


# schemathesis runs the app's lifespan itself (once, kept for the whole test), so the app lives at module level.
_DATA = Path(tempfile.mkdtemp(prefix="rsv-schemathesis-"))
atexit.register(shutil.rmtree, _DATA, ignore_errors=True)
# A body limit above what hypothesis generates (megabytes of hole rings): schema violations must meet the
# validation (422), not the size limit (413, tested in test_limits.py).
app = create_app(make_settings(_DATA / "data", max_duration_s=2.0, max_concurrent_runs=4, batch_workers=1,
                               max_body_bytes=64 * 1024 * 1024))  # fmt: skip
schema = schemathesis.openapi.from_asgi("/openapi.json", app)
_RUN_IDS: list[str] = []
_pick = itertools.count()


def real_runs() -> list[str]:
    """Runs to aim at (ended, paused, running), created once the lifespan is up."""
    if not _RUN_IDS:
        with get_client(app) as c:
            assert c.get("http://testserver/api/health").status_code == 200  # starts the lifespan
        manager = app.state.manager
        paper = get_preset("paper").model_copy(update={"duration_s": 0.3})
        finished = manager.create(paper, mode="live", speed=0.0).id
        wait_for(lambda: manager.get(finished).status == "finished")
        slow = paper.model_copy(update={"duration_s": 2.0})
        paused = manager.create(slow, mode="live", speed=1.0).id
        manager.pause(paused)
        running = manager.create(slow, mode="live", speed=0.01).id
        _RUN_IDS.extend([finished, paused, running])
    return _RUN_IDS


def _call(case: Any) -> None:
    run_ids = real_runs()
    if case.path_parameters and "run_id" in case.path_parameters:
        k = next(_pick) % (len(run_ids) + 1)
        if k < len(run_ids):  # most examples aim at a real run; the rest keep the generated (unknown) id
            case.path_parameters["run_id"] = run_ids[k]
    case.call_and_validate(checks=CHECKS)


# Saving and checking a plan take the same Scenario body as POST /api/runs, fuzzed at length there; a scenario
# example costs seconds to generate, so those three operations are left to tests/server/test_plans.py.
_PLAN_BODIES = dict(path_regex="^/api/scenarios", method=["POST", "PUT"])


@schema.exclude(**_PLAN_BODIES).parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_api_conforms_to_its_schema(case: Any) -> None:
    _call(case)


def test_schema_documents_every_route() -> None:
    paths = app.openapi()["paths"]
    assert set(paths) == {
        "/api/health",
        "/api/config",
        "/api/presets",
        "/api/presets/{name}",
        "/api/runs",
        "/api/runs/{run_id}",
        "/api/runs/{run_id}/summary",
        "/api/runs/{run_id}/pause",
        "/api/runs/{run_id}/resume",
        "/api/runs/{run_id}/stop",
        "/api/runs/{run_id}/params",
        "/api/runs/{run_id}/log.mcap",
        "/api/runs/{run_id}/scenario",
        "/api/runs/{run_id}/series",
        "/api/runs/{run_id}/frame",
        "/api/scenarios",
        "/api/scenarios/schema",
        "/api/scenarios/check",
        "/api/scenarios/geojson",
        "/api/scenarios/{plan_id}",
        "/api/scenarios/{plan_id}/geojson",
        "/api/sweeps",
        "/api/sweeps/{sweep_id}",
        "/api/sweeps/{sweep_id}/results",
        "/api/sweeps/{sweep_id}/plots",
        "/api/sweeps/{sweep_id}/plots/{name}",
        "/api/sweeps/{sweep_id}/runs/{index}/summary",
        "/api/sweeps/{sweep_id}/runs/{index}/open",
        "/api/sweeps/{sweep_id}/resume",
        "/api/plan-docks",
        "/api/plan-docks/{job_id}",
        "/api/plan-docks/{job_id}/scenario",
        "/api/plan-docks/{job_id}/convergence.png",
        "/api/geo/chart",
        "/api/coast/import",
    }
    for path, ops in paths.items():
        for method, op in ops.items():
            assert "200" in op["responses"] or "201" in op["responses"] or "204" in op["responses"], (path, method)
            if path.startswith("/api/runs/"):
                assert "404" in op["responses"], (path, method)
