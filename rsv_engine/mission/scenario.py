"""Scenario: the validated, JSON-serialisable description of a mission (pydantic v2 at the boundary)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Any, Literal

import shapely
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError
from shapely.geometry import LinearRing, Point, Polygon
from shapely.geometry.polygon import orient

__all__ = [
    "MAX_DENSITY_COMPONENTS",
    "MAX_DURATION_S",
    "MAX_POLYGON_VERTICES",
    "MAX_VEHICLES",
    "MAX_COORD_M",
    "BarrierGains",
    "BatterySpec",
    "ControlGains",
    "DensitySpec",
    "DifferentiatorGains",
    "DisturbanceChannel",
    "DisturbanceSpec",
    "Gains",
    "GaussianSpec",
    "GeoOrigin",
    "GuidanceGains",
    "ObserverGains",
    "RegionSpec",
    "Scenario",
    "SinusoidTerm",
    "StationSpec",
    "VehicleSpec",
    "VesselSpec",
    "field_errors",
]

# Documented limits of a scenario (the service may configure lower ones).
MAX_VEHICLES = 2000
MAX_DURATION_S = 86_400.0  # one day of simulated time
MAX_POLYGON_VERTICES = 20_000  # a charted coast with its islands (the navigation mesh scales to it)
MAX_DENSITY_COMPONENTS = 256

# Physical ranges. Every numeric field has one, so NaN, +-inf, 1e308 (which overflow GEOS and the integrator)
# are refused with the field's name; the defaults of Real / PosReal / NonNegReal bound what has no tighter one.
MAX_MAGNITUDE = 1e9  # the catch-all bound of Real / PosReal / NonNegReal
MAX_COORD_M = 1e6  # |x|, |y| of every point: 1000 km around the local origin
MAX_ANGLE_RAD = 2 * math.pi  # headings and phases: one turn either way
MAX_GAIN = 1e6  # differentiator, observer and kinetic-law gains
MAX_SPEED_M_PER_S = 100.0
MAX_ENERGY_MV = 1e5  # 100 V
MAX_TIME_CONSTANT_S = 1e3
MAX_FORCE_N = 1e7  # forces and moments (N, N m), disturbance amplitudes included
MAX_OMEGA_RAD_PER_S = 1e3
MAX_EXPONENT = 10.0  # the fixed-time exponents b > 1


def bounded(*, ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None) -> Any:
    """The constraint of a strict, finite float with the given range: `Annotated[float, bounded(...)]` is the
    building block of every numeric field (written out so that type checkers see a float)."""
    return Field(strict=True, allow_inf_nan=False, ge=ge, gt=gt, le=le, lt=lt)


# Numbers refuse booleans and strings ("lax" pydantic would take `false` as 0.0) and non-finite values.
Real = Annotated[float, bounded(ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE)]
PosReal = Annotated[float, bounded(gt=0, le=MAX_MAGNITUDE)]
NonNegReal = Annotated[float, bounded(ge=0, le=MAX_MAGNITUDE)]
Coord = Annotated[float, bounded(ge=-MAX_COORD_M, le=MAX_COORD_M)]
Angle = Annotated[float, bounded(ge=-MAX_ANGLE_RAD, le=MAX_ANGLE_RAD)]
Gain = Annotated[float, bounded(gt=0, le=MAX_GAIN)]
Speed = Annotated[float, bounded(gt=0, le=MAX_SPEED_M_PER_S)]
NonNegSpeed = Annotated[float, bounded(ge=0, le=MAX_SPEED_M_PER_S)]
TimeConstant = Annotated[float, bounded(gt=0, le=MAX_TIME_CONSTANT_S)]
Energy = Annotated[float, bounded(gt=0, le=MAX_ENERGY_MV)]
NonNegEnergy = Annotated[float, bounded(ge=0, le=MAX_ENERGY_MV)]
Distance = Annotated[float, bounded(gt=0, le=MAX_COORD_M)]
Mass = Annotated[float, bounded(gt=0, le=1e7)]  # kg, or kg m^2 for the yaw inertia
Damping = Annotated[float, bounded(ge=0, le=1e7)]  # hydrodynamic coefficients
Force = Annotated[float, bounded(ge=-MAX_FORCE_N, le=MAX_FORCE_N)]
DensityValue = Annotated[float, bounded(gt=0, le=1e6)]  # density units
RadiusM = Annotated[float, bounded(gt=0, le=1e4)]  # radii and tolerances, m
ChargeRate = Annotated[float, bounded(gt=0, le=1e4)]  # mV/s
PerSecond = Annotated[float, bounded(gt=0, le=1e3)]  # rates and class-K gains, 1/s or mV/s
AngularGain = Annotated[float, bounded(gt=0, le=100)]  # yaw guidance gains, rad or rad/s
TdExponent = Annotated[float, bounded(gt=2, le=MAX_EXPONENT)]  # k3 of the tracking differentiator
NonNegGain = Annotated[float, bounded(ge=0, le=MAX_GAIN)]
EsoExponent = Annotated[float, bounded(gt=0.5, lt=1)]  # a of the ESO (2a - 1 > 0)
FractionalExponent = Annotated[float, bounded(gt=0, lt=1)]
SuperExponent = Annotated[float, bounded(gt=1, le=MAX_EXPONENT)]
ForceLimit = Annotated[float, bounded(gt=0, le=MAX_FORCE_N)]
Omega = Annotated[float, bounded(ge=0, le=MAX_OMEGA_RAD_PER_S)]
StepS = Annotated[float, bounded(ge=1e-4, le=0.1)]  # the control step dt
RateHz = Annotated[float, bounded(gt=0, le=1000)]
DurationS = Annotated[float, bounded(gt=0, le=MAX_DURATION_S)]
Point2 = tuple[Coord, Coord]
Ident = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.-]{1,32}$")]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# --- density -------------------------------------------------------------------------------------------


class GaussianSpec(_Model):
    """One axis-aligned Gaussian bump: phi += weight * exp(-((x-mx)/sx)^2/2 - ((y-my)/sy)^2/2)."""

    mean: Point2 = Field(description="centre [x, y] in m")
    sigma: tuple[Distance, Distance] = Field(description="standard deviations [sx, sy] in m")
    weight: DensityValue = Field(description="peak density added at the centre (density units)")


class DensitySpec(_Model):
    """Density phi over the region: uniform (`floor` everywhere) or `floor` + a Gaussian mixture."""

    kind: Literal["uniform", "gaussian_mixture"] = "uniform"
    floor: DensityValue = Field(
        1.0, description="density everywhere (uniform) or the floor under the mixture"
    )
    components: list[GaussianSpec] = Field(default_factory=list, max_length=MAX_DENSITY_COMPONENTS)

    @model_validator(mode="after")
    def _components_match_kind(self) -> DensitySpec:
        if self.kind == "uniform" and self.components:
            raise ValueError("a uniform density has no components (use kind 'gaussian_mixture')")
        return self


# --- fleet ---------------------------------------------------------------------------------------------


class StationSpec(_Model):
    id: Ident
    position: Point2 = Field(description="[x, y] in m")
    radius_m: RadiusM = Field(1.0, description="charging disk radius d_ch in m")
    capacity: Annotated[int, Field(strict=True, ge=1, le=MAX_VEHICLES)] = Field(
        1, description="boats that may charge at once; the others wait at a holding point"
    )


class VehicleSpec(_Model):
    id: Ident
    position: Point2 = Field(description="initial [x, y] in m")
    heading_rad: Angle = Field(0.0, description="initial body heading psi_b(0) in rad")
    energy_mv: NonNegEnergy = Field(description="initial battery level E(0) in mV")
    station: Ident = Field(description="id of the vehicle's charging station")


def _doc(default: Any, description: str, unit: str) -> Any:
    """A field's default with its description and unit (the schema's `unit`, shown by the value; "—": no one unit,
    a fixed-time gain's depends on its exponent)."""
    return Field(default, description=description, json_schema_extra={"unit": unit})


