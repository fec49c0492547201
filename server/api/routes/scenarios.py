"""Saved plans (named scenarios): create, list, read, replace, delete; GeoJSON export; plan-time checks."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Response, status
from pydantic import BaseModel, ConfigDict, Field
from starlette.convertors import Convertor, register_url_convertor

from rsv_engine.mission.geojson import GeoJSONError, geojson_to_scenario, scenario_to_geojson
from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import Scenario, scenario_json_schema
from rsv_engine.sim import feasibility
from server.api.deps import ManagerDep, OffsetQuery, PageLimitQuery
from server.api.routes.runs import TOO_LARGE
from server.models import (
    FindingPublic,
    Message,
    OneWayPublic,
    PlanCreate,
    PlanList,
    PlanPublic,
    PlanSummary,
    PlanUpdate,
    PlanWarning,
)
from server.runs.manager import RunLimitError, RunManager, RunNotFound
from server.runs.plans import PLAN_ID_RE, PlanRecord, plan_warnings

__all__ = ["router"]

router = APIRouter(prefix="/api/scenarios", tags=["scenarios"])


class _PlanIdConvertor(Convertor[str]):
    """Plan ids in paths: /api/scenarios/schema and /check never match /{plan_id} (PUT on them is a 405)."""

    regex = "[0-9a-f]{32}"

    def convert(self, value: str) -> str:
        return value

    def to_string(self, value: str) -> str:
        return value


register_url_convertor("plan_id", _PlanIdConvertor())

PlanIdDep = Annotated[str, Path(pattern=PLAN_ID_RE, description="plan id (uuid4 hex)")]
PLAN_NOT_FOUND: dict[int | str, dict[str, object]] = {404: {"model": Message, "description": "unknown plan"}}


class PlanCheck(BaseModel):
    """A scenario to check without saving it."""

    model_config = ConfigDict(extra="forbid")  # an unknown field is a 422, as on every other route

    scenario: Scenario


class PlanCheckResult(BaseModel):
    """The plan-time warnings and feasibility findings of a valid scenario (an invalid one is a 422 naming
    every invalid field)."""

    warnings: list[PlanWarning]
    scenario: Scenario = Field(description="the scenario as validated (defaults filled, a GeoJSON region in m)")
    feasible: bool = Field(True, description="no infeasible finding: POST /api/runs accepts it as it is")
    findings: list[FindingPublic] = Field(default_factory=list, description="infeasible first, then doubtful")
    one_way: list[OneWayPublic] = Field(default_factory=list, description="channels boats take one at a time")
    availability: float | None = Field(
        None, description="expected fraction of the fleet covering (the rest charging, queued or in transit)"
    )


def _summary(rec: PlanRecord) -> PlanSummary:
    sc = rec.scenario
    return PlanSummary(
        id=rec.id,
        name=rec.name,
        description=rec.description,
        created=rec.created,
        updated=rec.updated,
        n_vehicles=len(sc.get("vehicles", [])),
        n_stations=len(sc.get("stations", [])),
        duration_s=float(sc.get("duration_s", 0.0)),
    )


def _public(rec: PlanRecord) -> PlanPublic:
    scenario = Scenario.model_validate(rec.scenario)
    warnings = [PlanWarning.model_validate(w) for w in plan_warnings(scenario)]
    return PlanPublic(**_summary(rec).model_dump(), scenario=scenario, warnings=warnings)


def _get(manager: RunManager, plan_id: str) -> PlanRecord:
    rec = manager.plans.get(plan_id)
    if rec is None:
        raise RunNotFound("unknown plan")
    return rec


@router.get("/schema", response_model=dict[str, Any], summary="The JSON schema of a scenario")
async def read_schema() -> dict[str, Any]:
    """Every field with its type, unit (in the description), range and default: the plan editor's form."""
    return scenario_json_schema()


@router.post(
    "/check", response_model=PlanCheckResult, responses=TOO_LARGE, summary="Check a scenario without saving it"
)
def check_scenario(body: PlanCheck, manager: ManagerDep) -> PlanCheckResult:
    """422 naming every invalid field (or limit exceeded); else the plan-time warnings and the feasibility
    findings (infeasible ones make POST /api/runs answer 422 unless `allow_infeasible`)."""
    manager.validate_scenario(body.scenario, loc=["body", "scenario"])
    warnings = [PlanWarning.model_validate(w) for w in plan_warnings(body.scenario)]
    report = feasibility.check(body.scenario)
    return PlanCheckResult(
        warnings=warnings, scenario=body.scenario, feasible=report.feasible,
        findings=[FindingPublic.of(f) for f in report.findings],
        one_way=[OneWayPublic(path=list(s.path), width_m=s.width_m, needed_m=s.needed_m) for s in report.one_way],
        availability=report.availability,
    )


