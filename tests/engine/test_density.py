"""Density objects built from a DensitySpec: values, grid layout, immutability."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_engine.mission.scenario import DensitySpec, GaussianSpec
from rsv_engine.world.density import GaussianMixtureDensity, UniformDensity, build_density


def _mixture_spec() -> DensitySpec:
    return DensitySpec(
        kind="gaussian_mixture",
        floor=0.2,
        components=[
            GaussianSpec(mean=(70.0, 70.0), sigma=(12.0, 12.0), weight=3.0),
            GaussianSpec(mean=(30.0, 60.0), sigma=(8.0, 20.0), weight=1.5),
        ],
    )


def _direct(xy: np.ndarray, spec: DensitySpec) -> np.ndarray:
    out = np.full(len(xy), spec.floor)
    for c in spec.components:
        zx = (xy[:, 0] - c.mean[0]) / c.sigma[0]
        zy = (xy[:, 1] - c.mean[1]) / c.sigma[1]
        out += c.weight * np.exp(-0.5 * zx**2 - 0.5 * zy**2)
    return out


def test_uniform_spec_builds_constant_density() -> None:
    d = build_density(DensitySpec(floor=2.5))
    assert isinstance(d, UniformDensity) and d.is_uniform
    xy = np.random.default_rng(0).uniform(-50, 150, size=(7, 2))
    np.testing.assert_array_equal(d.evaluate(xy), np.full(7, 2.5))
    assert d.grid(0, 1, 0, 1, 4, 3).shape == (3, 4)


def test_mixture_evaluates_floor_plus_peak_heights() -> None:
    spec = _mixture_spec()
    d = build_density(spec)
    assert isinstance(d, GaussianMixtureDensity) and not d.is_uniform
    xy = np.random.default_rng(1).uniform(-20, 120, size=(500, 2))
    np.testing.assert_allclose(d.evaluate(xy), _direct(xy, spec), rtol=1e-14)
    # weight is the peak height above the floor (bumps far apart enough not to matter at 1e-6)
    one = build_density(DensitySpec(kind="gaussian_mixture", floor=0.5, components=spec.components[:1]))
    assert one.evaluate(np.array([[70.0, 70.0]]))[0] == pytest.approx(3.5, rel=1e-15)


def test_grid_rows_are_y_and_match_evaluate() -> None:
    spec = _mixture_spec()
    d = build_density(spec)
    g = d.grid(0.0, 100.0, 10.0, 90.0, 21, 9)
    assert g.shape == (9, 21)
    xs, ys = np.linspace(0, 100, 21), np.linspace(10, 90, 9)
    xx, yy = np.meshgrid(xs, ys)
    np.testing.assert_allclose(g, _direct(np.c_[xx.ravel(), yy.ravel()], spec).reshape(9, 21), rtol=1e-13)


def test_evaluate_handles_many_points_in_chunks() -> None:
    spec = DensitySpec(
        kind="gaussian_mixture",
        floor=0.1,
        components=[GaussianSpec(mean=(float(k), 0.0), sigma=(3.0, 3.0), weight=1.0) for k in range(200)],
    )
    xy = np.random.default_rng(2).uniform(0, 200, size=(20_000, 2))
    np.testing.assert_allclose(build_density(spec).evaluate(xy), _direct(xy, spec), rtol=1e-12)


def test_mixture_without_components_is_uniform() -> None:
    d = build_density(DensitySpec(kind="gaussian_mixture", floor=0.3))
    assert d.is_uniform
    np.testing.assert_array_equal(d.evaluate(np.zeros((3, 2))), np.full(3, 0.3))
    np.testing.assert_array_equal(d.grid(0, 1, 0, 1, 2, 2), np.full((2, 2), 0.3))


def test_density_arrays_are_read_only() -> None:
    d = build_density(_mixture_spec())
    assert isinstance(d, GaussianMixtureDensity)
    for arr in (d.means, d.sigmas, d.weights):
        with pytest.raises(ValueError):
            arr[0] = 0.0
    with pytest.raises(AttributeError):
        d.floor = 2.0  # type: ignore[misc]


def test_invalid_density_parameters_are_rejected() -> None:
    with pytest.raises(ValueError):
        UniformDensity(floor=0.0)
    with pytest.raises(ValueError):
        GaussianMixtureDensity(floor=1.0, means=np.zeros((2, 2)), sigmas=np.ones((1, 2)), weights=np.ones(2))
    with pytest.raises(ValueError):
        GaussianMixtureDensity(floor=1.0, means=np.zeros((1, 2)), sigmas=-np.ones((1, 2)), weights=np.ones(1))
    with pytest.raises(ValueError):
        build_density(_mixture_spec()).evaluate(np.zeros(3))


# --- tabulated x-antiderivatives ---------------------------------------------------------------------------


def _mixture(k: int, seed: int, sigma: float = 10.0) -> GaussianMixtureDensity:
    rng = np.random.default_rng(seed)
    return GaussianMixtureDensity(
        floor=0.1,
        means=rng.uniform(10, 90, size=(k, 2)),
        sigmas=rng.uniform(0.5, 1.5, size=(k, 2)) * sigma,
        weights=rng.uniform(1, 4, size=k),
    )


def _antiderivatives(
    dens: GaussianMixtureDensity, x: np.ndarray, y: np.ndarray, origin: tuple[float, float]
) -> np.ndarray:
    """G and H of `AntiderivativeTable` for the bumps, in closed form at points (M,); shape (2, M)."""
    from rsv_engine.world.density import _bump_x_antiderivative

    m, s, w = dens.means, dens.sigmas, dens.weights
    return np.array([[_bump_x_antiderivative(np.array([xi]), np.array([yi]), origin[0], m, s, w)[0, 0],
                      _bump_x_antiderivative(np.array([yi]), np.array([xi]), origin[1], m[:, ::-1], s[:, ::-1],
                                             w)[0, 0]] for xi, yi in zip(x, y, strict=True)]).T


def test_closed_form_antiderivatives_match_adaptive_quadrature() -> None:
    from scipy.integrate import quad

    dens = _mixture(5, seed=3)
    origin = (0.0, -5.0)

    def phi(x: float, y: float) -> float:
        return float(dens.evaluate([[x, y]])[0] - dens.floor)

    for x, y in ((37.0, 41.0), (95.0, 12.0), (3.0, 77.0)):
        ref = [quad(lambda s, y=y: phi(s, y), origin[0], x, epsabs=0, epsrel=1e-13, limit=200)[0],
               quad(lambda s, x=x: phi(x, s), origin[1], y, epsabs=0, epsrel=1e-13, limit=200)[0]]
        got = _antiderivatives(dens, np.array([x]), np.array([y]), origin)[:, 0]
        np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-11 * max(ref))


def test_table_interpolates_the_closed_form_to_1e_12_of_its_peak() -> None:
    dens = _mixture(32, seed=4)
    bounds = (0.0, -5.0, 100.0, 110.0)
    table = dens.antiderivative_table(bounds)
    assert table is not None and table.rest is None and table.components.size == 32
    rng = np.random.default_rng(5)
    x, y = rng.uniform(0, 100, 400), rng.uniform(-5, 110, 400)
    got = table.evaluate(x, y)
    ref = _antiderivatives(dens, x, y, bounds[:2])
    assert np.all(np.abs(got - ref).max(axis=1) <= 1e-12 * np.abs(ref).max(axis=1))


def test_table_is_built_once_per_density_and_box() -> None:
    dens = _mixture(3, seed=6)
    t = dens.antiderivative_table((0.0, 0.0, 100.0, 100.0))
    assert dens.antiderivative_table((0.0, 0.0, 100.0, 100.0)) is t
    assert dens.antiderivative_table((0.0, 0.0, 50.0, 100.0)) is not t
    assert _mixture(3, seed=6).antiderivative_table((0.0, 0.0, 100.0, 100.0)) is not t, "per density object"
    assert GaussianMixtureDensity(floor=1.0, means=np.zeros((0, 2)), sigmas=np.zeros((0, 2)),
                                  weights=np.zeros(0)).antiderivative_table((0.0, 0.0, 1.0, 1.0)) is None


def test_bumps_too_narrow_for_the_table_stay_in_closed_form() -> None:
    from rsv_engine.world.density import TABLE_MAX_TILES

    dens = GaussianMixtureDensity(
        floor=0.1,
        means=np.array([[40.0, 30.0], [50.0, 50.0], [20.0, 80.0]]),
        sigmas=np.array([[0.05, 0.08], [15.0, 10.0], [0.2, 0.03]]),
        weights=np.array([100.0, 2.0, 50.0]),
    )
    table = dens.antiderivative_table((0.0, 0.0, 100.0, 100.0))
    assert table is not None
    np.testing.assert_array_equal(table.components, [1])
    assert table.rest is not None and table.rest.n_components == 2
    assert table.coefs.shape[0] * table.coefs.shape[1] <= TABLE_MAX_TILES