class BatterySpec(_Model):
    """SPEC section 2 and the reserve of section 5."""

    e_max_mv: Energy = _doc(4200.0, "E_max, a full battery", "mV")
    e_min_mv: Energy = _doc(3000.0, "E_min, the empty battery (below it the boat stops)", "mV")
    discharge_mv_per_s: PerSecond = _doc(0.2, "K_dis, worst-case drain outside the station", "mV/s")
    charge_mv_per_s: ChargeRate = _doc(2.1, "K_chg, charging rate inside the charging disk", "mV/s")
    reserve_mv: NonNegEnergy = _doc(524.0, "E_res, energy kept in reserve on arrival", "mV")
    return_speed_m_per_s: Speed = _doc(0.5, "v_ret, speed assumed for the trip home", "m/s")

    @model_validator(mode="after")
    def _ordered(self) -> BatterySpec:
        if self.e_min_mv >= self.e_max_mv:
            raise ValueError("e_min_mv must be below e_max_mv")
        return self


# --- gains ---------------------------------------------------------------------------------------------


class GuidanceGains(_Model):
    """Position guidance (4) and yaw guidance (6)."""

    k_q_m_per_s: Speed = _doc(1.0, "k_q, speed of the position guidance far from the centroid", "m/s")
    delta_q_m: Distance = _doc(1.0, "Delta_q, distance to the centroid below which the guidance slows down", "m")
    k_r_rad_per_s: AngularGain = _doc(0.5, "k_r, yaw-rate gain of the heading guidance", "rad/s")
    delta_r_rad: AngularGain = _doc(1.0, "Delta_r, heading error below which the yaw guidance eases off", "rad")
    r_max_rad_per_s: AngularGain = _doc(1.0, "saturation of the commanded yaw rate r_c", "rad/s")
    centroid_tau_s: TimeConstant = _doc(0.5, "dirty-derivative time constant of p_c'", "s")
    centroid_rate_max_m_per_s: NonNegSpeed = _doc(
        0.5, "saturation of the p_c' feed-forward (0 switches the feed-forward off)", "m/s"
    )
    derivative_tau_s: TimeConstant = _doc(0.2, "dirty-derivative time constant of beta', psi_c'", "s")
    heading_hold_speed_m_per_s: NonNegSpeed = _doc(0.2, "psi_c is held below this |q*|", "m/s")
    max_speed_m_per_s: Speed = _doc(
        2.0, "|q*| is saturated at this speed (a vehicle far below its energy reserve would otherwise "
        "be asked for an unreachable speed home)", "m/s"
    )