class GeoJSONImport(BaseModel):
    """GeoJSON in lon/lat to turn into a scenario (water polygon, docks and boats as Points)."""

    model_config = ConfigDict(extra="forbid")

    geojson: dict[str, Any]
    name: str | None = Field(None, max_length=64)


@router.post(
    "/geojson",
    response_model=PlanCheckResult,
    responses=TOO_LARGE,
    summary="A scenario from GeoJSON (not saved)",
)
def import_geojson(body: GeoJSONImport, manager: ManagerDep) -> PlanCheckResult:
    """The first Polygon is the water (holes: islands), projected to local metres around its centre (the
    scenario's `geo`); Points with `properties.kind` "dock"/"boat" become docks and boats; the other fields
    are the paper preset's. 422 naming the field when the result is not a valid scenario."""
    from pydantic import ValidationError

    from server.core.limits import limit_error

    try:
        data = geojson_to_scenario(body.geojson, get_preset("paper"), name=body.name)
        scenario = Scenario.model_validate(data)
    except GeoJSONError as exc:
        path, _, msg = str(exc).partition(": ")
        loc = [int(p) if p.isdigit() else p for p in path.split(".")]
        raise RunLimitError([limit_error(["body", *loc], msg, type_="value_error")]) from None
    except ValidationError as exc:
        errors = [limit_error(["body", "geojson", *e["loc"]], e["msg"], type_="value_error") for e in exc.errors()]
        raise RunLimitError(errors) from None
    manager.validate_scenario(scenario, loc=["body", "geojson"])
    warnings = [PlanWarning.model_validate(w) for w in plan_warnings(scenario)]
    return PlanCheckResult(warnings=warnings, scenario=scenario)


@router.post(
    "", response_model=PlanPublic, status_code=status.HTTP_201_CREATED, responses=TOO_LARGE, summary="Save a plan"
)
def create_plan(body: PlanCreate, manager: ManagerDep, response: Response) -> PlanPublic:
    """Save a named scenario (checked against the service's limits)."""
    manager.validate_scenario(body.scenario, loc=["body", "scenario"])
    rec = manager.plans.create(body.name, body.scenario, body.description)
    response.headers["Location"] = f"/api/scenarios/{rec.id}"
    return _public(rec)


@router.get("", response_model=PlanList, summary="List saved plans (most recently changed first)")
def list_plans(
    manager: ManagerDep,
    offset: OffsetQuery = 0,
    limit: PageLimitQuery = 100,
    search: Annotated[str | None, Query(max_length=120, description="a substring of the name")] = None,
) -> PlanList:
    """A page of plans."""
    items, total = manager.plans.list(offset=offset, limit=limit, search=search)
    return PlanList(items=[_summary(r) for r in items], total=total, offset=offset, limit=limit)


@router.get("/{plan_id:plan_id}", response_model=PlanPublic, responses=PLAN_NOT_FOUND, summary="One plan")
def read_plan(plan_id: PlanIdDep, manager: ManagerDep) -> PlanPublic:
    """The plan with its scenario and plan-time warnings."""
    return _public(_get(manager, plan_id))


@router.get(
    "/{plan_id:plan_id}/geojson",
    response_model=dict[str, Any],
    responses=PLAN_NOT_FOUND,
    summary="The plan as GeoJSON",
)
def read_plan_geojson(plan_id: PlanIdDep, manager: ManagerDep) -> dict[str, Any]:
    """A FeatureCollection: the water (polygon with islands as holes), docks and boats; lon/lat when the
    scenario has a geographic origin, else local metres (`properties.crs` says which)."""
    return scenario_to_geojson(Scenario.model_validate(_get(manager, plan_id).scenario))


@router.put(
    "/{plan_id:plan_id}",
    response_model=PlanPublic,
    responses={**PLAN_NOT_FOUND, **TOO_LARGE},
    summary="Change a plan",
)
def update_plan(plan_id: PlanIdDep, body: PlanUpdate, manager: ManagerDep) -> PlanPublic:
    """Replace the name, description and/or scenario of a plan."""
    _get(manager, plan_id)
    if body.scenario is not None:
        manager.validate_scenario(body.scenario, loc=["body", "scenario"])
    rec = manager.plans.update(plan_id, name=body.name, scenario=body.scenario, description=body.description)
    if rec is None:
        raise RunNotFound("unknown plan")
    return _public(rec)


@router.delete(
    "/{plan_id:plan_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    response_class=Response,
    responses=PLAN_NOT_FOUND,
    summary="Delete a plan",
)
def delete_plan(plan_id: PlanIdDep, manager: ManagerDep) -> Response:
    """Remove a plan (runs started from it keep their scenario)."""
    if not manager.plans.delete(plan_id):
        raise RunNotFound("unknown plan")
    return Response(status_code=status.HTTP_204_NO_CONTENT)
