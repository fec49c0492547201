"""Voronoi partition and the integrals of eq. (3): geometry, exactness, robustness on degenerate sites."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import shapely
import shapely.affinity
from scipy.special import erfc

from rsv_engine.coverage import cvt as coverage
from rsv_engine.coverage.cvt import Partition, nearest_inside, partition
from rsv_engine.world.density import Density, GaussianMixtureDensity, UniformDensity

SQUARE = shapely.box(0.0, 0.0, 100.0, 100.0)
L_SHAPE = shapely.Polygon([(0, 0), (120, 0), (120, 40), (50, 40), (50, 100), (0, 100)])
UNIFORM = UniformDensity(floor=1.0)
MIXTURE = GaussianMixtureDensity(
    floor=0.2,
    means=np.array([[70.0, 70.0], [30.0, 60.0], [95.0, 10.0]]),
    sigmas=np.array([[12.0, 12.0], [8.0, 20.0], [5.0, 3.0]]),
    weights=np.array([3.0, 1.5, 4.0]),
)

# The 100 m square with a notch in the top coast, a square island near the first bump of MIXTURE (its top
# edge runs through the bump's centre) and a triangular one, given in opposite orientations on purpose.
WATER = shapely.Polygon(
    [(0, 0), (100, 0), (100, 100), (45, 100), (45, 85), (30, 85), (30, 100), (0, 100)],
    [[(60, 55), (75, 55), (75, 70), (60, 70)], [(20, 20), (25, 40), (35, 25)]],
)

# --- helpers -------------------------------------------------------------------------------------------


def _cell_geometry(p: Partition, i: int) -> shapely.Geometry:
    pieces = shapely.MultiPolygon([shapely.Polygon(r) for r in p.cells[i]])
    if not p.holes[i]:
        return pieces
    return pieces.difference(shapely.union_all([shapely.Polygon(h) for h in p.holes[i]]))


def _subdivide(tri: np.ndarray, levels: int) -> np.ndarray:
    """Split triangles (T, 3, 2) into 4**levels congruent pieces each."""
    for _ in range(levels):
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tri = np.concatenate(
            [np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
        )
    return tri


def _reference(geom: shapely.Geometry, site: np.ndarray, density: Density, levels: int = 3, m: int = 14):
    """Mass, centroid and cost of a cell by a collapsed-square Gauss rule on its subdivided triangles."""
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(geom))
    tri = np.stack([shapely.get_coordinates(t)[:3] for t in tris])
    tri = _subdivide(tri, levels)
    x, w = np.polynomial.legendre.leggauss(m)
    x, w = (x + 1) / 2, w / 2
    u, v = np.meshgrid(x, x, indexing="ij")
    wu = np.outer(w, w) * (1 - u)  # Duffy: (u, v) -> (u, v (1 - u)), Jacobian 1 - u
    r, s = u.ravel(), (v * (1 - u)).ravel()
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    pts = a[:, None] + r[None, :, None] * (b - a)[:, None] + s[None, :, None] * (c - a)[:, None]
    wts = (det[:, None] * wu.ravel()[None, :]).ravel()
    pts = pts.reshape(-1, 2)
    phi = density.evaluate(pts)
    mass = float(np.sum(wts * phi))
    first = (wts * phi) @ pts
    cost = float(np.sum(wts * phi * np.sum((pts - site) ** 2, axis=1)))
    return mass, first / mass, cost


def _total_mass(region: shapely.Geometry, density: Density) -> float:
    return _reference(region, np.zeros(2), density, levels=4)[0]


def _assert_partition_invariants(
    p: Partition, pts: np.ndarray, region: shapely.Geometry, mass: float
) -> None:
    assert p.masses.sum() == pytest.approx(mass, rel=1e-9)
    assert np.all(p.masses >= 0) and np.all(p.costs >= 0)
    assert p.H == pytest.approx(p.costs.sum())
    grown = region.buffer(1e-7)
    assert all(grown.covers(shapely.Point(t)) for t in p.targets)
    unique = {id(c): i for i, c in enumerate(p.cells)}
    geoms = [_cell_geometry(p, i) for i in unique.values()]
    assert sum(g.area for g in geoms) == pytest.approx(region.area, rel=1e-9)
    # Snap-rounded union: plain GEOS overlay can misjudge edges that coincide up to an ulp.
    assert shapely.union_all(geoms, grid_size=1e-9).area == pytest.approx(region.area, rel=1e-9)
    for i, q in enumerate(pts):
        if region.buffer(-1e-9).contains(shapely.Point(q)):
            assert _cell_geometry(p, i).buffer(1e-7).covers(shapely.Point(q))


# --- geometry with uniform density ---------------------------------------------------------------------


@pytest.mark.parametrize("region", [SQUARE, L_SHAPE], ids=["square", "l_shape"])
def test_uniform_cells_partition_the_region(region: shapely.Polygon) -> None:
    rng = np.random.default_rng(3)
    pts = np.array([p.coords[0] for p in shapely.points(rng.uniform(0, 120, size=(400, 2)))])
    pts = pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])][:40]
    p = partition(pts, region, UNIFORM)
    assert p.n == len(pts)
    geoms = [_cell_geometry(p, i) for i in range(p.n)]
    assert sum(g.area for g in geoms) == pytest.approx(region.area, rel=1e-12)
    np.testing.assert_allclose(p.masses, [g.area for g in geoms], rtol=1e-12)
    for i, g in enumerate(geoms):
        assert g.buffer(1e-9).covers(shapely.Point(pts[i])), "each site lies in its own cell"
        assert region.buffer(1e-9).covers(g)
        for j in range(i + 1, len(geoms)):
            assert g.intersection(geoms[j], grid_size=1e-9).area < 1e-9, "cells do not overlap"
    for rings in p.cells:
        for ring in rings:
            assert ring.shape[1] == 2 and ring.shape[0] >= 3
            assert not np.array_equal(ring[0], ring[-1]), "rings are not closed"
            assert shapely.LinearRing(ring).is_ccw


def test_non_convex_region_keeps_every_piece_of_a_cell() -> None:
    # A site in the gap of a U: its cell reaches into both arms, which the gap separates.
    u_shape = shapely.Polygon(
        [(0, 0), (100, 0), (100, 100), (60, 100), (60, 30), (40, 30), (40, 100), (0, 100)]
    )
    pts = np.array([[50.0, 10.0], [50.0, 60.0], [10.0, 90.0], [90.0, 90.0]])
    p = partition(pts, u_shape, UNIFORM)
    assert sum(_cell_geometry(p, i).area for i in range(4)) == pytest.approx(u_shape.area, rel=1e-12)
    assert len(p.cells[1]) == 2
    assert p.masses[1] == pytest.approx(sum(shapely.Polygon(r).area for r in p.cells[1]), rel=1e-12)


@pytest.mark.parametrize("region", [SQUARE, L_SHAPE], ids=["square", "l_shape"])
def test_uniform_centroids_equal_shapely_centroids(region: shapely.Polygon) -> None:
    rng = np.random.default_rng(4)
    pts = rng.uniform(1, 99, size=(30, 2))
    p = partition(pts, region, UNIFORM)
    for i in range(p.n):
        g = _cell_geometry(p, i)
        if g.area > 0:
            np.testing.assert_allclose(p.centroids[i], g.centroid.coords[0], rtol=0, atol=1e-9)


def test_single_site_at_square_centre_has_cost_side4_over_6() -> None:
    side = 100.0
    p = partition([[50.0, 50.0]], SQUARE, UniformDensity(floor=2.0))
    assert p.masses[0] == pytest.approx(2.0 * side**2, rel=1e-15)
    np.testing.assert_allclose(p.centroids, [[50.0, 50.0]], atol=1e-12)
    assert p.H == pytest.approx(2.0 * side**4 / 6.0, rel=1e-14)


def test_two_sites_split_square_in_halves() -> None:
    p = partition([[25.0, 50.0], [75.0, 50.0]], SQUARE, UNIFORM)
    np.testing.assert_allclose(p.masses, [5000.0, 5000.0], rtol=1e-14)
    np.testing.assert_allclose(p.centroids, [[25.0, 50.0], [75.0, 50.0]], atol=1e-12)
    # int over [0, 50] x [0, 100] of (x - 25)^2 + (y - 50)^2 = 100 * 50^3/12 + 50 * 100^3/12
    np.testing.assert_allclose(p.costs, 100 * 50**3 / 12 + 50 * 100**3 / 12, rtol=1e-14)


def test_uniform_cost_is_second_moment_about_the_site() -> None:
    pts = np.random.default_rng(5).uniform(0, 100, size=(8, 2))
    for region in (SQUARE, L_SHAPE):
        p = partition(pts, region, UNIFORM)
        for i in range(p.n):
            g = _cell_geometry(p, i)
            if g.area > 1e-9:
                mass, _, cost = _reference(g, pts[i], UNIFORM, levels=0, m=4)  # degree 2: exact
                assert p.costs[i] == pytest.approx(cost, rel=1e-11)
                assert p.masses[i] == pytest.approx(mass, rel=1e-12)


def test_cells_far_from_the_origin_keep_precision() -> None:
    # Site-relative integrals: a 1 m cell at 1e6 m must not lose digits to |p|^2 M - 2 p.S + J.
    region = shapely.box(1e6, 1e6, 1e6 + 1.0, 1e6 + 1.0)
    p = partition([[1e6 + 0.5, 1e6 + 0.5]], region, UNIFORM)
    assert p.H == pytest.approx(1.0 / 6.0, rel=1e-9)


# --- Gaussian mixtures ---------------------------------------------------------------------------------


def _use_quadrature(quadrature: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Pin one route for the bumps: the closed form's dense or windowed pass, or the tabulated pass (with
    the bumps too narrow to tabulate in closed form)."""
    monkeypatch.setattr(coverage, "_TABULATE", quadrature == "tabulated")
    monkeypatch.setattr(coverage, "_WINDOWED_PAIR_COST", 10**9 if quadrature == "dense" else 0)
    if quadrature == "tabulated":
        coverage.warm_up()