class BarrierGains(_Model):
    alpha_per_s: PerSecond = _doc(0.5, "CBF class-K gain alpha of the energy barrier", "1/s")
    trigger_mv: NonNegEnergy = _doc(1.0, "h_trig: COVER -> RETURN when h_en <= h_trig", "mV")
    land_alpha_per_s: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=100)] = _doc(
        2.0, "class-K gain of the keep-in CBF (distance to land >= clearance)", "1/s"
    )
    collision_alpha_per_s: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=100)] = _doc(
        1.0, "class-K gain of the keep-apart CBF (boat separation >= d_safe)", "1/s"
    )


class DifferentiatorGains(_Model):
    """Tracking differentiator (8), used for both U_c and r_c."""

    k1: Gain = _doc(10.0, "k1 of the tracking differentiator: pull of the filtered command", "—")
    k2: Gain = _doc(10.0, "k2 of the tracking differentiator: pull of the command's rate", "—")
    k3: TdExponent = _doc(2.5, "k3 (> 2): sets the exponents 1 - 1/k3 and 1 - 2/k3 of the differentiator", "1")


class ObserverGains(_Model):
    """Fixed-time ESO (10), used for both the U and r channels."""

    k1: Gain = _doc(20.0, "k1 of the observer: state-error gain of the [x~]^a term", "—")
    k2: Gain = _doc(20.0, "k2 of the observer: state-error gain of the [x~]^b term", "—")
    k3: Gain = _doc(100.0, "k3 of the observer: disturbance gain of the [x~]^(2a-1) term", "—")
    k4: Gain = _doc(100.0, "k4 of the observer: disturbance gain of the [x~]^(2b-1) term", "—")
    k0: NonNegGain = _doc(0.05, "k0 of the observer: sign term against the disturbance's rate", "—")
    a: EsoExponent = _doc(0.9, "exponent a (< 1) of the observer: the finite-time term near zero", "1")
    b: SuperExponent = _doc(1.1, "exponent b (> 1) of the observer: the fast term far from zero", "1")


