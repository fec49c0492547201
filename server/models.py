"""Pydantic models at the API boundary, in families (RunCreate / RunPublic / RunDetail / RunList, ...)."""

from __future__ import annotations

from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from rsv_engine.mission.presets import preset_names
from rsv_engine.mission.scenario import Scenario

__all__ = [
    "ConfigPublic",
    "EventPublic",
    "FindingPublic",
    "OneWayPublic",
    "Health",
    "LimitsPublic",
    "Message",
    "PresetInfo",
    "PlanCreate",
    "PlanList",
    "PlanPublic",
    "PlanSummary",
    "PlanUpdate",
    "PlanWarning",
    "PresetList",
    "RunCreate",
    "RunCreated",
    "RunUpdate",
    "RunDetail",
    "RunList",
    "RunMode",
    "RunPublic",
    "RunStatus",
    "ACTIVE_STATUSES",
    "ENDED_STATUSES",
]

RunStatus = Literal["queued", "running", "paused", "finished", "stopped", "failed", "interrupted"]
RunMode = Literal["live", "batch"]
ACTIVE_STATUSES: frozenset[str] = frozenset({"queued", "running", "paused"})
ENDED_STATUSES: frozenset[str] = frozenset({"finished", "stopped", "failed", "interrupted"})

if TYPE_CHECKING:  # a Literal of the names known when the module loads: a str to the type checker
    PresetName = str
else:
    PresetName = Literal[tuple(preset_names())]
Speed = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
Duration = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]


class Message(BaseModel):
    """An error or a short answer: {"detail": "..."}."""

    detail: str


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str


class LimitsPublic(BaseModel):
    """The service's configured limits (RSV_MAX_*)."""

    max_vehicles: int
    max_duration_s: float
    max_density_components: int
    max_polygon_vertices: int
    max_path_nodes: int = Field(description="nodes of the water's path graph (RSV_MAX_PATH_NODES)")
    max_body_bytes: int
    max_concurrent_runs: int
    max_ws_clients: int
    max_speed: float


class DisplayPublic(BaseModel):
    """How every view shows the modes and the energy margin (one definition: rsv_engine.control.modes)."""

    modes: list[str] = Field(description="mode names in code order (a log's mode codes index this list)")
    mode_labels: dict[str, str] = Field(description="the word shown for each mode")
    mode_colors: dict[str, str] = Field(description="#rrggbb per mode")
    margin_warn_mv: float = Field(description="a battery whose margin h_en is below this is a warning (amber), mV")
    margin_danger_mv: float = Field(description="below this the boat is using its reserve (red), mV")
    margin_colors: dict[str, str] = Field(description="#rrggbb of a battery: ok, warn, danger")
    vehicle_palette: list[str] = Field(description="#rrggbb of the first vehicles (then golden-angle hues)")


class ConfigPublic(BaseModel):
    """What the dashboard needs to know to talk to this server."""

    version: str
    viser_port: int | None = Field(
        description="internal loopback port of viser (None when it is not running); browsers open /viser/"
    )
    auth_required: bool = Field(description="True when X-API-Key (or ?api_key= on WebSockets) is needed")
    limits: LimitsPublic
    frame_rate_hz: float
    display: DisplayPublic
    basemap_url: str | None = Field(None, description="XYZ tile URL template (RSV_BASEMAP_URL); None: no basemap")
    basemap_attribution: str = Field("", description="its attribution (RSV_BASEMAP_ATTRIBUTION)")


class PresetInfo(BaseModel):
    name: str
    description: str
    n_vehicles: int
    n_stations: int
    duration_s: float


class PresetList(BaseModel):
    items: list[PresetInfo]


RunName = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=120)]
PlanId = Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{32}$")]


class RunCreate(BaseModel):
    """Start a run from a preset, a saved plan or a full scenario. `duration_s` overrides the scenario's duration."""

    model_config = ConfigDict(extra="forbid")

    preset: PresetName | None = Field(None, description="a built-in scenario (see GET /api/presets)")
    plan: PlanId | None = Field(None, description="the id of a saved plan (see GET /api/scenarios)")
    scenario: Scenario | None = Field(None, description="a full scenario (exclusive with preset and plan)")
    name: RunName | None = Field(None, description="the run's name (default: the scenario's, or the plan's)")
    source: Annotated[str, StringConstraints(pattern=r"^run:[0-9a-f]{32}$")] | None = Field(
        None, description="'run:<id>' when the scenario is that run's (run again); shown in the runs list"
    )
    mode: RunMode = Field("live", description="live: paced, streamed, editable; batch: as fast as possible")
    speed: Speed = Field(1.0, description="live pacing, x real time (0 = as fast as possible)")
    duration_s: Duration | None = Field(None, description="override of the scenario's duration_s")
    allow_infeasible: bool = Field(
        False, description="run even when the plan-time check finds the plan infeasible (else 422 naming the "
        "findings; see POST /api/scenarios/check)"
    )

    @model_validator(mode="after")
    def _one_source(self) -> RunCreate:
        if sum(x is not None for x in (self.preset, self.scenario, self.plan)) != 1:
            raise ValueError("give exactly one of 'preset', 'plan' or 'scenario'")
        return self