QUADRATURES = ["dense", "windowed", "tabulated"]


@pytest.mark.parametrize("quadrature", QUADRATURES)
@pytest.mark.parametrize("region", [SQUARE, L_SHAPE], ids=["square", "l_shape"])
def test_mixture_integrals_match_fine_reference(
    region: shapely.Polygon, quadrature: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Every Gaussian route (all bumps at every point / per edge-bump pair / tiles), whichever would be picked.
    _use_quadrature(quadrature, monkeypatch)
    rng = np.random.default_rng(6)
    pts = rng.uniform(2, 98, size=(12, 2))
    p = partition(pts, region, MIXTURE)
    for i in range(p.n):
        g = _cell_geometry(p, i)
        if g.area < 1e-6:
            continue
        mass, centroid, cost = _reference(g, pts[i], MIXTURE)
        assert p.masses[i] == pytest.approx(mass, rel=1e-9)
        np.testing.assert_allclose(p.centroids[i], centroid, rtol=0, atol=1e-9)
        assert p.costs[i] == pytest.approx(cost, rel=1e-9)
    assert p.masses.sum() == pytest.approx(_total_mass(region, MIXTURE), rel=1e-10)


def _rect_bump_mass(
    x0: float, x1: float, y0: float, y1: float, m: np.ndarray, s: np.ndarray, w: float
) -> float:
    """Closed form of int over a rectangle of w exp(-((x-mx)/sx)^2/2 - ((y-my)/sy)^2/2), for x0 > mx."""
    r2 = np.sqrt(2.0)
    fx = s[0] * np.sqrt(np.pi / 2) * (erfc((x0 - m[0]) / (s[0] * r2)) - erfc((x1 - m[0]) / (s[0] * r2)))
    fy = s[1] * np.sqrt(np.pi / 2) * (erfc((y0 - m[1]) / (s[1] * r2)) - erfc((y1 - m[1]) / (s[1] * r2)))
    return float(w * fx * fy)


@pytest.mark.parametrize("distance_sigmas", [3.0, 8.0])
def test_far_gaussian_does_not_lose_mass_to_cancellation(distance_sigmas: float) -> None:
    # A floor of 1e-12 of the peak: the absolute error of a table would swamp it, so the closed form runs.
    # Cells [0, 50] x [0, 100] and [50, 100] x [0, 100]; the bump sits distance_sigmas left of the right one.
    sigma, floor, weight = 5.0, 1e-12, 1.0
    mean = np.array([50.0 - distance_sigmas * sigma, 50.0])
    dens = GaussianMixtureDensity(
        floor=floor, means=mean[None], sigmas=np.full((1, 2), sigma), weights=[weight]
    )
    p = partition([[25.0, 50.0], [75.0, 50.0]], SQUARE, dens)
    bump = _rect_bump_mass(50.0, 100.0, 0.0, 100.0, mean, np.full(2, sigma), weight)
    assert bump < 1e-12 * weight * sigma**2 or distance_sigmas < 5
    assert p.masses[1] - floor * 5000.0 == pytest.approx(bump, rel=1e-10)


def test_narrow_bump_is_resolved_on_long_edges() -> None:
    # sigma = 0.05 m on cells 100 m long: pieces follow each bump's own sigma, not the edge length.
    dens = GaussianMixtureDensity(
        floor=0.1,
        means=np.array([[40.0, 30.0], [50.0, 50.0]]),
        sigmas=np.array([[0.05, 0.08], [0.2, 0.03]]),
        weights=np.array([100.0, 50.0]),
    )
    p = partition([[20.0, 50.0], [80.0, 50.0], [50.0, 90.0]], SQUARE, dens)
    total = 0.1 * 1e4 + 2 * np.pi * (100.0 * 0.05 * 0.08 + 50.0 * 0.2 * 0.03)
    assert p.masses.sum() == pytest.approx(total, rel=1e-12)
    # The second bump is cut by the bisector x = 50 between sites 0 and 1 and so split evenly.
    half = np.pi * 50.0 * 0.2 * 0.03
    assert p.masses[1] - 0.1 * _cell_geometry(p, 1).area == pytest.approx(half, rel=1e-9)


# --- tabulated bumps: the cost does not grow with their number --------------------------------------------


def _random_mixture(k: int, size: float, seed: int, sigma_rel: float = 0.1) -> GaussianMixtureDensity:
    rng = np.random.default_rng(seed)
    return GaussianMixtureDensity(
        floor=0.1,
        means=rng.uniform(0.1 * size, 0.9 * size, size=(k, 2)),
        sigmas=rng.uniform(0.5, 1.5, size=(k, 2)) * sigma_rel * size,
        weights=rng.uniform(1.0, 4.0, size=k),
    )


@pytest.mark.parametrize("k", [1, 8, 32])
@pytest.mark.parametrize("region", ["square", "water"])
def test_tabulated_partition_matches_the_closed_form(
    k: int, region: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    size = 1000.0
    water = shapely.box(0, 0, size, size)
    if region == "water":
        water = shapely.affinity.scale(WATER, 10, 10, origin=(0, 0))
    dens = _random_mixture(k, size, seed=k)
    rng = np.random.default_rng(k + 100)
    coverage.warm_up()
    for n in (1, 6, 200):
        pts = rng.uniform(0, size, size=(n, 2))
        monkeypatch.setattr(coverage, "_TABULATE", True)
        tab = partition(pts, water, dens, clearance_m=2.0)
        monkeypatch.setattr(coverage, "_TABULATE", False)
        exact = partition(pts, water, dens, clearance_m=2.0)
        good = exact.masses > 0
        np.testing.assert_allclose(tab.centroids, exact.centroids, rtol=0, atol=1e-9 * size)
        np.testing.assert_allclose(tab.masses[good], exact.masses[good], rtol=1e-9)
        assert tab.H == pytest.approx(exact.H, rel=1e-9)
    assert dens.antiderivative_table(tuple(shapely.bounds(water))) is not None, "the table was used"


def test_density_edit_builds_a_new_table(monkeypatch: pytest.MonkeyPatch) -> None:
    coverage.warm_up()
    monkeypatch.setattr(coverage, "_TABULATE", True)
    pts = np.array([[20.0, 20.0], [60.0, 70.0], [80.0, 30.0]])
    before = _random_mixture(4, 100.0, seed=1)
    after = _random_mixture(4, 100.0, seed=2)  # what build_density returns after an edit
    p0, p1 = partition(pts, SQUARE, before), partition(pts, SQUARE, after)
    t0, t1 = before.antiderivative_table(SQUARE.bounds), after.antiderivative_table(SQUARE.bounds)
    assert t0 is not None and t1 is not None and t0 is not t1
    assert before.antiderivative_table(SQUARE.bounds) is t0, "built once per density and box"
    for dens, p in ((before, p0), (after, p1)):
        for i in range(3):
            _, centroid, _ = _reference(_cell_geometry(p, i), pts[i], dens)
            np.testing.assert_allclose(p.centroids[i], centroid, rtol=0, atol=1e-9)


# --- compiled kernels against the numpy reference ----------------------------------------------------------


# A convex coast around two islands: the compiled path clips by the coast itself and leaves GEOS the cells
# near an island (the numpy reference sends every cell near any boundary to GEOS).
BASIN = shapely.Polygon(SQUARE.exterior.coords, [[(30, 30), (50, 30), (40, 50)], [(60, 60), (80, 65), (70, 80)]])


@pytest.mark.parametrize("region", [SQUARE, L_SHAPE, WATER, BASIN], ids=["square", "l_shape", "water", "basin"])
def test_compiled_kernels_match_the_numpy_reference(region: shapely.Polygon, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(21)
    cases = list(_degenerate_cases().values()) + [rng.uniform(-5, 105, size=(n, 2)) for n in (1, 3, 17, 120)]
    cases.append(np.round(rng.uniform(-5, 105, size=(60, 2)) / 25.0) * 25.0)  # duplicates, co-circular
    monkeypatch.setattr(coverage, "_TABULATE", False)
    for pts in cases:
        for density in (UNIFORM, MIXTURE):
            monkeypatch.setattr(coverage, "_USE_COMPILED", True)
            fast = partition(pts, region, density, clearance_m=1.0)
            monkeypatch.setattr(coverage, "_USE_COMPILED", False)
            ref = partition(pts, region, density, clearance_m=1.0)
            assert [len(c) for c in fast.cells] == [len(c) for c in ref.cells]
            if region is BASIN:  # the same cells, vertices possibly starting elsewhere
                for i in range(fast.n):
                    diff = _cell_geometry(fast, i).symmetric_difference(_cell_geometry(ref, i), grid_size=1e-9)
                    assert diff.area < 1e-9
            else:
                for a, b in zip(fast.cells, ref.cells, strict=True):
                    for ra, rb in zip(a, b, strict=True):
                        np.testing.assert_allclose(ra, rb, rtol=0, atol=1e-12 * 100)
            np.testing.assert_allclose(fast.masses, ref.masses, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(fast.centroids, ref.centroids, rtol=0, atol=1e-11)
            np.testing.assert_allclose(fast.targets, ref.targets, rtol=0, atol=1e-11)
            assert fast.H == pytest.approx(ref.H, rel=1e-12)


# --- targets -------------------------------------------------------------------------------------------


def test_targets_are_inside_a_non_convex_region() -> None:
    # Collinear sites along the diagonal of an L: a centroid falls into the notch.
    region = shapely.Polygon([(0, 0), (1.2, 0), (1.2, 0.4), (0.5, 0.4), (0.5, 1), (0, 1)])
    pts = np.array([[0.2, 0.2], [0.4, 0.4], [0.6, 0.6], [0.8, 0.8]])
    p = partition(pts, region, UNIFORM)
    outside = ~shapely.intersects_xy(region, p.centroids[:, 0], p.centroids[:, 1])
    assert outside.any(), "the configuration must put a centroid outside the region"
    for i in range(p.n):
        assert region.distance(shapely.Point(p.targets[i])) < 1e-12
        if outside[i]:
            assert _cell_geometry(p, i).distance(shapely.Point(p.targets[i])) < 1e-12
            own = _cell_geometry(p, i).distance(shapely.Point(p.centroids[i]))
            assert np.hypot(*(p.targets[i] - p.centroids[i])) == pytest.approx(own, rel=1e-9)
        else:
            np.testing.assert_array_equal(p.targets[i], p.centroids[i])


def test_nearest_inside_moves_only_outside_points() -> None:
    pts = np.array([[10.0, 10.0], [80.0, 80.0], [130.0, 20.0], [-5.0, 50.0]])
    out = nearest_inside(pts, L_SHAPE)
    np.testing.assert_array_equal(out[0], pts[0])
    for q, r in zip(pts[1:], out[1:], strict=True):
        assert L_SHAPE.distance(shapely.Point(r)) < 1e-12
        assert np.hypot(*(q - r)) == pytest.approx(L_SHAPE.distance(shapely.Point(q)), rel=1e-12)
    assert nearest_inside(np.zeros((0, 2)), L_SHAPE).shape == (0, 2)


# --- degenerate sites ----------------------------------------------------------------------------------


# Total mass of each (region, density) pair, by the reference rule.
_TOTAL = {(id(r), id(d)): _total_mass(r, d) for r in (SQUARE, L_SHAPE) for d in (UNIFORM, MIXTURE)}


def _degenerate_cases() -> dict[str, np.ndarray]:
    ang = np.arange(12) * np.pi / 6 + 0.1
    lattice = np.stack(np.meshgrid(np.arange(5), np.arange(5)), -1).reshape(-1, 2) * 20.0 + 10.0
    th = 0.3
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return {
        "one": np.array([[30.0, 30.0]]),
        "two": np.array([[30.0, 30.0], [31.0, 70.0]]),
        "collinear": np.c_[np.linspace(5, 95, 7), np.linspace(5, 95, 7) * 0.5 + 20],
        "duplicates": np.array([[30.0, 30.0], [30.0, 30.0], [30.0, 30.0], [70.0, 20.0]]),
        "near_duplicates": np.array([[30.0, 30.0], [30.0 + 1e-13, 30.0], [30.0, 30.0 + 1e-7], [70.0, 20.0]]),
        "all_same": np.full((5, 2), 20.0),
        "corners_and_edges": np.array([[0.0, 0.0], [100.0, 100.0], [0.0, 50.0], [50.0, 0.0], [30.0, 90.0]]),
        "cocircular": np.r_[np.c_[np.cos(ang), np.sin(ang)] * 30.0 + 50.0, [[50.0, 50.0]]],
        "cocircular_corner": np.array([[0.0, 50.0], [0.0, 0.0], [100.0, 100.0], [30.0, 90.0]]),
        "lattice": lattice,
        "rotated_lattice": (lattice - 50.0) @ rot.T + 50.0,
        "outside": np.array([[50.0, 50.0], [150.0, 150.0], [-40.0, 20.0], [1e5, -1e5]]),
        "very_close": np.array([[50.0, 50.0], [50.0 + 1e-6, 50.0], [50.0, 50.0 + 1e-6], [10.0, 10.0]]),
    }


@pytest.mark.parametrize("density", [UNIFORM, MIXTURE], ids=["uniform", "mixture"])
@pytest.mark.parametrize("region", [SQUARE, L_SHAPE], ids=["square", "l_shape"])
@pytest.mark.parametrize("case", sorted(_degenerate_cases()))
def test_degenerate_sites_partition_the_total_mass(
    case: str, region: shapely.Polygon, density: Density
) -> None:
    pts = _degenerate_cases()[case]
    p = partition(pts, region, density)
    assert p.centroids.shape == (len(pts), 2) and np.all(np.isfinite(p.centroids))
    _assert_partition_invariants(p, pts, region, _TOTAL[(id(region), id(density))])


def test_coincident_sites_share_their_cell_and_split_it() -> None:
    pts = np.array([[30.0, 30.0], [70.0, 70.0], [30.0, 30.0]])
    p = partition(pts, SQUARE, UNIFORM)
    assert p.cells[0] is p.cells[2]
    np.testing.assert_array_equal(p.centroids[0], p.centroids[2])
    assert p.masses[0] == p.masses[2] == pytest.approx(5000.0 / 2)
    alone = partition(pts[:2], SQUARE, UNIFORM)
    assert p.costs[0] + p.costs[2] == pytest.approx(alone.costs[0], rel=1e-14)


def test_random_configurations_keep_partition_invariants() -> None:
    rng = np.random.default_rng(7)
    for trial in range(60):
        region = (SQUARE, L_SHAPE)[trial % 2]
        n = int(rng.integers(1, 40))
        pts = rng.uniform(-5, 125, size=(n, 2))
        if trial % 3 == 0:  # snap to a coarse grid: duplicates, collinear and co-circular sites
            pts = np.round(pts / 25.0) * 25.0
        p = partition(pts, region, UNIFORM)
        _assert_partition_invariants(p, pts, region, region.area)


# --- water with islands --------------------------------------------------------------------------------



def _rect_second_moment(a: float, b: float, c: float, d: float, p: np.ndarray) -> float:
    """int over [a, b] x [c, d] of |g - p|^2 dA."""
    return (d - c) * ((b - p[0]) ** 3 - (a - p[0]) ** 3) / 3 + (b - a) * ((d - p[1]) ** 3 - (c - p[1]) ** 3) / 3


def _land_distance(water: shapely.Polygon, pts: np.ndarray) -> np.ndarray:
    """Distance (N,) from points in the water to the nearest land (coast or island)."""
    return shapely.distance(water.boundary, shapely.points(pts))


def _assert_targets_keep_clearance(p: Partition, water: shapely.Polygon, clearance: float) -> None:
    assert np.all(shapely.intersects_xy(water, p.targets[:, 0], p.targets[:, 1])), "targets in the water"
    assert np.all(_land_distance(water, p.targets) >= clearance - 1e-9), "targets keep the clearance"


def test_square_with_square_hole_has_exact_uniform_integrals() -> None:
    water = shapely.Polygon([(0, 0), (10, 0), (10, 10), (0, 10)], [[(6, 2), (8, 2), (8, 4), (6, 4)]])
    site = np.array([3.0, 6.0])
    p = partition([site], water, UniformDensity(floor=2.0))
    assert p.masses[0] == pytest.approx(2.0 * 96.0, rel=1e-14)
    np.testing.assert_allclose(p.centroids[0], [(500 - 28) / 96, (500 - 12) / 96], rtol=0, atol=1e-12)
    cost = _rect_second_moment(0, 10, 0, 10, site) - _rect_second_moment(6, 8, 2, 4, site)
    assert p.H == pytest.approx(2.0 * cost, rel=1e-13)
    assert len(p.cells[0]) == 1 and len(p.holes[0]) == 1
    assert not shapely.LinearRing(p.holes[0][0]).is_ccw, "hole rings run clockwise"
    assert shapely.Polygon(p.holes[0][0]).equals(shapely.box(6, 2, 8, 4))


def test_bisector_through_a_hole_splits_it_between_two_cells() -> None:
    water = shapely.Polygon([(0, 0), (10, 0), (10, 10), (0, 10)], [[(4, 4), (6, 4), (6, 6), (4, 6)]])
    p = partition([[2.5, 5.0], [7.5, 5.0]], water, UNIFORM)
    np.testing.assert_allclose(p.masses, [48.0, 48.0], rtol=1e-14)
    np.testing.assert_allclose(p.centroids, [[(125 - 9) / 48, 5.0], [10 - (125 - 9) / 48, 5.0]], atol=1e-12)
    left = _rect_second_moment(0, 5, 0, 10, np.array([2.5, 5.0])) - _rect_second_moment(4, 5, 4, 6, [2.5, 5.0])
    np.testing.assert_allclose(p.costs, [left, left], rtol=1e-13)
    assert p.holes == ((), ()), "the island notches both cells: no interior ring"


@pytest.mark.parametrize("quadrature", QUADRATURES)
def test_mixture_on_water_with_islands_matches_fine_reference(
    quadrature: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    _use_quadrature(quadrature, monkeypatch)
    rng = np.random.default_rng(16)
    pts = rng.uniform(2, 98, size=(40, 2))
    pts = pts[shapely.contains_xy(WATER, pts[:, 0], pts[:, 1])][:8]
    p = partition(pts, WATER, MIXTURE)
    assert any(p.holes), "some cell encloses an island"
    for i in range(p.n):
        g = _cell_geometry(p, i)
        mass, centroid, cost = _reference(g, pts[i], MIXTURE)
        assert p.masses[i] == pytest.approx(mass, rel=1e-9)
        np.testing.assert_allclose(p.centroids[i], centroid, rtol=0, atol=1e-9)
        assert p.costs[i] == pytest.approx(cost, rel=1e-9)
    assert p.masses.sum() == pytest.approx(_total_mass(WATER, MIXTURE), rel=1e-10)


def test_site_on_an_island_gets_the_water_around_it() -> None:
    # The cell of the site on the island rings the island; its centroid (the island's centre) is on land.
    water = shapely.Polygon([(0, 0), (100, 0), (100, 100), (0, 100)], [[(35, 35), (65, 35), (65, 65), (35, 65)]])
    pts = np.array([[50.0, 50.0], [5.0, 5.0], [95.0, 5.0], [95.0, 95.0], [5.0, 95.0]])
    p = partition(pts, water, UNIFORM, clearance_m=3.0)
    _assert_partition_invariants(p, pts, water, water.area)
    assert len(p.holes[0]) == 1
    np.testing.assert_allclose(p.centroids[0], [50.0, 50.0], atol=1e-9)
    target = shapely.Point(p.targets[0])
    assert _cell_geometry(p, 0).distance(target) < 1e-9, "moved into its own cell"
    assert _land_distance(water, p.targets[:1])[0] == pytest.approx(3.0, rel=2e-3), "the nearest such point"
    _assert_targets_keep_clearance(p, water, 3.0)


def test_cell_swallowed_by_an_island_goes_to_the_nearest_water() -> None:
    water = shapely.Polygon([(0, 0), (100, 0), (100, 100), (0, 100)], [[(20, 20), (80, 20), (80, 80), (20, 80)]])
    pts = np.array([[50.0, 50.0], [50.0, 10.0], [50.0, 90.0], [10.0, 50.0], [90.0, 50.0]])
    p = partition(pts, water, MIXTURE, clearance_m=2.0)
    assert p.cells[0] == () and p.masses[0] == 0.0 and p.costs[0] == 0.0
    _assert_partition_invariants(p, pts, water, _total_mass(water, MIXTURE))
    _assert_targets_keep_clearance(p, water, 2.0)
    assert _land_distance(water, p.targets[:1])[0] == pytest.approx(2.0, rel=2e-3)
    assert np.hypot(*(p.targets[0] - pts[0])) == pytest.approx(32.0, rel=2e-3)


@pytest.mark.parametrize("density", [UNIFORM, MIXTURE], ids=["uniform", "mixture"])
def test_single_site_on_water_with_islands_owns_all_of_it(density: Density) -> None:
    p = partition([[10.0, 90.0]], WATER, density, clearance_m=2.0)
    mass, centroid, cost = _reference(WATER, np.array([10.0, 90.0]), density)
    assert p.masses[0] == pytest.approx(mass, rel=1e-10)
    np.testing.assert_allclose(p.centroids[0], centroid, atol=1e-9)
    assert p.H == pytest.approx(cost, rel=1e-10)
    assert len(p.cells[0]) == 1 and len(p.holes[0]) == 2


def test_targets_keep_the_clearance_and_stay_the_centroid_where_they_can() -> None:
    pts = np.array([[10.0, 90.0], [37.0, 92.0], [67.0, 62.0], [27.0, 28.0], [90.0, 10.0], [50.0, 40.0]])
    for clearance in (0.0, 2.0, 6.0):
        p = partition(pts, WATER, MIXTURE, clearance_m=clearance)
        _assert_targets_keep_clearance(p, WATER, clearance)
        inside = shapely.contains_xy(WATER, p.centroids[:, 0], p.centroids[:, 1])
        clear = inside & (_land_distance(WATER, p.centroids) > 1.01 * clearance)
        np.testing.assert_array_equal(p.targets[clear], p.centroids[clear])
        assert not clear.all(), "the configuration must move some centroids"
        for i in np.flatnonzero(~clear):
            own = _cell_geometry(p, i).intersection(WATER.buffer(-clearance * 1.01))
            if not own.is_empty:  # the nearest point of its cell within the shrunk water
                assert _cell_geometry(p, i).distance(shapely.Point(p.targets[i])) < 1e-9
                d = np.hypot(*(p.targets[i] - p.centroids[i]))
                assert d <= own.distance(shapely.Point(p.centroids[i])) + 1e-9


def test_random_waters_with_islands_keep_partition_invariants() -> None:
    rng = np.random.default_rng(17)
    for trial in range(24):
        holes: list[shapely.Polygon] = []
        for _ in range(int(rng.integers(0, 4))):
            c, r = rng.uniform(15, 85, size=2), rng.uniform(3, 12)
            isle = shapely.Point(c).buffer(r, quad_segs=int(rng.integers(1, 4)))  # squares to 12-gons
            if all(isle.distance(h) > 1.0 for h in holes):
                holes.append(isle)
        water = shapely.Polygon(L_SHAPE.exterior.coords if trial % 2 else SQUARE.exterior.coords,
                                [h.exterior.coords for h in holes])
        water = water if water.is_valid else shapely.Polygon(SQUARE.exterior.coords)
        n = int(rng.integers(1, 30))
        pts = rng.uniform(-5, 105, size=(n, 2))
        if trial % 3 == 0:
            pts = np.round(pts / 25.0) * 25.0
        clearance = float(rng.choice([0.0, 1.0, 3.0]))
        density = MIXTURE if trial % 5 == 0 else UNIFORM
        mass = water.area if density is UNIFORM else _total_mass(water, MIXTURE)
        p = partition(pts, water, density, clearance_m=clearance)
        _assert_partition_invariants(p, pts, water, mass)
        _assert_targets_keep_clearance(p, water, clearance)


def test_clearance_must_be_finite_and_non_negative() -> None:
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="clearance_m"):
            partition([[50.0, 50.0]], SQUARE, UNIFORM, clearance_m=bad)


def test_partition_without_holes_fills_one_empty_entry_per_site() -> None:
    p = partition([[20.0, 20.0], [60.0, 70.0]], SQUARE, UNIFORM)
    q = Partition(cells=p.cells, centroids=p.centroids, targets=p.targets, masses=p.masses, costs=p.costs, H=p.H)
    assert p.holes == q.holes == ((), ())


# --- contract ------------------------------------------------------------------------------------------


def test_partition_is_immutable_and_typed() -> None:
    p = partition([[20.0, 20.0], [60.0, 70.0]], SQUARE, MIXTURE)
    assert isinstance(p.H, float)
    for arr in (p.centroids, p.targets, p.masses, p.costs, p.cells[0][0]):
        with pytest.raises(ValueError):
            arr[0] = 0.0
    with pytest.raises(AttributeError):
        p.H = 0.0  # type: ignore[misc]


def test_no_sites_give_an_empty_partition() -> None:
    p = partition(np.zeros((0, 2)), SQUARE, UNIFORM)
    assert p.n == 0 and p.H == 0.0 and p.centroids.shape == (0, 2)


@pytest.mark.parametrize("bad", [np.array([[np.nan, 1.0]]), np.zeros((3, 3)), np.zeros(4)])
def test_invalid_positions_are_rejected(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        partition(bad, SQUARE, UNIFORM)


def test_live_density_edit_partitions_with_the_new_density() -> None:
    # End to end: a running simulation rebuilds its density on an edit; the next partitions use the new
    # density's table and hold the closed-form mass of the edited mixture.
    from rsv_engine.mission.edits import ParamEdit
    from rsv_engine.mission.presets import get_preset
    from rsv_engine.sim.simulation import Simulation

    coverage.warm_up()
    sim = Simulation(get_preset("hotspot").model_copy(update={"duration_s": 5.0}))
    sim.run(until_s=0.5)
    old = sim.density
    sim.submit_edit(ParamEdit.model_validate({"add_gaussians": [{"mean": [20, 80], "sigma": [9, 7], "weight": 4.0}]}))
    sim.run(until_s=1.0)
    new = sim.density
    assert new is not old and isinstance(new, GaussianMixtureDensity) and new.n_components == 3
    region = sim._region
    assert new.antiderivative_table(tuple(shapely.bounds(region))) is not None, "the new density's table"
    part = sim.partition
    assert part is not None and part.n == 6
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(coverage, "_TABULATE", False)
        total_new = partition([[50.0, 50.0]], region, new).masses.sum()
        total_old = partition([[50.0, 50.0]], region, old).masses.sum()
    assert part.masses.sum() == pytest.approx(total_new, rel=1e-10)
    assert abs(total_new - total_old) > 100.0, "the edit added mass"


def _guarded(pts: np.ndarray) -> np.ndarray:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half_diag = 0.5 * (lo + hi), 0.5 * float(np.hypot(*(hi - lo))) + 1.0
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    return np.vstack([pts, centre + coverage.GUARD_DISTANCE * half_diag * square])


def test_compiled_delaunay_is_qhulls_triangulation() -> None:
    from scipy.spatial import Delaunay

    kernel = coverage._compiled(coverage._delaunay_py)
    rng = np.random.default_rng(3)
    clusters = np.concatenate([rng.normal(c, 2.0, size=(40, 2)) for c in ((20, 20), (80, 30), (50, 90))])
    cases = [rng.uniform(0, 100, size=(n, 2)) for n in (2, 3, 7, 50, 400)]
    cases += [clusters, rng.normal(size=(200, 2)) * [100.0, 0.1], rng.uniform(0, 10.0, size=(30, 2)) + 1e5]
    for pts in cases:
        allp = _guarded(pts)
        simp, nbr, side2, cc, repaired = kernel(allp, *coverage._NO_TRIANGULATION)
        assert simp.shape == (2 * len(pts) + 2, 3) and not repaired
        numpy_tr = coverage._sides(coverage._CompiledDelaunay(allp, simp, nbr, coverage._NO_COPLANAR))
        np.testing.assert_array_equal(side2, numpy_tr.side2)  # as the numpy code computes them
        np.testing.assert_array_equal(cc, coverage._circumcentre_values(numpy_tr)[0])
        qhull = Delaunay(allp).simplices
        assert {tuple(s) for s in np.sort(simp, axis=1)} == {tuple(s) for s in np.sort(qhull, axis=1)}
        d1, d2 = allp[simp[:, 1]] - allp[simp[:, 0]], allp[simp[:, 2]] - allp[simp[:, 0]]
        assert np.all(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > 0)  # CCW
        for t, k in zip(*np.nonzero(nbr >= 0), strict=True):  # the side opposite corner k is shared with nbr
            side = set(simp[t]) - {simp[t, k]}
            assert side <= set(simp[nbr[t, k]]) and t in nbr[nbr[t, k]]
        hull = set(range(len(pts), len(pts) + 4))
        assert all(set(simp[t]) - {simp[t, k]} <= hull for t, k in zip(*np.nonzero(nbr < 0), strict=True))
    # Undecidable signs (duplicates, co-circular lattices, a site on the guards' diagonal): it gives up.
    lattice = np.stack(np.meshgrid(np.arange(5), np.arange(5)), -1).reshape(-1, 2) * 20.0 + 10.0
    for pts in (np.array([[1.0, 2.0], [1.0, 2.0], [5.0, 0.0]]), lattice, np.array([[3.0, 3.0]])):
        assert kernel(_guarded(pts), *coverage._NO_TRIANGULATION)[0].shape == (0, 3)


def test_compiled_delaunay_repairs_the_previous_triangulation() -> None:
    kernel = coverage._compiled(coverage._delaunay_py)
    rng = np.random.default_rng(8)
    pts = rng.uniform(0, 100, size=(300, 2))
    allp = _guarded(pts)
    prev = kernel(allp, *coverage._NO_TRIANGULATION)[:2]
    for step, expect_repair in ((0.0, True), (0.001, True), (30.0, False)):
        moved = allp.copy()
        moved[:-4] += rng.normal(size=pts.shape) * step
        fresh = kernel(moved, *coverage._NO_TRIANGULATION)
        again = kernel(moved, *prev)
        assert again[4] is expect_repair  # far moves invert triangles: it builds afresh
        # The same triangles, their squared sides and circumcentres bit for bit (rows in another order).
        key = {tuple(sorted(s)): (s2, c) for s, s2, c in zip(fresh[0], fresh[2], fresh[3], strict=True)}
        assert len(key) == again[0].shape[0]
        for s, s2, c in zip(again[0], again[2], again[3], strict=True):
            f2, fc = key[tuple(sorted(s))]
            np.testing.assert_array_equal(np.sort(s2), np.sort(f2))
            np.testing.assert_array_equal(c, fc)


def test_partition_does_not_depend_on_the_previous_call(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(9)
    pts = rng.uniform(0, 100, size=(80, 2))
    monkeypatch.setattr(coverage, "_LAST_TRIANGULATION", {})
    partition(pts, SQUARE, MIXTURE)  # leaves its triangulation to start the next one from
    moved = pts + rng.normal(size=pts.shape) * 0.1
    after = partition(moved, SQUARE, MIXTURE, clearance_m=1.0)
    coverage._LAST_TRIANGULATION.clear()
    fresh = partition(moved, SQUARE, MIXTURE, clearance_m=1.0)
    for a, b in zip(after.cells, fresh.cells, strict=True):
        np.testing.assert_array_equal(a[0], b[0])
    for name in ("centroids", "targets", "masses", "costs"):
        np.testing.assert_array_equal(getattr(after, name), getattr(fresh, name))


@pytest.mark.parametrize("density", [UNIFORM, MIXTURE], ids=["uniform", "mixture"])
def test_partition_is_the_same_with_qhull(density: Density, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(5)
    cases = [rng.uniform(-5, 105, size=(n, 2)) for n in (2, 9, 60, 300)] + list(_degenerate_cases().values())
    for pts in cases:
        fast = partition(pts, WATER, density, clearance_m=1.0)
        monkeypatch.setitem(coverage._kernels, "_delaunay_py", False)  # Qhull only
        ref = partition(pts, WATER, density, clearance_m=1.0)
        monkeypatch.undo()
        for a, b in zip(fast.cells + fast.holes, ref.cells + ref.holes, strict=True):
            assert len(a) == len(b)
            for ra, rb in zip(a, b, strict=True):
                np.testing.assert_allclose(ra, rb, rtol=0, atol=1e-12 * 100)
        np.testing.assert_allclose(fast.masses, ref.masses, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fast.centroids, ref.centroids, rtol=0, atol=1e-12 * 100)
        np.testing.assert_allclose(fast.targets, ref.targets, rtol=0, atol=1e-12 * 100)
        assert fast.H == pytest.approx(ref.H, rel=1e-12)


def test_rings_made_on_first_access_are_the_eager_ones() -> None:
    rng = np.random.default_rng(12)
    pts = rng.uniform(0, 100, size=(40, 2))
    for region in (SQUARE, WATER):
        p = partition(pts, region, MIXTURE)
        assert p.n == 40 and "_made_rings" not in vars(p)  # not made until read
        outer, inner = coverage._ring_tuples(coverage._voronoi_cells(*_cells_args(pts, region)), 40)
        assert p.cells is p.cells and p.holes is p.holes and isinstance(p.cells, tuple)
        for a, b in zip(p.cells + p.holes, tuple(outer) + tuple(inner), strict=True):
            assert isinstance(a, tuple) and len(a) == len(b)
            for ra, rb in zip(a, b, strict=True):
                np.testing.assert_array_equal(ra, rb)
                assert not ra.flags.writeable


@pytest.mark.parametrize("region", [SQUARE, L_SHAPE, WATER], ids=["square", "l-shape", "islands"])
def test_flat_cells_are_the_rings_end_to_end(region: shapely.Polygon) -> None:
    # read from the vertex buffer before any ring is made, then again from the rings: the same arrays
    rng = np.random.default_rng(5)
    pts = np.concatenate([rng.uniform(0, 100, size=(30, 2)), [[62.0, 60.0], [22.0, 25.0]]])  # two on islands
    for sites in (pts, np.concatenate([pts, pts[:3]])):  # distinct sites (lazy rings); coincident ones
        p = partition(sites, region, MIXTURE)
        flat, lengths, counts = p.flat_cells()
        ref = coverage.flat_rings(p.cells)
        assert flat.shape == (int(lengths.sum()), 2) and flat.flags.c_contiguous
        assert counts.tolist() == [len(c) for c in p.cells] and len(counts) == len(sites)
        for got, want in zip((flat, lengths, counts), ref, strict=True):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(np.concatenate([r for c in p.cells for r in c]), flat)


def _cells_args(pts: np.ndarray, region: shapely.Polygon) -> tuple:
    reg = coverage._region(region)
    lo, hi = np.minimum(pts.min(axis=0), reg.bounds[:2]), np.maximum(pts.max(axis=0), reg.bounds[2:])
    centre, half_diag = 0.5 * (lo + hi), 0.5 * float(np.hypot(*(hi - lo)))
    tri = coverage._triangulate(pts, centre, half_diag)
    return pts, tri, reg, coverage.VERTEX_TOL_REL * half_diag


def _table_pass_reference(cells, sites: np.ndarray, table) -> np.ndarray:  # noqa: ANN001 - private types
    """The compiled tabulated pass in plain Python and numpy (`AntiderivativeTable.evaluate`), shape (4, n):
    per edge and site, oint G dy, -oint u H dx, oint v G dy, oint v^2 G dy - oint u^2 H dx at the edge's
    Gauss points."""
    out = np.zeros((4, sites.shape[0]))
    site_of = np.repeat(cells.ring_site, cells.ring_len)
    for r in range(cells.ring_start.size):
        k0, nr = int(cells.ring_start[r]), int(cells.ring_len[r])
        for k in range(k0, k0 + nr):
            p = int(cells.partner[k])
            if 0 <= p < k:
                continue
            (x0, y0), (x1, y1) = cells.verts[k], cells.verts[k + 1 if k + 1 < k0 + nr else k0]
            dx, dy = x1 - x0, y1 - y0
            norm = np.hypot(dx / table.sigma_min[0], dy / table.sigma_min[1])
            if norm == 0.0:
                continue
            pieces = max(1, int(np.ceil(norm / coverage.PIECE_SIGMA)))
            tau, wq = coverage._RULES[int(coverage._rule_of(np.array([norm / pieces]))[0])]
            t = ((np.arange(pieces)[:, None] + tau) / pieces).ravel()
            w = np.tile(wq, pieces) / pieces
            x, y = x0 + t * dx, y0 + t * dy
            g, h = table.evaluate(x, y)
            for s, sign in ((site_of[k], 1.0), (site_of[p] if p >= 0 else -1, -1.0)):
                if s < 0:
                    continue
                u, v = x - sites[s, 0], y - sites[s, 1]
                ww = sign * w
                out[:, s] += [dy * (ww @ g), -dx * (ww @ (u * h)), dy * (ww @ (v * g)),
                              dy * (ww @ (v * v * g)) - dx * (ww @ (u * u * h))]
    return out


@pytest.mark.parametrize("n", [3, 40, 400])
@pytest.mark.parametrize("region", ["square", "water"])
def test_tabulated_pass_matches_its_numpy_counterpart(n: int, region: str) -> None:
    # 3 sites: long edges in many pieces across tiles; 400: short edges, mostly within one tile. The water
    # (L-shaped coast, islands) has cells clipped by GEOS, with hole rings and no edge partners.
    size = 1000.0
    dens = _random_mixture(8, size, seed=n)
    water = shapely.box(0, 0, size, size)
    if region == "water":
        water = shapely.affinity.scale(WATER, 10, 10, origin=(0, 0))
    rng = np.random.default_rng(n)
    pts = rng.uniform(0, size, size=(n, 2))
    pts = pts[shapely.contains_xy(water, pts[:, 0], pts[:, 1])]
    table = coverage._table_for(dens, coverage._region(water))
    cells = coverage._voronoi_cells(*_cells_args(pts, water))
    if cells.partner is None:
        cells = dataclasses.replace(cells, partner=np.full(cells.verts.shape[0], -1, np.intp))
    got = coverage._tabulated_moments(cells, pts, table, dens.floor)
    # The same pass makes the rings' polygon moments, as the ring kernel does (up to FMA contraction).
    ring = coverage._compiled(coverage._ring_moments_py)(cells.verts, cells.ring_start, cells.ring_len,
                                                         cells.ring_site, pts)
    np.testing.assert_allclose(got[:4], ring, rtol=1e-13, atol=1e-13 * np.abs(ring).max())
    ref = _table_pass_reference(cells, pts, table) + dens.floor * ring
    for a, b in zip(got[4:8], ref, strict=True):  # mass, first moments, second moment
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())


def test_partition_pickles_and_copies_with_its_rings() -> None:
    import copy
    import pickle

    p = partition(np.random.default_rng(13).uniform(0, 100, size=(12, 2)), WATER, MIXTURE)
    for q in (pickle.loads(pickle.dumps(p)), copy.deepcopy(p), copy.copy(p)):
        assert isinstance(q, Partition) and q.n == p.n and q.H == p.H
        np.testing.assert_array_equal(q.targets, p.targets)
        for a, b in zip(q.cells + q.holes, p.cells + p.holes, strict=True):
            assert len(a) == len(b) and all(np.array_equal(r, s) for r, s in zip(a, b, strict=True))


# --- several threads: the same partition -----------------------------------------------------------------


@pytest.mark.parametrize("density", ["uniform", "mixture", "pure"])
def test_partition_is_the_same_on_one_and_two_threads(density: str) -> None:
    numba = pytest.importorskip("numba")
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here")
    size = 1000.0
    n = 3 * coverage.PARALLEL_MIN_SITES  # above the threshold: cells and Gauss points split between threads
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, size, size=(n, 2))
    dens = {"uniform": UNIFORM, "mixture": _random_mixture(32, size, seed=3)}.get(density)
    if dens is None:  # floor 0: some cells in closed form
        mix = _random_mixture(32, size, seed=3, sigma_rel=1 / 30)
        dens = GaussianMixtureDensity(floor=0.0, means=mix.means, sigmas=mix.sigmas, weights=mix.weights)
    water = shapely.box(0, 0, size, size)
    coverage.warm_up()
    before = numba.get_num_threads()
    try:
        out = []
        for threads in (1, 2, 1):
            numba.set_num_threads(threads)
            out.append(partition(pts, water, dens, clearance_m=2.0))
    finally:
        numba.set_num_threads(before)
    for p in out[1:]:
        for name in ("centroids", "targets", "masses", "costs"):
            assert np.array_equal(getattr(p, name), getattr(out[0], name)), name
        assert p.H == out[0].H
        for a, b in zip(p.flat_cells(), out[0].flat_cells(), strict=True):
            assert np.array_equal(a, b)


def test_pure_mixture_centroids_match_the_closed_form(monkeypatch: pytest.MonkeyPatch) -> None:
    # floor 0 and 1e-15 x the peak: the cells far from every bump take the closed form (`_table_weak`), the
    # others the table; all within 1e-9 of the side of the closed form everywhere.
    size = 1000.0
    water = shapely.box(0, 0, size, size)
    coverage.warm_up()
    for sigma_rel, floor_rel in ((0.1, 0.0), (1 / 30, 1e-15), (1 / 30, 0.0)):
        mix = _random_mixture(32, size, seed=7, sigma_rel=sigma_rel)
        dens = GaussianMixtureDensity(floor=floor_rel * float(mix.weights.max()), means=mix.means,
                                      sigmas=mix.sigmas, weights=mix.weights)
        for n in (6, 128, 700):
            pts = np.random.default_rng(n).uniform(0, size, size=(n, 2))
            monkeypatch.setattr(coverage, "_TABULATE", True)
            before = list(coverage.table_cell_counts)
            tab = partition(pts, water, dens)
            assert coverage.table_cell_counts[0] > before[0], "the table was used"
            monkeypatch.setattr(coverage, "_TABULATE", False)
            exact = partition(pts, water, dens)
            np.testing.assert_allclose(tab.centroids, exact.centroids, rtol=0, atol=1e-9 * size)
            good = exact.masses > 1e-300
            np.testing.assert_allclose(tab.masses[good], exact.masses[good], rtol=1e-6)


def test_a_pure_mixture_is_a_density() -> None:
    dens = GaussianMixtureDensity(floor=0.0, means=[[50.0, 50.0]], sigmas=[[1.0, 1.0]], weights=[1.0])
    far = np.array([[5.0, 5.0], [95.0, 95.0], [50.0, 52.0]])  # two cells with no mass at all
    p = partition(far, SQUARE, dens)
    assert np.all(np.isfinite(p.centroids))
    assert p.masses.sum() == pytest.approx(2 * np.pi, rel=1e-9)
    with pytest.raises(ValueError, match="floor"):
        GaussianMixtureDensity(floor=0.0, means=np.zeros((0, 2)), sigmas=np.zeros((0, 2)), weights=np.zeros(0))