class ControlGains(_Model):
    """Fixed-time kinetic laws (13): k1, k2 for surge, k3, k4 for yaw."""

    k1: Gain = _doc(1.0, "surge gain of the [e]^a term (speed error)", "—")
    k2: Gain = _doc(1.0, "surge gain of the [e]^b term (speed error)", "—")
    k3: Gain = _doc(1.0, "yaw gain of the [e]^a term (yaw-rate error)", "—")
    k4: Gain = _doc(1.0, "yaw gain of the [e]^b term (yaw-rate error)", "—")
    a: FractionalExponent = _doc(0.9, "exponent a (< 1) of the kinetic laws", "1")
    b: SuperExponent = _doc(1.1, "exponent b (> 1) of the kinetic laws", "1")


class Gains(_Model):
    guidance: GuidanceGains = GuidanceGains()
    barrier: BarrierGains = BarrierGains()
    differentiator: DifferentiatorGains = DifferentiatorGains()
    observer: ObserverGains = ObserverGains()
    control: ControlGains = ControlGains()


# --- plant ---------------------------------------------------------------------------------------------


class VesselSpec(_Model):
    """Diagonal CyberShip II (Skjetne, Fossen, Kokotovic 2004): masses and damping, hidden from control."""

    m_u_kg: Mass = 25.8
    m_v_kg: Mass = 33.8
    m_r_kg_m2: Mass = 2.76
    x_u: Damping = 0.72253
    x_uu: Damping = 1.32742
    x_uuu: Damping = 5.86643
    y_v: Damping = 0.88965
    y_vv: Damping = 36.47287
    n_r: Damping = 1.900
    n_rr: Damping = 0.750
    tau_u_max_n: ForceLimit | None = Field(
        None, description="actuator saturation (CyberShip II: 2 N); None = off"
    )
    tau_r_max_nm: ForceLimit | None = Field(
        None, description="actuator saturation (CyberShip II: 1.5 N m)"
    )


class SinusoidTerm(_Model):
    """amplitude * sin(omega t + phase + per-vehicle phase)."""

    amplitude: Force
    omega_rad_per_s: Omega
    phase_rad: Angle = 0.0
    per_vehicle_phase: bool = Field(True, description="add the vehicle's phase phi_i")


class DisturbanceChannel(_Model):
    constant: Force = 0.0
    terms: list[SinusoidTerm] = Field(default_factory=list, max_length=32)


def _default_surge() -> DisturbanceChannel:
    return DisturbanceChannel(
        constant=0.5,
        terms=[
            SinusoidTerm(amplitude=0.3, omega_rad_per_s=0.2),
            SinusoidTerm(amplitude=0.2, omega_rad_per_s=0.5, phase_rad=math.pi / 2, per_vehicle_phase=False),
        ],
    )


def _default_sway() -> DisturbanceChannel:
    return DisturbanceChannel(constant=0.1, terms=[SinusoidTerm(amplitude=0.2, omega_rad_per_s=0.1)])


def _default_yaw() -> DisturbanceChannel:
    return DisturbanceChannel(
        terms=[
            SinusoidTerm(amplitude=0.1, omega_rad_per_s=0.3),
            SinusoidTerm(amplitude=0.05, omega_rad_per_s=0.1, phase_rad=math.pi / 2, per_vehicle_phase=False),
        ]
    )


class DisturbanceSpec(_Model):
    """Time-varying environmental loads tau_w (SPEC section 1): per channel a constant plus sinusoids."""

    surge_n: DisturbanceChannel = Field(default_factory=_default_surge)
    sway_n: DisturbanceChannel = Field(default_factory=_default_sway)
    yaw_nm: DisturbanceChannel = Field(default_factory=_default_yaw)
    vehicle_phase_step_rad: Angle = Field(math.pi / 3, description="phi_i = (i-1) * step")
    random_phase: bool = Field(
        False, description="add a uniform random phase per vehicle drawn from `seed` (a run's only randomness)"
    )


