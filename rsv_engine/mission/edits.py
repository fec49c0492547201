"""Live parameter edits: one validated code path for the REST API, the viser GUI and log replay."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field, ValidationError

from rsv_engine.mission.scenario import (
    MAX_DENSITY_COMPONENTS,
    MAX_GAIN,
    DensitySpec,
    Gains,
    GaussianSpec,
    Ident,
    Point2,
    RadiusM,
    Scenario,
    _Model,
    bounded,
    field_errors,
)

MAX_SPEED_FACTOR = 1e6  # pacing: x real time
GainValue = Annotated[float, bounded(ge=-MAX_GAIN, le=MAX_GAIN)]
SpeedFactor = Annotated[float, bounded(ge=0, le=MAX_SPEED_FACTOR)]

__all__ = ["EditError", "GainsPatch", "ParamEdit", "StationEdit", "apply_edit"]


class EditError(ValueError):
    """An edit that would make the scenario invalid. `field` is the dotted path of the offending input."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class StationEdit(_Model):
    id: Ident
    position: Point2 | None = Field(None, description="new [x, y] in m")
    radius_m: RadiusM | None = Field(None, description="new charging radius in m")


class GainsPatch(_Model):
    """Partial gains: only the named entries change, e.g. {"guidance": {"k_q_m_per_s": 2.0}}."""

    # Values are bounded here (1e308 / NaN refused naming the gain); each gain's own range applies on apply_edit.
    guidance: dict[str, GainValue] | None = None
    barrier: dict[str, GainValue] | None = None
    differentiator: dict[str, GainValue] | None = None
    observer: dict[str, GainValue] | None = None
    control: dict[str, GainValue] | None = None


class ParamEdit(_Model):
    """A live edit, applied at the next control step. Removals are applied before additions."""

    density: DensitySpec | None = Field(None, description="replace the whole density")
    remove_gaussians: list[Annotated[int, Field(strict=True, ge=0, lt=MAX_DENSITY_COMPONENTS)]] = Field(
        default_factory=list, max_length=256, description="indices of components to remove"
    )
    add_gaussians: list[GaussianSpec] = Field(default_factory=list, max_length=256)
    stations: list[StationEdit] = Field(default_factory=list, max_length=2000)
    gains: GainsPatch | None = None
    speed: SpeedFactor | None = Field(
        None, description="pacing, x real time (0 = as fast as possible)"
    )

    def is_empty(self) -> bool:
        return self == ParamEdit()


def apply_edit(scenario: Scenario, edit: ParamEdit) -> Scenario:
    """Return the scenario with `edit` applied, fully re-validated. Raises EditError naming the field."""
    update: dict[str, Any] = {}
    density = edit.density if edit.density is not None else scenario.density
    if edit.remove_gaussians or edit.add_gaussians:
        comps = list(density.components)
        for k in edit.remove_gaussians:
            if k >= len(comps):
                raise EditError("remove_gaussians", f"no component {k} (the density has {len(comps)})")
        keep = [c for k, c in enumerate(comps) if k not in set(edit.remove_gaussians)]
        comps = keep + list(edit.add_gaussians)
        kind = "gaussian_mixture" if comps else density.kind
        if not comps and density.kind == "gaussian_mixture":
            kind = "gaussian_mixture"
        density = DensitySpec(kind=kind, floor=density.floor, components=comps)
    if density is not scenario.density:
        update["density"] = density
    if edit.stations:
        index = scenario.station_index()
        stations = list(scenario.stations)
        for k, se in enumerate(edit.stations):
            if se.id not in index:
                raise EditError(f"stations.{k}.id", f"unknown station '{se.id}'")
            cur = stations[index[se.id]]
            stations[index[se.id]] = cur.model_copy(
                update={
                    "position": se.position if se.position is not None else cur.position,
                    "radius_m": se.radius_m if se.radius_m is not None else cur.radius_m,
                }
            )
        update["stations"] = stations
    if edit.gains is not None:
        merged = scenario.gains.model_dump()
        for group, values in edit.gains.model_dump(exclude_none=True).items():
            for name, value in values.items():
                if name not in merged[group]:
                    raise EditError(f"gains.{group}.{name}", "unknown gain")
                merged[group][name] = value
        try:
            update["gains"] = Gains.model_validate(merged)
        except ValidationError as exc:
            err = field_errors(exc)[0]
            raise EditError("gains." + ".".join(str(p) for p in err["loc"]), err["msg"]) from None
    if not update:
        return scenario
    data = scenario.model_dump()
    for key, value in update.items():
        data[key] = value.model_dump() if hasattr(value, "model_dump") else [s.model_dump() for s in value]
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        err = field_errors(exc)[0]
        loc = ".".join(str(p) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if not loc and ":" in msg:  # model-level checks name their field at the start of the message
            loc, msg = msg.split(":", 1)
        raise EditError(loc or "edit", msg.strip()) from None
