"""Service settings: one `Settings` read from `RSV_*` environment variables (command-line flags win)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

__all__ = ["LOG_MB_PER_VEHICLE_MINUTE", "Settings", "default_static_dir"]

# Log size of a run, MB per simulated minute per vehicle (the one place to change when the recorder changes).
# It is an upper bound of what benchmarks/recorder_bench.py measures for the presets (docs/PERFORMANCE.md), with
# a margin: a run's log is refused up front rather than cut at the cap.
# The estimate adds LOG_MB_BASE for the static scene and the summary.
LOG_MB_PER_VEHICLE_MINUTE = 0.13
LOG_MB_BASE = 0.05

_REPO_ROOT = Path(__file__).resolve().parents[2]


def default_static_dir() -> Path:
    """`./web_static` if it exists, else the one next to the `server` package (a source checkout)."""
    here = Path.cwd() / "web_static"
    return here if here.is_dir() else _REPO_ROOT / "web_static"


class Settings(BaseSettings):
    """Every knob of the service. Limits are documented here and served at `GET /api/config`."""

    model_config = SettingsConfigDict(env_prefix="RSV_", extra="ignore", env_ignore_empty=True)

    host: str = Field("127.0.0.1", description="bind address of the API (viser always binds 127.0.0.1)")
    port: int = Field(8000, ge=0, le=65535, description="API port")
    viser_port: int = Field(
        0, ge=0, le=65535, description="internal loopback port of viser (0: any free one); browsers use /viser/"
    )
    viser_enabled: bool = Field(True, description="start the viser viewer (server/viewer.py) if it exists")
    data_dir: Path = Field(Path("./runs"), description="registry (runs.sqlite3) and logs (logs/<id>.mcap)")
    static_dir: Path = Field(default_factory=default_static_dir, description="the dashboard, served at /")
    api_key: SecretStr | None = Field(
        None, description="when set, every route but /api/health, /api/config, /docs and / needs X-API-Key"
    )
    allowed_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="extra WebSocket origins (comma-separated or JSON list; '*' allows all). The server's own "
        "host and http(s)://127.0.0.1|localhost on any port are always allowed.",
    )
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Host header values served (comma-separated or JSON list; '*' allows all, '*.example.org' a "
        "domain), besides the bind host, localhost, 127.0.0.1 and [::1] (DNS-rebinding guard, HTTP and WebSocket).",
    )
    log_level: Literal["critical", "error", "warning", "info", "debug"] = "info"
    basemap_url: str = Field(
        "https://tile.openstreetmap.org/{z}/{x}/{y}.png",
        description="XYZ tile URL template of the map under a plan with a geographic origin (web mercator; the "
        "default is OpenStreetMap's standard tiles, see its tile usage policy); 'none' turns the basemap off",
    )
    basemap_attribution: str = Field(
        "© OpenStreetMap contributors", description="attribution shown on the map for basemap_url's tiles"
    )

    # Limits (documented, configurable).
    max_vehicles: int = Field(200, ge=1, le=2000, description="vehicles per scenario")
    max_duration_s: float = Field(86_400.0, gt=0, le=86_400.0, description="simulated duration per run (s)")
    max_density_components: int = Field(64, ge=0, le=256, description="Gaussian components of the density")
    max_polygon_vertices: int = Field(6000, ge=3, le=20_000, description="vertices of the region polygon")
    max_path_nodes: int = Field(
        5000, ge=0, le=20_000, description="reflex corners of the water after the clearance, where paths bend: "
        "the navigation set-up and its per-goal fields grow with them (RSV_MAX_PATH_NODES; 422 naming region above it)")
    sync_check_max_path_nodes: int = Field(
        200, ge=0, le=20_000, description="reflex corners of the water up to which POST /api/runs runs the plan-time "
        "check on the request (422 if infeasible); above it the run is accepted and checks first, failing with the "
        "findings (server/runs/precheck.py)")
    max_body_bytes: int = Field(1_048_576, ge=1024, description="request body size (413 above)")
    max_concurrent_runs: int = Field(8, ge=1, description="queued + running + paused runs (429 above)")
    max_connections: int = Field(1000, ge=1, description="open HTTP connections (`rsv serve`; 503 beyond)")
    header_timeout_s: float = Field(10.0, gt=0, description="time a new connection has to send its request "
                                    "headers before it is closed (`rsv serve`)")
    max_active_sweeps: int = Field(2, ge=1, description="queued + running sweeps (429 beyond)")
    max_active_dock_plans: int = Field(1, ge=1, description="running dock searches (429 beyond)")
    max_ws_clients: int = Field(64, ge=1, description="WebSocket stream clients per run")
    max_speed: float = Field(1000.0, gt=0, description="largest pacing factor (x real time)")
    max_log_mb: float = Field(
        2048.0, gt=0, description="log size per run (MB): estimated at submission (422 naming duration_s), "
        "enforced while it runs (the run stops as failed with a finished log)"
    )
    min_free_mb: float = Field(512.0, ge=0, description="free space the data dir keeps: new runs get 507 below it")
    log_mb_per_vehicle_minute: float = Field(
        LOG_MB_PER_VEHICLE_MINUTE, gt=0, description="rate of the log-size estimate (MB per simulated minute, vehicle)"
    )

    # Execution.
    batch_executor: Literal["process", "thread"] = Field("process", description="batch-run executor")
    executor: Literal["process", "dask"] = Field(
        "process", description="where batch runs and sweeps execute: the local pool (RSV_BATCH_EXECUTOR) or Dask")
    dask_scheduler: str | None = Field(None, description="Dask scheduler address (default: an embedded LocalCluster)")
    max_sweep_runs: int = Field(2000, ge=1, le=10_000, description="runs per sweep")
    batch_workers: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=1, description="pool size")
    frame_rate_hz: float = Field(20.0, gt=0, le=100, description="stream frame rate (wall time)")
    shutdown_timeout_s: float = Field(10.0, gt=0, description="time given to runs to finish their logs")

    @field_validator("allowed_origins", "allowed_hosts", mode="before")
    @classmethod
    def _split_origins(cls, value: Any) -> Any:
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                import json

                return json.loads(text)
            return [o.strip() for o in text.split(",") if o.strip()]
        return value

    @field_validator("api_key", mode="after")
    @classmethod
    def _no_placeholder(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and value.get_secret_value().strip().lower() in {"changeme", "changethis", ""}:
            raise ValueError("RSV_API_KEY is a placeholder: choose a real secret")
        return value

    def served_hosts(self) -> frozenset[str]:
        """Host names (lower case, IPv6 without brackets) the server answers for: RSV_ALLOWED_HOSTS, the bind
        host and the loopback names (a rebinding attack never sends those: its Host is the attacker's name)."""
        names = {*self.allowed_hosts, self.host, "localhost", "127.0.0.1", "::1"}
        return frozenset(h.strip().lower().removeprefix("[").removesuffix("]") for h in names)

    @property
    def registry_path(self) -> Path:
        """The SQLite registry file."""
        return self.data_dir / "runs.sqlite3"

    @property
    def logs_dir(self) -> Path:
        """Where run logs live (`<run_id>.mcap`)."""
        return self.data_dir / "logs"

    @property
    def control_dir(self) -> Path:
        """Stop flags and progress files shared with batch workers."""
        return self.data_dir / "control"