# --- region --------------------------------------------------------------------------------------------


class RegionSpec(_Model):
    """Navigable water: an exterior ring and holes (islands, exclusion zones), vertices [x, y] in m."""

    exterior: list[Point2] = Field(min_length=3, max_length=MAX_POLYGON_VERTICES, description="outer ring")
    holes: list[Annotated[list[Point2], Field(min_length=3, max_length=MAX_POLYGON_VERTICES)]] = Field(
        default_factory=list, max_length=MAX_POLYGON_VERTICES // 3, description="rings of land inside the exterior"
    )


class GeoOrigin(_Model):
    """The local metric frame of a region given in lon/lat: x east, y north, in m around the origin."""

    lon_deg: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-180, le=180)]
    lat_deg: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-90, le=90)]
    projection: Literal["aeqd", "tmerc"] = "aeqd"


def _is_geojson(value: Any) -> bool:
    return isinstance(value, dict) and value.get("type") in ("Polygon", "Feature")


def _region_from_geojson(value: dict[str, Any], geo: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """A GeoJSON Polygon (or a Feature holding one) in lon/lat -> (RegionSpec dict in m, GeoOrigin dict)."""
    from rsv_engine.mission.geo import GeoFrame

    if value.get("type") == "Feature":
        value = value.get("geometry") or {}
        if value.get("type") != "Polygon":
            raise ValueError("region: a GeoJSON Feature must hold a Polygon")
    rings = value.get("coordinates")
    if not isinstance(rings, list) or not rings:
        raise ValueError("region.coordinates: a GeoJSON Polygon needs at least its exterior ring")
    lonlat: list[list[tuple[float, float]]] = []
    for k, ring in enumerate(rings):
        try:
            pts = [(float(c[0]), float(c[1])) for c in ring]
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"region.coordinates.{k}: positions must be [lon, lat] numbers") from None
        if len(pts) > 1 and pts[0] == pts[-1]:
            pts = pts[:-1]  # GeoJSON rings are closed; ours are not
        for lon, lat in pts:
            if not (-180 <= lon <= 180 and -90 <= lat <= 90 and math.isfinite(lon + lat)):
                raise ValueError(f"region.coordinates.{k}: ({lon}, {lat}) is not a lon/lat position in degrees")
        if len(pts) < 3:
            raise ValueError(f"region.coordinates.{k}: a ring needs at least 3 distinct positions")
        lonlat.append(pts)
    frame = GeoFrame.from_dict(geo) if geo is not None else GeoFrame.around(lonlat[0])
    metres = [[tuple(xy) for xy in frame.to_xy(ring).tolist()] for ring in lonlat]
    return {"exterior": metres[0], "holes": metres[1:]}, frame.origin_dict()


# --- scenario ------------------------------------------------------------------------------------------