class RunUpdate(BaseModel):
    """Change what is editable of a run after the fact: its name."""

    model_config = ConfigDict(extra="forbid")

    name: RunName


class EventPublic(BaseModel):
    """An engine event (mode switch, coverage achieved/lost, alert)."""

    model_config = ConfigDict(populate_by_name=True)

    t_s: float
    kind: str
    vehicle: str | None = None
    from_: str | None = Field(None, alias="from")
    to: str | None = None
    energy_mv: float | None = None
    message: str | None = None


class RunPublic(BaseModel):
    """A run as listed."""

    id: str = Field(description="uuid4 hex")
    status: RunStatus
    mode: RunMode
    name: str = Field(description="the run's name (editable; the scenario's name by default)")
    source: str | None = Field(
        None, description="'preset:<name>', 'plan:<id>', 'run:<id>' (run again) or None (a posted scenario)"
    )
    source_name: str | None = Field(None, description="the preset's or plan's name (of `source`)")
    created: datetime
    updated: datetime
    speed: float
    sim_time_s: float = Field(description="simulated time reached")
    duration_s: float = Field(description="simulated time the run will reach")
    error: str | None = Field(None, description="why a run failed or was interrupted")


class FindingPublic(BaseModel):
    """A plan-time feasibility finding: what the plan cannot do (infeasible) or may not (doubtful), with a fix."""

    loc: list[str | int] = Field(description="the scenario field, e.g. ['vehicles', 3, 'energy_mv']")
    severity: Literal["infeasible", "doubtful"]
    code: str = Field(description="e.g. start_below_reserve, boat_cut_off, unreachable_water, one_way_channel, "
                      "dock_overloaded, dock_queue, dock_busy, low_availability")
    msg: str
    subject: str | None = Field(None, description="the boat or dock id, 'region' or 'fleet'")
    location: tuple[float, float] | None = Field(None, description="[x, y] in m where to look")
    path: list[tuple[float, float]] | None = Field(None, description="a polyline [[x, y], ...] (one-way channels)")

    @classmethod
    def of(cls, finding: Any) -> FindingPublic:
        return cls(loc=list(finding.loc), severity=finding.severity, code=finding.code, msg=finding.message,
                   subject=finding.subject, location=finding.location,
                   path=list(finding.path) if finding.path is not None else None)


class OneWayPublic(BaseModel):
    """Water too narrow for two boats to pass: boats take it one at a time."""

    path: list[tuple[float, float]] = Field(description="[[x, y], ...] in m along the channel")
    width_m: float
    needed_m: float = Field(description="the width two-way traffic needs: 2 clearance + d_safe + margin")


class RunCreated(RunPublic):
    """A started run, with the plan-time check's doubtful findings (and the infeasible ones it was allowed)."""

    warnings: list[FindingPublic] = Field(default_factory=list)
    checking: bool = Field(
        False, description="the plan-time check was too costly for the request (water above "
        "RSV_SYNC_CHECK_MAX_PATH_NODES reflex corners): the run runs it first and fails with its findings if the "
        "plan is infeasible; `warnings` is then empty")


class RunDetail(RunPublic):
    """A run with its latest metrics and events."""

    metrics: dict[str, float | int | None] = Field(default_factory=dict)
    n_events: int = 0
    events: list[EventPublic] = Field(default_factory=list, description="the last events (at most 100)")
    n_edits: int = 0
    has_log: bool = False
    scenario: dict[str, Any] | None = Field(None, description="the scenario as submitted (before live edits)")
    edits: list[dict[str, Any]] = Field(
        default_factory=list, description='every applied live edit {"t_s", "step", "edit"}, oldest first'
    )


class RunList(BaseModel):
    items: list[RunPublic]
    total: int
    offset: int
    limit: int


class PlanWarning(BaseModel):
    """Something a planner should know before running (the scenario is valid nonetheless)."""

    loc: list[str | int] = Field(description="the field, e.g. ['vehicles', 3]")
    level: Literal["warning", "danger"]
    msg: str


PlanName = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=120)]
PlanDescription = Annotated[str, StringConstraints(max_length=2000)]


class PlanCreate(BaseModel):
    """A named scenario to save."""

    model_config = ConfigDict(extra="forbid")

    name: PlanName
    description: PlanDescription = ""
    scenario: Scenario


class PlanUpdate(BaseModel):
    """Replace a saved plan's name, description and/or scenario."""

    model_config = ConfigDict(extra="forbid")

    name: PlanName | None = None
    description: PlanDescription | None = None
    scenario: Scenario | None = None


class PlanSummary(BaseModel):
    """A saved plan as listed."""

    id: str
    name: str
    description: str
    created: datetime
    updated: datetime
    n_vehicles: int
    n_stations: int
    duration_s: float


class PlanPublic(PlanSummary):
    """A saved plan in full, with its plan-time warnings."""

    scenario: Scenario
    warnings: list[PlanWarning] = Field(default_factory=list)


class PlanList(BaseModel):
    items: list[PlanSummary]
    total: int
    offset: int
    limit: int


Summary = dict[str, Any]
