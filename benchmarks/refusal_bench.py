"""How long the service takes to refuse oversized requests (in-process app, TestClient): each must be a 422 in
well under a second, because the size is checked from the request's numbers before any run is built.

    .venv/bin/python benchmarks/refusal_bench.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from fastapi.testclient import TestClient

from rsv_engine.mission.presets import random_fleet
from server.core.config import Settings
from server.main import create_app


def _sweep(**kw: object) -> dict[str, object]:
    return {"name": "probe", "base": {"preset": "paper"}, "set": {"duration_s": 1.0},
            "axes": [{"path": "seed", "values": [0]}], **kw}


def main() -> None:
    count = lambda n: [{"path": "vehicles.count", "values": [n]}]  # noqa: E731
    fleet201 = random_fleet(201, size_m=2000.0).model_dump(mode="json")
    probes = {
        "sweep vehicles.count 10^6": ("/api/sweeps", _sweep(axes=count(10**6))),
        "sweep vehicles.count 10^9": ("/api/sweeps", _sweep(axes=count(10**9))),
        "sweep 10 000 points x 200 boats": ("/api/sweeps", _sweep(axes=[*count(200), {
            "path": "seed", "low": 0, "high": 9999, "num": 10_000, "integer": True}])),
        "sweep lhs 10 000 samples": ("/api/sweeps", _sweep(axes=[{"path": "seed", "low": 0, "high": 10}],
                                                        mode="lhs", samples=10_000)),
        "dock plan budget 50x100x50": ("/api/plan-docks", {"base": {"preset": "paper"}, "docks": 50,
                                                           "maxiter": 100, "popsize": 50}),
        "sweep base.file /dev/zero": ("/api/sweeps", _sweep(base={"file": "/dev/zero"})),
        "sweep base of 201 boats": ("/api/sweeps", _sweep(base={"scenario": fleet201})),
        "run of 201 boats": ("/api/runs", {"scenario": fleet201, "mode": "batch", "duration_s": 1.0}),
    }
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp) / "data", viser_enabled=False, batch_executor="thread",
                            allowed_hosts=["testserver"])
        with TestClient(create_app(settings)) as c:
            c.post("/api/sweeps", json=_sweep(axes=count(10**6)))  # warm-up (imports)
            print(f"{'probe':<34} {'status':>6} {'ms':>8}")
            for name, (route, body) in probes.items():
                t0 = time.perf_counter()
                r = c.post(route, json=body)
                ms = 1e3 * (time.perf_counter() - t0)
                print(f"{name:<34} {r.status_code:>6} {ms:>8.1f}")


if __name__ == "__main__":
    main()