class Scenario(_Model):
    """A complete mission: region, density, fleet, stations and every gain (SPEC section 12 for `paper`)."""

    name: Annotated[str, StringConstraints(min_length=1, max_length=64)] = "custom"
    region: list[Point2] | RegionSpec = Field(
        description="the water: a simple polygon [[x, y], ...] in m, or {exterior, holes}; a GeoJSON Polygon "
        "in lon/lat is projected to local metres on input (its origin goes to `geo`)"
    )
    geo: GeoOrigin | None = Field(None, description="origin of the local frame when the region came in lon/lat")
    clearance_m: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=1000)] = Field(
        2.0, description="distance boats keep from land (coast and islands) in m"
    )
    d_safe_m: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=1000)] = Field(
        2.0, description="minimum distance between two boats in m"
    )
    density: DensitySpec = DensitySpec()
    stations: list[StationSpec] = Field(min_length=1, max_length=MAX_VEHICLES)
    vehicles: list[VehicleSpec] = Field(min_length=1, max_length=MAX_VEHICLES)
    battery: BatterySpec = BatterySpec()
    gains: Gains = Gains()
    vessel: VesselSpec = VesselSpec()
    disturbance: DisturbanceSpec = DisturbanceSpec()
    dt_s: StepS = 0.01
    cvt_rate_hz: RateHz = 10.0
    duration_s: DurationS = Field(700.0, description="a whole number of steps dt_s")
    seed: Annotated[int, Field(strict=True, ge=0, lt=2**63)] = Field(
        0, description="seed of the random disturbance phases (used when disturbance.random_phase)"
    )
    coverage_tolerance_m: RadiusM = Field(
        1.0, description="'optimal coverage' when all |p - p_c| <= this (lost beyond 1.25 x this)"
    )
    engine: Literal["numpy", "compiled"] = Field(
        "compiled", description="the control step as compiled code (numba) or as the numpy reference modules; "
        "both give the same trajectories (within 1e-9 m)"
    )

    @model_validator(mode="before")
    @classmethod
    def _project_geojson(cls, data: Any) -> Any:
        if isinstance(data, dict) and _is_geojson(data.get("region")):
            region, geo = _region_from_geojson(data["region"], data.get("geo"))
            data = {**data, "region": region, "geo": geo}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        # Every semantic error at once, each at its field (a planner fixes them all in one pass, not one per
        # try): the checks collect, and one ValidationError carries them all.
        errors: list[tuple[tuple[str | int, ...], str, Any]] = []

        def fail(loc: str, msg: str, value: Any = None) -> None:
            errors.append((tuple(int(p) if p.isdigit() else p for p in loc.split(".")), msg, value))

        poly = self._validated_polygon(fail)
        station_ids = [s.id for s in self.stations]
        for k, sid in enumerate(station_ids):
            if sid in station_ids[:k]:
                fail(f"stations.{k}.id", f"dock id '{sid}' is used twice (ids must be unique)", sid)
        vehicle_ids = [v.id for v in self.vehicles]
        for k, vid in enumerate(vehicle_ids):
            if vid in vehicle_ids[:k]:
                fail(f"vehicles.{k}.id", f"boat id '{vid}' is used twice (ids must be unique)", vid)
        if poly is not None:
            # A tolerance of 1 um so vertices and edge points count as inside (and a dock exactly the clearance
            # from the coast, like the paper's at x = 2 m, is valid).
            grown = poly.buffer(1e-6)
            outer = Polygon(self.exterior()).buffer(1e-6)
            land = poly.boundary
            c = self.clearance_m
            placed = [("stations", "dock", s.id, s.position) for s in self.stations]
            placed += [("vehicles", "boat", v.id, v.position) for v in self.vehicles]
            counters = {"stations": 0, "vehicles": 0}
            for group, what, ident, xy in placed:
                k = counters[group]
                counters[group] += 1
                pt = Point(xy)
                if not grown.covers(pt):
                    where = "on land (on an island)" if outer.covers(pt) else "not in the water (outside the area)"
                    fail(f"{group}.{k}.position", f"{what} {ident} is {where}", list(xy))
                    continue
                gap = land.distance(pt)
                if gap < c - 1e-6:
                    fail(f"{group}.{k}.position", f"{what} {ident} is {gap:.3g} m from land; the clearance is "
                         f"{c:g} m (move it {c - gap:.3g} m further out, or lower clearance_m)", list(xy))
        b = self.battery
        for k, v in enumerate(self.vehicles):
            if v.station not in station_ids:
                known = ", ".join(station_ids[:8]) + (", ..." if len(station_ids) > 8 else "")
                fail(f"vehicles.{k}.station", f"boat {v.id} names dock '{v.station}', which does not exist "
                     f"(docks: {known})", v.station)
            if not b.e_min_mv <= v.energy_mv <= b.e_max_mv:
                fail(f"vehicles.{k}.energy_mv", f"boat {v.id} starts with {v.energy_mv:g} mV, outside the battery's "
                     f"[{b.e_min_mv:g}, {b.e_max_mv:g}] mV", v.energy_mv)
        # [choice] A run is a whole number of control steps (no shortened last step): every step is the same
        # RK4 step of dt_s, the CLI and the service take the same round(duration_s / dt_s) steps.
        steps = self.duration_s / self.dt_s
        if abs(steps - round(steps)) > 1e-6:
            lo, hi = math.floor(steps) * self.dt_s, math.ceil(steps) * self.dt_s
            hint = f"{lo:.6g} or {hi:.6g} s" if lo > 0 else f"{hi:.6g} s"
            fail("duration_s", f"{self.duration_s:g} s is not a whole number of control steps dt_s = "
                 f"{self.dt_s:g} s (use {hint})", self.duration_s)
        if self.dt_s * self.cvt_rate_hz > 1.0 + 1e-9:
            fail("cvt_rate_hz", "the CVT cannot run faster than the control step 1/dt_s", self.cvt_rate_hz)
        if self.density.kind == "gaussian_mixture" and poly is not None:
            holes = [Polygon(h) for h in self.holes()]
            for k, comp in enumerate(self.density.components):
                if not Polygon(self.exterior()).buffer(3 * max(comp.sigma) + 1e-6).covers(Point(comp.mean)):
                    fail(f"density.components.{k}.mean", "hotspot centre more than 3 sigma outside the region",
                         list(comp.mean))
                elif any(h.contains(Point(comp.mean)) for h in holes):
                    fail(f"density.components.{k}.mean", "hotspot centre on an island (not in the water)",
                         list(comp.mean))
        if errors:
            raise ValidationError.from_exception_data("Scenario", [
                InitErrorDetails(type=PydanticCustomError("value_error", _braces(msg)), loc=loc, input=value)
                for loc, msg, value in errors
            ])
        return self

    def _validated_polygon(self, fail: Any = None) -> Polygon | None:
        """The region as a polygon with holes; each invalid ring goes to `fail(loc, msg)` (None is returned
        when there is one), or, without `fail`, raises ValueError naming the first."""
        found: list[tuple[str, str]] = []

        def bad(loc: str, msg: str) -> None:
            if fail is None:
                raise ValueError(f"{loc}: {msg}")
            found.append((loc, msg))
            fail(loc, msg)

        ext, holes = self.exterior(), self.holes()
        n_vertices = len(ext) + sum(len(h) for h in holes)
        if n_vertices > MAX_POLYGON_VERTICES:
            bad("region", f"{n_vertices} vertices, at most {MAX_POLYGON_VERTICES}")
            return None
        where = "region.exterior" if isinstance(self.region, RegionSpec) else "region"
        if len(ext) < 3:
            bad(where, "draw the water area: at least 3 points")
            return None
        if not LinearRing(ext).is_simple:
            bad(where, "the water's outline crosses itself")
            return None
        outer = Polygon(ext)
        if not outer.is_valid or outer.area <= 0:
            bad(where, f"invalid polygon ({shapely.is_valid_reason(outer)})")
            return None
        islands: list[tuple[int, Polygon]] = []
        for k, ring in enumerate(holes):
            if not LinearRing(ring).is_simple:
                bad(f"region.holes.{k}", f"island {k}'s outline crosses itself")
                continue
            hole = Polygon(ring)
            if not hole.is_valid or hole.area <= 0:
                bad(f"region.holes.{k}", f"invalid ring ({shapely.is_valid_reason(hole)})")
                continue
            if not outer.contains(hole) or hole.boundary.intersects(outer.boundary):
                bad(f"region.holes.{k}", f"island {k} must lie strictly inside the water's outline")
                continue
            touching = [j for j, other in islands if hole.intersects(other)]
            if touching:
                bad(f"region.holes.{k}", f"island {k} overlaps or touches island {touching[0]} (islands must be "
                    "disjoint: merge them into one ring)")
                continue
            islands.append((k, hole))
        if found:
            return None
        poly = self.polygon()
        if not poly.is_valid:  # not expected after the checks above
            bad("region", f"invalid polygon ({shapely.is_valid_reason(poly)})")
            return None
        return poly

    # Convenience accessors used by the engine (cheap; the model is frozen).
    def exterior(self) -> list[tuple[float, float]]:
        """The outer ring [(x, y), ...] in m (not closed)."""
        return list(self.region.exterior if isinstance(self.region, RegionSpec) else self.region)

    def holes(self) -> list[list[tuple[float, float]]]:
        """The rings of land inside the exterior (islands), possibly empty."""
        return [list(h) for h in self.region.holes] if isinstance(self.region, RegionSpec) else []

    def n_region_vertices(self) -> int:
        return len(self.exterior()) + sum(len(h) for h in self.holes())

    def polygon(self) -> Polygon:
        """The water as a shapely polygon with holes, exterior CCW and holes CW."""
        return orient(Polygon(self.exterior(), self.holes()), sign=1.0)

    def station_index(self) -> dict[str, int]:
        return {s.id: k for k, s in enumerate(self.stations)}


def _braces(msg: str) -> str:
    """`msg` as a PydanticCustomError template (whose {name} are placeholders): braces doubled."""
    return msg.replace("{", "{{").replace("}", "}}")


# Pydantic's words for the common mistakes of a plan, in a planner's: (loc without list indices, error type).
_HUMAN: dict[tuple[tuple[str, ...], str], str] = {
    (("stations",), "too_short"): "add at least one dock",
    (("vehicles",), "too_short"): "add at least one boat",
    (("region",), "too_short"): "draw the water area: at least 3 points",
    (("region", "exterior"), "too_short"): "draw the water area: at least 3 points",
    (("region", "holes"), "too_short"): "an island needs at least 3 points",
    (("stations",), "missing"): "add at least one dock",
    (("vehicles",), "missing"): "add at least one boat",
    (("region",), "missing"): "draw the water area",
}


def _human(err: dict[str, Any]) -> dict[str, Any]:
    """`err` with a planner's message when it is a common mistake (the loc may carry a prefix: body.scenario)."""
    names = tuple(p for p in err["loc"] if isinstance(p, str))
    for (tail, type_), msg in _HUMAN.items():
        head = names[: len(names) - len(tail)]
        if err.get("type") == type_ and names[len(head):] == tail and (not head or head[-1] == "scenario"):
            return {**err, "msg": msg}
    return err


def _union_label(part: Any) -> bool:
    """A loc element that names a union member (pydantic's 'RegionSpec', 'list[tuple[...]]'), not a field."""
    return isinstance(part, str) and ("[" in part or part in _MODEL_NAMES)


def field_errors(exc: ValidationError | Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """`exc.errors()` with union-member labels dropped from each `loc`, keeping, for a union, the errors of
    the member the input was meant for (not "input should be a valid list" from the other one). So a NaN in
    `region: [[x, y], ...] | {exterior, holes}` is reported at `region.0.0` or `region.exterior.0.0`.
    Also takes an error list (e.g. FastAPI's `RequestValidationError.errors()`)."""
    out: list[dict[str, Any]] = []
    mismatch: list[dict[str, Any]] = []
    for err in exc.errors() if isinstance(exc, ValidationError) else exc:
        loc = err["loc"]
        labels = [k for k, part in enumerate(loc) if _union_label(part)]
        clean = {**err, "loc": tuple(part for part in loc if not _union_label(part))}
        if labels and labels[-1] == len(loc) - 1 and err["type"].endswith("_type"):
            mismatch.append(clean)  # the input is not this member's type at all
        else:
            out.append(clean)
    kept = {e["loc"] for e in out}
    # A mismatch only matters when no member got further (then the input fits none: report it once).
    for e in mismatch:
        if not any(loc[: len(e["loc"])] == e["loc"] for loc in kept):
            out.append(e)
            kept.add(e["loc"])
    return [_human(e) for e in out]


def scenario_json_schema() -> dict[str, Any]:
    """The JSON schema of a scenario file (also the schema of the MCAP `/scenario` channel)."""
    return Scenario.model_json_schema()


_MODEL_NAMES = frozenset(m.__name__ for m in (
    GaussianSpec, DensitySpec, StationSpec, VehicleSpec, BatterySpec, GuidanceGains, BarrierGains,
    DifferentiatorGains, ObserverGains, ControlGains, Gains, VesselSpec, SinusoidTerm, DisturbanceChannel,
    DisturbanceSpec, RegionSpec, GeoOrigin, Scenario,
))
