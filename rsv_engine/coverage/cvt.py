"""Coverage: Voronoi cells clipped to the region, their masses, mass centroids and locational cost (eq. 3)."""

from __future__ import annotations

import functools
import math
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError
from scipy.special import erfc

from rsv_engine import _jit
from rsv_engine.world.density import (
    TABLE_DEGREE,
    TABLE_STRIDE,
    AntiderivativeTable,
    Density,
    GaussianMixtureDensity,
    UniformDensity,
)

__all__ = ["Partition", "flat_rings", "nearest_inside", "partition", "tabulation_ready", "warm_up"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

# --- numerical choices -----------------------------------------------------------------------------------
# Sites closer than this (relative to the region's size) are one site: their Voronoi bisector is numerically
# meaningless, so they share one cell and split its mass and cost equally.
MERGE_TOL_REL = 1e-9
# Consecutive cell vertices closer than this (relative to the problem's size) are merged: co-circular sites
# give several circumcentres that differ only by rounding, which would leave sub-ulp "notches" in a cell.
VERTEX_TOL_REL = 1e-11
# Four guard sites at this many half-diagonals from the centre make every real cell bounded (also for N = 1
# and collinear sites) while staying far enough (> 3/sqrt(2)) never to own a point of the bounding box.
GUARD_DISTANCE = 10.0
# Gaussian quadrature (SPEC section 3, route (b)): a bump is negligible beyond CUT_SIGMA standard deviations
# (exp(-32) = 1.3e-14 of its peak, 1e-15 of its mass); edge pieces span at most PIECE_SIGMA deviations.
CUT_SIGMA = 8.0
PIECE_SIGMA = 2.0
# Gauss-Legendre rule by piece length (in sigma units), each with a worst-case error of ~1e-12 of the peak
# per unit length for a Gaussian times a quadratic: 3 points up to 0.05 sigma, 4 up to 0.2, 5 up to 0.5,
# 6 up to 1 and 8 up to 2.
_RULE_LIMITS = np.array([0.05, 0.2, 0.5, 1.0, PIECE_SIGMA])
_RULE_POINTS = (3, 4, 5, 6, 8)
_RULES = tuple(
    (0.5 * (x + 1.0), 0.5 * w) for x, w in (np.polynomial.legendre.leggauss(n) for n in _RULE_POINTS)
)
# One (edge, bump) pair of the windowed Gaussian pass costs about this many evaluations of the dense pass
# (all bumps at every point); both evaluate their arrays in chunks of _DENSE_CHUNK elements.
_WINDOWED_PAIR_COST = 16
_DENSE_CHUNK = 1 << 14  # ~128 kB temporaries stay in cache
# Above this many edges the convex "vertex inside region" test goes to GEOS instead of an (M, E) numpy test.
_NUMPY_INSIDE_MAX_EDGES = 64
# Segments per quarter circle of the arcs of the water shrunk by the clearance (see `_shrunk`).
_SHRINK_QUAD_SEGS = 16
_SQRT_HALF_PI = math.sqrt(0.5 * math.pi)
_SQRT_HALF = math.sqrt(0.5)
_NEXT = np.array([1, 2, 0])  # corner k -> k + 1 (mod 3)
_PREV = np.array([2, 0, 1])  # corner k -> k + 2 (mod 3)


@dataclass(frozen=True, eq=False)
class Partition:
    """Voronoi partition of the water for N sites, with the integrals of eq. (3)."""

    cells: tuple[tuple[FloatArray, ...], ...]
    """Per site, the exterior rings of its cell: one (M, 2) array per connected piece, CCW, not closed.
    Sites at the same point share one cell (the same rings). A site whose cell misses the water has ()."""
    centroids: FloatArray
    """Mass centroids p_c = int_V g phi / M. Shape (N, 2)."""
    targets: FloatArray
    """Where each vehicle is sent: its centroid where that lies in the water at least `clearance_m` from
    land, else the nearest point of its cell within the shrunk water, else of the shrunk water. Shape (N, 2)."""
    masses: FloatArray
    """M_i = int_{V_i} phi. Shape (N,)."""
    costs: FloatArray
    """int_{V_i} |p_i - g|^2 phi. Shape (N,)."""
    H: float
    """Locational cost, the sum of `costs`."""
    holes: tuple[tuple[FloatArray, ...], ...] = ()
    """Per site, the interior rings of its cell's pieces (islands inside the cell): (M, 2) arrays, CW, not
    closed; () for a cell without holes. Left empty by the caller, it is filled with () per site."""

    def __post_init__(self) -> None:
        n = len(self.cells)
        if not self.holes:
            object.__setattr__(self, "holes", ((),) * n)
        if len(self.holes) != n:
            raise ValueError(f"holes: expected {n} entries, got {len(self.holes)}")
        self._freeze_arrays(n)

    def _freeze_arrays(self, n: int) -> None:
        for name, shape in (("centroids", (n, 2)), ("targets", (n, 2)), ("masses", (n,)), ("costs", (n,))):
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
            arr.flags.writeable = False

    @property
    def n(self) -> int:
        return len(self.cells)

    def flat_cells(self) -> tuple[FloatArray, IntArray, IntArray]:
        """`cells` end to end (flat_rings): what the log's JSON kernels read."""
        return flat_rings(self.cells)


def flat_rings(cells: Sequence[Sequence[npt.ArrayLike]]) -> tuple[FloatArray, IntArray, IntArray]:
    """Per-site rings end to end: the vertices of every ring in site then ring order (M, 2), each ring's
    length (R,) and each site's number of rings (N,)."""
    rings = [np.asarray(ring, dtype=np.float64)[:, :2] for cell in cells for ring in cell]
    verts = np.concatenate(rings) if rings else np.zeros((0, 2))
    return (verts, np.array([len(r) for r in rings], dtype=np.int64),
            np.array([len(c) for c in cells], dtype=np.int64))


class _LazyRings(Partition):
    """The Partition `partition` returns: its `cells` and `holes` (a view per ring, tuples per site) are
    made on first access, as most CVT updates read only the targets and H (at N = 1000 the views cost
    ~0.2 ms, 7% of a partition)."""

    def __init__(
        self, rings: Callable[[], tuple[tuple[tuple[FloatArray, ...], ...], tuple[tuple[FloatArray, ...], ...]]],
        n: int, centroids: FloatArray, targets: FloatArray, masses: FloatArray, costs: FloatArray, H: float,
        flat: Callable[[], tuple[FloatArray, IntArray, IntArray]],
    ) -> None:
        for name, value in (("_rings", rings), ("_n", n), ("centroids", centroids), ("targets", targets),
                            ("masses", masses), ("costs", costs), ("H", H), ("_flat", flat)):
            object.__setattr__(self, name, value)
        self._freeze_arrays(n)

    def flat_cells(self) -> tuple[FloatArray, IntArray, IntArray]:
        # From the cells' vertex buffer, without the views (the log reads every partition, twice, this way)
        made = self.__dict__.get("_made_flat")
        if made is None:
            made = self._flat()  # type: ignore[attr-defined]
            object.__setattr__(self, "_made_flat", made)
        return made  # type: ignore[no-any-return]

    def _made(self) -> tuple[tuple[tuple[FloatArray, ...], ...], tuple[tuple[FloatArray, ...], ...]]:
        made = self.__dict__.get("_made_rings")
        if made is None:
            made = self._rings()  # type: ignore[attr-defined]
            object.__setattr__(self, "_made_rings", made)
        return made

    @property  # type: ignore[misc]
    def cells(self) -> tuple[tuple[FloatArray, ...], ...]:  # type: ignore[override]
        return self._made()[0]

    @property  # type: ignore[misc]
    def holes(self) -> tuple[tuple[FloatArray, ...], ...]:  # type: ignore[override]
        return self._made()[1]

    @property
    def n(self) -> int:
        return self._n  # type: ignore[attr-defined,no-any-return]

    def __reduce__(self) -> tuple[Any, ...]:  # pickled and copied as a plain Partition (no closure)
        return Partition, (self.cells, self.centroids, self.targets, self.masses, self.costs, self.H, self.holes)


# --- compiled kernels ---------------------------------------------------------------------------------------
# The hot loops (cell assembly and clipping, polygon moments, the tabulated Gaussian pass) also exist as
# numba kernels (rsv_engine._jit: its flags and cache; the group "partition"), compiled on first use and
# cached on disk. The numpy code stays the reference (tests compare both; `_USE_COMPILED = False` selects
# it) and runs where numba is missing. Compiling blocks the first call rather than falling back to numpy
# meanwhile: a run's numbers must not depend on when a compiler thread finished.
_USE_COMPILED = True
_kernel_lock = threading.Lock()
_kernels: dict[str, Any] = {}


def _dispatcher(fn: Any) -> Any:
    """The numba dispatcher of kernel `fn` (made once, not compiled yet), or False without numba."""
    name_of = getattr(fn, "py_func", fn).__name__
    k = _kernels.get(name_of)
    if k is None:
        with _kernel_lock:
            k = _kernels.get(name_of)
            if k is None:
                if not _jit.available():  # pragma: no cover - a dependency; without it: the numpy code
                    k = False
                else:
                    dispatcher = _jit.numba.core.registry.CPUDispatcher
                    for name in _KERNEL_HELPERS:
                        if not isinstance(globals()[name], dispatcher):
                            globals()[name] = _jit.njit(inline="always")(globals()[name])
                    for name in _KERNEL_CALLEES:
                        if not isinstance(globals()[name], dispatcher):
                            globals()[name] = _jit.njit(globals()[name])
                    g = globals()[name_of]
                    k = g if isinstance(g, dispatcher) else _jit.njit(
                        fastmath=_KERNEL_FASTMATH.get(name_of, False))(getattr(fn, "py_func", fn))
                _kernels[name_of] = k
    return k


def _compiled(fn: Any) -> Any:
    """The numba-compiled `fn` (compiled at its first call), or None (numpy reference selected / no numba)."""
    if not _USE_COMPILED:
        return None
    k = _dispatcher(fn)
    if k and not k.signatures:
        with _kernel_lock:
            if not k.signatures:
                name_of = getattr(fn, "py_func", fn).__name__
                try:  # compile now, on a tiny input of the real argument types
                    k(*_KERNEL_EXAMPLES[name_of]())
                except Exception as exc:  # pragma: no cover - a numba that cannot compile it
                    warnings.warn(f"coverage: {name_of} not compiled, numpy runs instead ({exc})",
                                  RuntimeWarning, stacklevel=2)
                    k = _kernels[name_of] = False
    return k or None


# --- region ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Region:
    geom: shapely.Geometry
    convex: bool
    edge_start: FloatArray  # (E, 2) CCW exterior edges, only meaningful when convex
    edge_dir: FloatArray  # (E, 2)
    edges: tuple[tuple[float, float, float, float], ...]  # (qx, qy, ex, ey) of each edge, as Python floats
    bounds: FloatArray  # (4,) xmin, ymin, xmax, ymax
    area: float
    edge_lo: FloatArray  # (B, 2) lower corner of the bounding box of each boundary edge (all rings)
    edge_hi: FloatArray  # (B, 2) upper corner
    edge_array: FloatArray  # (E, 4) `edges` as an array, for the compiled clipping
    exterior_edges: FloatArray  # (E, 4) (qx, qy, ex, ey) of a convex exterior ring around holes, else (0, 4)
    hole_lo: FloatArray  # (H, 2) lower corner of the bounding box of each hole edge
    hole_hi: FloatArray  # (H, 2) upper corner
    bounds_key: tuple[float, float, float, float]
    size: float  # diagonal of the bounding box
    shrunk: dict[float, shapely.Geometry] = field(default_factory=dict)  # by clearance, see `_shrunk`


_BY_OBJECT: dict[int, tuple[shapely.Geometry, _Region]] = {}  # the last regions seen, held (ids stay valid)


def _region(region: shapely.Geometry) -> _Region:
    hit = _BY_OBJECT.get(id(region))
    if hit is not None and hit[0] is region:
        return hit[1]
    if not isinstance(region, shapely.Polygon | shapely.MultiPolygon):
        raise ValueError("region: expected a non-empty shapely Polygon")
    reg = _region_from_wkb(region.wkb)
    if len(_BY_OBJECT) >= 8:
        _BY_OBJECT.clear()
    _BY_OBJECT[id(region)] = (region, reg)
    return reg


@functools.lru_cache(maxsize=64)
def _region_from_wkb(wkb: bytes) -> _Region:
    """Region analysis, cached: the simulation passes the same region at every CVT update."""
    region = shapely.from_wkb(wkb)
    if region.is_empty or not region.area > 0:
        raise ValueError("region: expected a non-empty shapely Polygon")
    bounds = np.asarray(region.bounds, dtype=np.float64)
    convex = ext_convex = False
    ring = np.zeros((0, 2))
    if isinstance(region, shapely.Polygon):
        ring = shapely.get_coordinates(shapely.orient_polygons(region, exterior_cw=False).exterior)[:-1]
        d = np.roll(ring, -1, axis=0) - ring
        turn = d[:, 0] * np.roll(d[:, 1], -1) - d[:, 1] * np.roll(d[:, 0], -1)
        scale2 = float((bounds[2] - bounds[0]) ** 2 + (bounds[3] - bounds[1]) ** 2)
        ext_convex = bool(np.all(turn >= -1e-12 * scale2))
        convex = ext_convex and not region.interiors
    exterior_edges = np.zeros((0, 4))
    if ext_convex and not convex:
        exterior_edges = np.concatenate([ring, np.roll(ring, -1, axis=0) - ring], axis=1)
    hole_lo, hole_hi = np.zeros((0, 2)), np.zeros((0, 2))
    if isinstance(region, shapely.Polygon) and region.interiors:
        hc, hidx = shapely.get_coordinates(list(region.interiors), return_index=True)
        hsame = hidx[1:] == hidx[:-1]
        h0, h1 = hc[:-1][hsame], hc[1:][hsame]
        hole_lo, hole_hi = np.minimum(h0, h1), np.maximum(h0, h1)
    if not convex:
        ring = np.zeros((0, 2))
    d = np.roll(ring, -1, axis=0) - ring
    edges = tuple((float(q[0]), float(q[1]), float(e[0]), float(e[1])) for q, e in zip(ring, d, strict=True))
    coords, idx = shapely.get_coordinates(shapely.get_rings(shapely.get_parts(region)), return_index=True)
    same = idx[1:] == idx[:-1]
    e0, e1 = coords[:-1][same], coords[1:][same]
    lo, hi = np.minimum(e0, e1), np.maximum(e0, e1)
    shapely.prepare(region)
    edge_array = np.array(edges, dtype=np.float64).reshape(-1, 4) if convex else np.zeros((0, 4))
    bounds_key = (float(bounds[0]), float(bounds[1]), float(bounds[2]), float(bounds[3]))
    return _Region(
        region, convex, ring, d, edges, bounds, float(region.area), lo, hi, edge_array,
        exterior_edges, hole_lo, hole_hi, bounds_key, float(np.hypot(bounds[2] - bounds[0], bounds[3] - bounds[1])),
    )


def _shrunk(reg: _Region, clearance_m: float) -> shapely.Geometry:
    """The water at least clearance_m from land (the region itself for 0; may be empty), cached."""
    if clearance_m == 0.0:
        return reg.geom
    shrunk = reg.shrunk.get(clearance_m)
    if shrunk is None:
        # GEOS draws the arcs of a buffer (around the convex corners of land: hole corners, reflex corners of
        # the coast) as chords between points on the circle; a chord comes within r cos(pi / (4 q)) of the
        # corner. Buffering by clearance / cos(pi / (4 q)) keeps every point of the result >= clearance.
        dist = clearance_m / math.cos(math.pi / (4 * _SHRINK_QUAD_SEGS))
        shrunk = shapely.buffer(reg.geom, -dist, quad_segs=_SHRINK_QUAD_SEGS)
        shapely.prepare(shrunk)
        if len(reg.shrunk) >= 8:
            reg.shrunk.clear()
        reg.shrunk[clearance_m] = shrunk
    return shrunk


def _inside_convex(reg: _Region, xy: FloatArray) -> BoolArray:
    """Vertices (M, 2) in the closed convex region; shape (M,)."""
    if reg.edge_start.shape[0] <= _NUMPY_INSIDE_MAX_EDGES:
        rel_x = xy[:, 0:1] - reg.edge_start[:, 0]
        rel_y = xy[:, 1:2] - reg.edge_start[:, 1]
        return np.all(reg.edge_dir[:, 0] * rel_y - reg.edge_dir[:, 1] * rel_x >= 0.0, axis=1)
    return shapely.intersects_xy(reg.geom, xy[:, 0], xy[:, 1])


def nearest_inside(points: npt.ArrayLike, region: shapely.Geometry) -> FloatArray:
    """Each point (N, 2) if the region covers it, else the nearest point of the region; shape (N, 2)."""
    pts = np.array(points, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        return pts
    outside = np.flatnonzero(~shapely.intersects_xy(region, pts[:, 0], pts[:, 1]))
    if outside.size:
        lines = shapely.shortest_line(region, shapely.points(pts[outside]))
        pts[outside] = shapely.get_coordinates(lines)[0::2]
    return pts


# --- Voronoi geometry --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Cells:
    """Clipped cells of the distinct sites as rings of vertices (ring-contiguous, CCW outside, CW holes)."""

    verts: FloatArray  # (M, 2)
    ring_start: IntArray  # (R,)
    ring_len: IntArray  # (R,) >= 3
    ring_site: IntArray  # (R,) index of the distinct site
    ring_exterior: BoolArray  # (R,)
    geoms: npt.NDArray[np.object_] | None  # (n,) geometry of the GEOS-clipped cells, else None (convex)
    partner: IntArray | None = None  # (M,) the vertex starting the same edge reversed in the neighbour's cell
    runs: bool = False  # the rings are the runs of one site each that make up `verts`, end to end (convex clip)


def _delaunay(pts: FloatArray) -> Delaunay:
    try:
        return Delaunay(pts)
    except QhullError:
        # Guards rule out flat input; a precision failure is left, which joggling resolves.
        return Delaunay(pts, qhull_options="QJ Qbb Qc")


# Shewchuk's stage-A error bounds of orient2d and incircle (eps = 2^-53): a determinant larger in magnitude
# than the bound times the permanent has the sign of the exact one.
_EPS = 2.0**-53
_CCW_ERR = (3.0 + 16.0 * _EPS) * _EPS
_ICC_ERR = (10.0 + 96.0 * _EPS) * _EPS


def _incircle(pts: FloatArray, px: float, py: float, a: int, b: int, d: int) -> tuple[float, float]:
    """Shewchuk's in-circle determinant of (p, a, b) and d with its error bound: d is certainly inside the
    circle through p, a, b (CCW) if det > err, certainly outside if det < -err."""
    adx, ady = px - pts[d, 0], py - pts[d, 1]
    bdx, bdy = pts[a, 0] - pts[d, 0], pts[a, 1] - pts[d, 1]
    cdx, cdy = pts[b, 0] - pts[d, 0], pts[b, 1] - pts[d, 1]
    bdxcdy, cdxbdy = bdx * cdy, cdx * bdy
    cdxady, adxcdy = cdx * ady, adx * cdy
    adxbdy, bdxady = adx * bdy, bdx * ady
    alift = adx * adx + ady * ady
    blift = bdx * bdx + bdy * bdy
    clift = cdx * cdx + cdy * cdy
    det = alift * (bdxcdy - cdxbdy) + blift * (cdxady - adxcdy) + clift * (adxbdy - bdxady)
    perm = ((abs(bdxcdy) + abs(cdxbdy)) * alift + (abs(cdxady) + abs(adxcdy)) * blift
            + (abs(adxbdy) + abs(bdxady)) * clift)
    return det, _ICC_ERR * perm


def _flip(tri: IntArray, nbr: IntArray, t: int, u: int, k: int, j: int, p: int, a: int, b: int, d: int) -> None:
    """Flip side a-b (opposite p = corner k of t; d = corner j of its neighbour u) to p-d: t = (p, a, d),
    u = (p, d, b), with the neighbours' links."""
    ta, tb = nbr[t, (k + 1) % 3], nbr[t, (k + 2) % 3]
    ub, ua = nbr[u, (j + 1) % 3], nbr[u, (j + 2) % 3]
    tri[t, 0], tri[t, 1], tri[t, 2] = p, a, d
    nbr[t, 0], nbr[t, 1], nbr[t, 2] = ub, u, tb
    tri[u, 0], tri[u, 1], tri[u, 2] = p, d, b
    nbr[u, 0], nbr[u, 1], nbr[u, 2] = ua, ta, t
    if ub >= 0:
        for q in range(3):
            if nbr[ub, q] == u:
                nbr[ub, q] = t
    if ta >= 0:
        for q in range(3):
            if nbr[ta, q] == t:
                nbr[ta, q] = u


# Plain functions the kernels call: compiled (inlined) with the first kernel (_compiled).
_KERNEL_HELPERS = ("_incircle", "_flip", "_chebyshev", "_tile_values", "_add_edge", "_add_ring_moments")
# Kernels that `_cells_py` calls, also called one by one (a large fleet: the per-site part on several threads).
_KERNEL_CALLEES = ("_cells_prep_py", "_cells_sites_py", "_cells_join_py")
# From this many sites the per-site and per-edge passes are split between `_jit.parallel_threads()` threads.
PARALLEL_MIN_SITES = 256
# Kernels compiled with fast-math flags (FMA contraction, reassociation: the tile sums run in SIMD lanes).
_KERNEL_FASTMATH = {"_table_edges_py": {"contract", "reassoc"}, "_table_pass_py": {"contract", "reassoc"}}


def _delaunay_py(
    pts: FloatArray, prev_simp: IntArray, prev_nbr: IntArray
) -> tuple[IntArray, IntArray, FloatArray, FloatArray, bool]:  # pragma: no cover - runs compiled
    """Delaunay triangulation of pts (n + 4, 2) whose last four points are the guard square (CCW, around
    all others): simplices (T, 3) CCW, T = 2 n + 2, neighbours (T, 3) as scipy's (neighbours[t, k] across
    the side opposite corner k, -1 on the hull), then as `_sides` and `_circumcentre_values` compute them,
    the squared sides (T, 3) and the circumcentres (T, 2). Incremental insertion in a row-snake order with
    Lawson flips, every orientation and in-circle sign decided by Shewchuk's filter; where one is not
    certain (duplicates, points on an edge, co-circular points) or a triangle is too flat for its
    circumcentre, it gives up and returns empty arrays: Qhull then runs. Where it succeeds, no decision
    depended on rounding: the triangulation is the Delaunay one (unique, as no four points it compared are
    co-circular). `prev_simp`, `prev_nbr`: a triangulation of as many points to repair by flips instead of
    building anew (`_LAST_TRIANGULATION`), or (0, 3) arrays; the last value returned says if it was used."""
    n = pts.shape[0] - 4
    cap = 2 * n + 2
    fail = (np.empty((0, 3), np.intp), np.empty((0, 3), np.intp), np.empty((0, 3)), np.empty((0, 2)), False)
    repaired = False
    nt = cap
    if prev_simp.shape[0] == cap and prev_nbr.shape[0] == cap:
        # Start from the previous triangulation of as many points (the sites have moved a little): if all
        # its triangles are still certainly CCW, Lawson flips of every edge not locally Delaunay end at
        # the same Delaunay triangulation the insertion would build.
        tri = prev_simp.copy()
        nbr = prev_nbr.copy()
        repaired = True
        for t in range(cap):
            a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
            detl = (pts[a, 0] - pts[c, 0]) * (pts[b, 1] - pts[c, 1])
            detr = (pts[a, 1] - pts[c, 1]) * (pts[b, 0] - pts[c, 0])
            if detl - detr <= _CCW_ERR * (abs(detl) + abs(detr)):
                repaired = False
                break
        if repaired:
            stack = np.empty(6 * cap + 16, np.intp)  # sides as 3 t + k (the side opposite corner k of t)
            sp = 0
            for t in range(cap):
                for k in range(3):
                    if nbr[t, k] > t:
                        stack[sp] = 3 * t + k
                        sp += 1
            flips = 0
            while sp > 0:
                sp -= 1
                t, k = stack[sp] // 3, stack[sp] % 3
                u = nbr[t, k]
                if u < 0:
                    continue
                j = 0 if nbr[u, 0] == t else (1 if nbr[u, 1] == t else 2)
                p, a, b, d = tri[t, k], tri[t, (k + 1) % 3], tri[t, (k + 2) % 3], tri[u, j]
                det, err = _incircle(pts, pts[p, 0], pts[p, 1], a, b, d)
                if det < -err:
                    continue  # locally Delaunay
                flips += 1
                if det <= err or sp + 4 > stack.size or flips > 4 * cap:
                    repaired = False
                    break
                # Flip a-b to p-d: t = (p, a, d), u = (p, d, b) (the quad is convex: d is in p's circle).
                _flip(tri, nbr, t, u, k, j, p, a, b, d)
                stack[sp], stack[sp + 1], stack[sp + 2], stack[sp + 3] = 3 * t, 3 * t + 2, 3 * u, 3 * u + 1
                sp += 4
    if not repaired:
        tri = np.empty((cap, 3), np.intp)
        nbr = np.full((cap, 3), -1, np.intp)
        g = n
        tri[0, 0], tri[0, 1], tri[0, 2] = g, g + 1, g + 2
        tri[1, 0], tri[1, 1], tri[1, 2] = g, g + 2, g + 3
        nbr[0, 1] = 1
        nbr[1, 2] = 0
        nt = 2
        # Insertion order: rows of a k x k grid over the sites' box, alternate rows reversed (short walks).
        order = np.arange(n)
        if n > 8:
            xmin, ymin = pts[0, 0], pts[0, 1]
            xmax, ymax = xmin, ymin
            for i in range(n):
                xmin, xmax = min(xmin, pts[i, 0]), max(xmax, pts[i, 0])
                ymin, ymax = min(ymin, pts[i, 1]), max(ymax, pts[i, 1])
            k = max(1, int(math.sqrt(0.5 * n)))
            hx = max(xmax - xmin, 1e-300) / k
            hy = max(ymax - ymin, 1e-300) / k
            key = np.empty(n, np.int64)
            for i in range(n):
                row = min(int((pts[i, 1] - ymin) / hy), k - 1)
                col = min(int((pts[i, 0] - xmin) / hx), k - 1)
                key[i] = row * k + (col if row % 2 == 0 else k - 1 - col)
            order = np.argsort(key, kind="mergesort")
        stack = np.empty(8 * cap + 16, np.intp)
        last = 0
        for oi in range(n):
            p = order[oi]
            px, py = pts[p, 0], pts[p, 1]
            t = last
            steps = 0
            while True:  # visibility walk (it terminates on a Delaunay triangulation)
                steps += 1
                if steps > 4 * cap + 16 or t < 0:
                    return fail
                moved = False
                unsure = False
                for kk in range(3):
                    k = (kk + steps) % 3
                    a, b = tri[t, (k + 1) % 3], tri[t, (k + 2) % 3]
                    detl = (pts[a, 0] - px) * (pts[b, 1] - py)
                    detr = (pts[a, 1] - py) * (pts[b, 0] - px)
                    det = detl - detr  # > 0: p left of a -> b, the inner side
                    err = _CCW_ERR * (abs(detl) + abs(detr))
                    if det < -err:
                        t = nbr[t, k]
                        moved = True
                        break
                    if det <= err:
                        unsure = True
                if not moved:
                    if unsure:
                        return fail
                    break
            # Split t = (a, b, c) into (a, b, p), (b, c, p), (c, a, p).
            a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
            na, nb, nc = nbr[t, 0], nbr[t, 1], nbr[t, 2]
            t1, t2 = nt, nt + 1
            nt += 2
            tri[t, 0], tri[t, 1], tri[t, 2] = a, b, p
            nbr[t, 0], nbr[t, 1], nbr[t, 2] = t1, t2, nc
            tri[t1, 0], tri[t1, 1], tri[t1, 2] = b, c, p
            nbr[t1, 0], nbr[t1, 1], nbr[t1, 2] = t2, t, na
            tri[t2, 0], tri[t2, 1], tri[t2, 2] = c, a, p
            nbr[t2, 0], nbr[t2, 1], nbr[t2, 2] = t, t1, nb
            for q, new in ((na, t1), (nb, t2)):
                if q >= 0:
                    for j in range(3):
                        if nbr[q, j] == t:
                            nbr[q, j] = new
            stack[0], stack[1], stack[2] = t, t1, t2
            sp = 3
            while sp > 0:  # Lawson flips of the sides opposite p
                sp -= 1
                t = stack[sp]
                last = t
                k = 0 if tri[t, 0] == p else (1 if tri[t, 1] == p else 2)
                u = nbr[t, k]
                if u < 0:
                    continue
                j = 0 if nbr[u, 0] == t else (1 if nbr[u, 1] == t else 2)
                a, b, d = tri[t, (k + 1) % 3], tri[t, (k + 2) % 3], tri[u, j]
                det, err = _incircle(pts, px, py, a, b, d)
                if det < -err:
                    continue  # d outside the circle through p, a, b: the side is Delaunay
                if det <= err or sp + 2 > stack.size:
                    return fail
                # Flip a-b to p-d: t = (p, a, d), u = (p, d, b).
                _flip(tri, nbr, t, u, k, j, p, a, b, d)
                stack[sp], stack[sp + 1] = t, u
                sp += 2
    side2 = np.empty((nt, 3))
    cc = np.empty((nt, 2))
    sx = np.empty(3)
    sy = np.empty(3)
    for t in range(nt):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        detl = (pts[a, 0] - pts[c, 0]) * (pts[b, 1] - pts[c, 1])
        detr = (pts[a, 1] - pts[c, 1]) * (pts[b, 0] - pts[c, 0])
        if detl - detr <= _CCW_ERR * (abs(detl) + abs(detr)):
            return fail  # not certainly CCW
        o = 0
        for k in range(3):  # side opposite corner k: corners[k + 2] - corners[k + 1]
            sx[k] = pts[tri[t, (k + 2) % 3], 0] - pts[tri[t, (k + 1) % 3], 0]
            sy[k] = pts[tri[t, (k + 2) % 3], 1] - pts[tri[t, (k + 1) % 3], 1]
            side2[t, k] = sx[k] * sx[k] + sy[k] * sy[k]
            if side2[t, k] > side2[t, o]:
                o = k
        ib, ic = (o + 2) % 3, (o + 1) % 3
        bx, by, cx, cy = sx[ib], sy[ib], -sx[ic], -sy[ic]
        bb, cq = side2[t, ib], side2[t, ic]
        det = 2.0 * (bx * cy - by * cx)
        if not abs(det) > 1e-14 * math.sqrt(bb * cq):
            return fail  # flat: Qhull's lifted plane gives its circumcentre
        inv = 1.0 / det
        p0 = tri[t, o]
        cc[t, 0] = pts[p0, 0] + (cy * bb - by * cq) * inv
        cc[t, 1] = pts[p0, 1] + (bx * cq - cx * bb) * inv
    return tri, nbr, side2, cc, repaired


_NO_COPLANAR = np.zeros((0, 3), np.intp)
# The last compiled triangulation by number of points, where the next one starts (the CVT runs at 10 Hz on
# sites that move little in between: flips repair it in a fraction of the insertion's time). The result
# does not depend on it: both routes end at the one Delaunay triangulation (else Qhull runs).
_NO_TRIANGULATION = (np.zeros((0, 3), np.intp), np.zeros((0, 3), np.intp))
_LAST_TRIANGULATION: dict[int, tuple[IntArray, IntArray]] = {}


@dataclass(frozen=True)
class _CompiledDelaunay:
    """The attributes of scipy's Delaunay that the partition reads, from `_delaunay_py`."""

    points: FloatArray
    simplices: IntArray
    neighbors: IntArray
    coplanar: IntArray  # (0, 3): every point is a vertex


@dataclass(frozen=True)
class _Triangulation:
    """Guarded Delaunay triangulation of the distinct sites (the first n points) and four guards."""

    tri: Delaunay | _CompiledDelaunay
    corners: FloatArray | None  # (T, 3, 2) (None where `cc` is given)
    sides: FloatArray | None  # (T, 3, 2) side opposite each corner, corners[k + 2] - corners[k + 1]
    side2: FloatArray  # (T, 3) squared side lengths
    cc: FloatArray | None = None  # (T, 2) circumcentres, where computed already


def _triangulate(sites: FloatArray, centre: FloatArray, half_diag: float) -> _Triangulation:
    guards = centre + GUARD_DISTANCE * half_diag * np.array(
        [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
    )
    pts = np.vstack([sites, guards])
    kernel = _compiled(_delaunay_py)
    if kernel is not None:
        prev = _LAST_TRIANGULATION.get(pts.shape[0], _NO_TRIANGULATION)
        simp, nbr, side2, cc, _ = kernel(pts, *prev)
        if simp.shape[0]:
            if len(_LAST_TRIANGULATION) >= 16:
                _LAST_TRIANGULATION.clear()
            _LAST_TRIANGULATION[pts.shape[0]] = (simp, nbr)
            return _Triangulation(_CompiledDelaunay(pts, simp, nbr, _NO_COPLANAR), None, None, side2, cc)
    return _sides(_delaunay(pts))


def _sides(tri: Delaunay | _CompiledDelaunay) -> _Triangulation:
    corners = tri.points[tri.simplices]
    sides = corners[:, _PREV] - corners[:, _NEXT]
    return _Triangulation(tri, corners, sides, np.einsum("tkd,tkd->tk", sides, sides))


def _distinct_sites(
    pts: FloatArray, tol: float, centre: FloatArray, half_diag: float
) -> tuple[IntArray, IntArray, _Triangulation]:
    """Representatives of sites within `tol` of each other, the representative of every site, and the
    guarded triangulation of the representatives."""
    n_all = pts.shape[0]
    group = np.arange(n_all)  # representative (an index into pts) of each site
    reps = group
    for _ in range(8):
        tr = _triangulate(pts[reps], centre, half_diag)
        n = reps.size
        # Duplicates (and near-duplicates below Qhull's precision) are left out as "coplanar" points.
        cop = tr.tri.coplanar
        if cop.shape[0] == 0 and tr.side2.min() > tol * tol:
            return reps, group, tr
        close = tr.side2 <= tol * tol
        simp = tr.tri.simplices
        i, j = simp[:, _NEXT][close], simp[:, _PREV][close]
        real = (i < n) & (j < n)
        cop = cop[(cop[:, 0] < n) & (cop[:, 2] < n)]
        a = np.concatenate([i[real], cop[:, 0]])
        b = np.concatenate([j[real], cop[:, 2]])
        if a.size == 0:
            return reps, group, tr
        graph = coo_matrix((np.ones(a.size), (a, b)), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        first = np.full(label.max() + 1, n)
        np.minimum.at(first, label, np.arange(n))
        local = np.empty(n_all, dtype=np.intp)
        local[reps] = np.arange(n)
        group = reps[first[label[local[group]]]]
        reps = np.unique(group)
    raise RuntimeError("partition: could not separate coincident sites")  # pragma: no cover


def _circumcentre_values(tr: _Triangulation) -> tuple[FloatArray, BoolArray]:
    """Circumcentres (T, 2) of the triangles and where they are well defined (T,) (elsewhere: garbage)."""
    # Origin at the corner opposite the longest side: for a needle (two nearly coincident sites and a far
    # one) the two side vectors are then short x long, and their cross product keeps full precision.
    assert tr.corners is not None and tr.sides is not None
    o = np.argmax(tr.side2, axis=1)
    rows = np.arange(o.size)
    p0 = tr.corners[rows, o]
    ib, ic = _PREV[o], _NEXT[o]
    b = tr.sides[rows, ib]  # corners[o + 1] - corners[o]
    c = -tr.sides[rows, ic]  # corners[o + 2] - corners[o]
    bb, cc = tr.side2[rows, ib], tr.side2[rows, ic]
    bx, by, cx, cy = b[:, 0], b[:, 1], c[:, 0], c[:, 1]
    det = 2.0 * (bx * cy - by * cx)
    ok = np.abs(det) > 1e-14 * np.sqrt(bb * cc)
    inv = 1.0 / np.where(ok, det, 1.0)
    out = np.empty_like(p0)
    out[:, 0] = p0[:, 0] + (cy * bb - by * cc) * inv
    out[:, 1] = p0[:, 1] + (bx * cc - cx * bb) * inv
    return out, ok


def _circumcentres(tr: _Triangulation) -> FloatArray:
    """Circumcentres of the triangles, shape (T, 2); degenerate triangles use Qhull's lifted plane."""
    if tr.cc is not None:
        return tr.cc
    out, ok = _circumcentre_values(tr)
    if not np.all(ok):
        assert isinstance(tr.tri, Delaunay)  # a compiled triangulation comes with its cc
        eq = tr.tri.equations[~ok]
        out[~ok] = -eq[:, :2] / (2.0 * eq[:, 2:3] * tr.tri.paraboloid_scale)
    return out


def _ring_layout(vsite: IntArray, n: int) -> tuple[IntArray, IntArray, IntArray]:
    """Counts (n,), starts (n,) and cyclic predecessor (M,) of vertices grouped contiguously by site."""
    counts = np.bincount(vsite, minlength=n)
    start = np.cumsum(counts) - counts
    prev = np.arange(vsite.size) - 1
    has = counts > 0
    prev[start[has]] = (start + counts - 1)[has]
    return counts, start, prev


def _drop_repeated(verts: FloatArray, vsite: IntArray, n: int, tol: float) -> tuple[FloatArray, IntArray]:
    """Merge consecutive vertices closer than tol and drop cells left with fewer than 3 vertices."""
    _, _, prev = _ring_layout(vsite, n)
    d = verts - verts[prev]
    keep = np.einsum("ij,ij->i", d, d) > tol * tol
    counts = np.bincount(vsite[keep], minlength=n)
    keep &= (counts >= 3)[vsite]
    return verts[keep], vsite[keep]


def _clip_convex(verts: FloatArray, vsite: IntArray, reg: _Region) -> tuple[FloatArray, IntArray]:
    """Sutherland-Hodgman clipping of convex CCW cells (flat, grouped by site) by the convex region."""
    x, y = verts[:, 0], verts[:, 1]
    for qx, qy, ex, ey in reg.edges:
        out = ex * (y - qy) - ey * (x - qx)  # signed distance, < 0 outside
        gone = out < 0.0
        if not gone.any():
            continue
        m = x.size
        last = np.flatnonzero(np.append(vsite[1:] != vsite[:-1], True))
        nxt = np.arange(1, m + 1)
        nxt[last] = np.append(0, last[:-1] + 1)
        cross = gone != gone[nxt]
        t = out / np.where(cross, out - out[nxt], 1.0)
        # Each vertex emits itself if inside, then the crossing point of its outgoing edge if any.
        emit = np.empty(2 * m, dtype=bool)
        emit[0::2], emit[1::2] = ~gone, cross
        both = np.empty(2 * m)
        both[0::2], both[1::2] = x, x + t * (x[nxt] - x)
        x_new = both[emit]
        both[0::2], both[1::2] = y, y + t * (y[nxt] - y)
        x, y = x_new, both[emit]
        vsite = np.repeat(vsite, 2)[emit]
    return np.stack([x, y], axis=1), vsite


def _shoelace(verts: FloatArray, vsite: IntArray, n: int) -> FloatArray:
    _, _, prev = _ring_layout(vsite, n)
    a, b = verts[prev], verts
    return np.bincount(vsite, a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1], n) / 2.0


def _touching_boundary(
    verts: FloatArray, vsite: IntArray, n: int, edge_lo: FloatArray, edge_hi: FloatArray
) -> BoolArray:
    """Cells (n,) whose bounding box meets the bounding box (edge_lo, edge_hi: (B, 2)) of a boundary edge
    of the region (conservative: the others lie wholly inside or wholly outside)."""
    if vsite.size == 0:
        return np.zeros(n, dtype=bool)
    counts, start, _ = _ring_layout(vsite, n)
    has = counts > 0
    st = start[has]
    lo = np.full((n, 2), np.inf)
    hi = np.full((n, 2), -np.inf)
    lo[has] = np.minimum.reduceat(verts, st, axis=0)
    hi[has] = np.maximum.reduceat(verts, st, axis=0)
    out = np.zeros(n, dtype=bool)
    for k in range(0, edge_lo.shape[0], 256):  # bounded (n, 256) temporaries for detailed regions
        a, b = edge_lo[k : k + 256], edge_hi[k : k + 256]
        meet = (lo[:, None, 0] <= b[:, 0]) & (hi[:, None, 0] >= a[:, 0])
        meet &= (lo[:, None, 1] <= b[:, 1]) & (hi[:, None, 1] >= a[:, 1])
        out |= meet.any(axis=1)
    return out & has


def _clip_with_geos(
    verts: FloatArray, vsite: IntArray, n: int, region: shapely.Geometry, grid_size: float | None
) -> tuple[FloatArray, IntArray, IntArray, BoolArray, npt.NDArray[np.object_]]:
    """Clip cells (flat vertices grouped by site) to the region with GEOS.

    Returns ring vertices (ring-contiguous, not closed), ring lengths, ring sites, exterior flags, and the
    clipped geometry of each site ((n,) objects, None where not clipped)."""
    sites_sel, local = np.unique(vsite, return_inverse=True)
    geoms = np.full(n, None, dtype=object)
    if sites_sel.size == 0:
        return np.zeros((0, 2)), np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0, bool), geoms
    polys = shapely.polygons(shapely.linearrings(verts, indices=local))
    clipped = shapely.intersection(polys, region, grid_size=grid_size)
    parts, idx = shapely.get_parts(clipped, return_index=True)
    while parts.size and np.any(shapely.get_type_id(parts) > 3):  # collections inside collections
        parts, idx2 = shapely.get_parts(parts, return_index=True)
        idx = idx[idx2]
    keep = (shapely.get_type_id(parts) == 3) & (shapely.area(parts) > 0.0)
    parts = shapely.orient_polygons(parts[keep], exterior_cw=False)
    part_site = sites_sel[idx[keep]]
    rings, ring_part = shapely.get_rings(parts, return_index=True)
    coords, coord_ring = shapely.get_coordinates(rings, return_index=True)
    n_rings = rings.shape[0]
    counts = np.bincount(coord_ring, minlength=n_rings)
    not_closing = np.ones(coords.shape[0], dtype=bool)
    not_closing[np.cumsum(counts) - 1] = False  # GEOS rings repeat their first vertex at the end
    ring_len = counts - 1
    good = ring_len >= 3
    not_closing &= np.repeat(good, counts)
    exterior = np.ones(n_rings, dtype=bool)
    exterior[1:] = ring_part[1:] != ring_part[:-1]
    geoms[sites_sel] = clipped
    return coords[not_closing], ring_len[good], part_site[ring_part][good], exterior[good], geoms


def _raw_cells(sites: FloatArray, tr: _Triangulation, vertex_tol: float) -> tuple[FloatArray, IntArray]:
    """Unclipped Voronoi cells of the real sites from the guarded triangulation: vertices (M, 2) CCW,
    grouped by site (M,). Every real site is strictly inside its convex cell, so ordering the
    circumcentres of its triangles by their angle about the site gives the polygon."""
    n = sites.shape[0]
    cc = _circumcentres(tr)
    s = tr.tri.simplices.ravel()
    t = np.repeat(np.arange(cc.shape[0]), 3)
    real = s < n
    s, t = s[real], t[real]
    rel = cc[t] - sites[s]
    order = np.lexsort((np.arctan2(rel[:, 1], rel[:, 0]), s))
    return _drop_repeated(cc[t[order]], s[order], n, vertex_tol)


def _cells_convex(verts: FloatArray, vsite: IntArray, n: int, reg: _Region, vertex_tol: float) -> _Cells:
    """Clip to a convex region by half-planes: exact, and it cannot fail (GEOS overlay can, on edges that
    coincide up to an ulp); only cells with a vertex outside the region are touched."""
    outside = np.bincount(vsite, weights=~_inside_convex(reg, verts), minlength=n) > 0
    sub = outside[vsite]
    if np.any(sub):
        cv, cs = _clip_convex(verts[sub], vsite[sub], reg)
        verts, vsite = np.concatenate([verts[~sub], cv]), np.concatenate([vsite[~sub], cs])
        order = np.argsort(vsite, kind="stable")
        verts, vsite = _drop_repeated(verts[order], vsite[order], n, vertex_tol)
    counts = np.bincount(vsite, minlength=n)
    ring_site = np.flatnonzero(counts)
    ring_len = counts[ring_site]
    ring_start = np.cumsum(ring_len) - ring_len
    return _Cells(verts, ring_start, ring_len, ring_site, np.ones(ring_site.size, dtype=bool), None, runs=True)


def _cells_geos(verts: FloatArray, vsite: IntArray, n: int, reg: _Region, *, holes_only: bool = False) -> _Cells:
    """Clip to a non-convex region: GEOS clips the cells near its boundary, the others are inside or
    outside whole. The clipped areas must add up to the region's area; if not, GEOS is rerun in its
    snap-rounding mode, which is robust by construction (plain overlay can go wrong when a cell edge and a
    region edge coincide up to rounding). `holes_only`: the cells are already clipped to a convex exterior,
    so only the hole edges make a cell "near"."""
    lo, hi = (reg.hole_lo, reg.hole_hi) if holes_only else (reg.edge_lo, reg.edge_hi)
    near = _touching_boundary(verts, vsite, n, lo, hi)
    counts = np.bincount(vsite, minlength=n)
    far = np.flatnonzero(~near & (counts > 0))
    whole = np.zeros(n, dtype=bool)
    # A far cell is wholly in or out: test its vertex mean, inside the convex cell (a vertex may sit on the
    # coast, up to rounding, once the cell is clipped to a convex coast).
    cnt = np.maximum(counts[far], 1)
    mx = np.bincount(vsite, verts[:, 0], minlength=n)[far] / cnt
    my = np.bincount(vsite, verts[:, 1], minlength=n)[far] / cnt
    whole[far[shapely.intersects_xy(reg.geom, mx, my)]] = True
    sub, wsel = near[vsite], whole[vsite]
    try:
        cv, cl, cs, ce, geoms = _clip_with_geos(verts[sub], vsite[sub], n, reg.geom, None)
        clipped_area = shapely.area(geoms[near].astype(object))
        total = float(clipped_area.sum() + _shoelace(verts[wsel], vsite[wsel], n).sum())
        raw_area = _shoelace(verts[sub], vsite[sub], n)[near]
        robust = abs(total - reg.area) <= 1e-9 * reg.area and np.all(clipped_area <= raw_area * (1 + 1e-9))
    except shapely.errors.GEOSException:
        robust = False
    if not robust:
        grid = 1e-12 * float(np.max(np.abs(reg.bounds)))
        cv, cl, cs, ce, geoms = _clip_with_geos(verts[sub], vsite[sub], n, reg.geom, grid)
    wv, ws = verts[wsel], vsite[wsel]
    wcounts = np.bincount(ws, minlength=n)
    w_sites = np.flatnonzero(wcounts)
    ring_len = np.concatenate([wcounts[w_sites], cl])
    ring_site = np.concatenate([w_sites, cs])
    ring_exterior = np.concatenate([np.ones(w_sites.size, dtype=bool), ce])
    ring_start = np.cumsum(ring_len) - ring_len
    # Whole cells are convex and inside the region: their centroids never need their geometry.
    return _Cells(np.concatenate([wv, cv]), ring_start, ring_len, ring_site, ring_exterior, geoms)


def _cells_prep_py(
    sites: FloatArray, simplices: IntArray, edges: FloatArray
) -> tuple[IntArray, IntArray, int]:  # pragma: no cover - runs compiled
    """For `_cells_py`: each site's triangles (tris[deg[i]:deg[i + 1]]) and the room a cell's ring needs."""
    n = sites.shape[0]
    deg = np.zeros(n + 1, np.intp)
    for t in range(simplices.shape[0]):
        for k in range(3):
            if simplices[t, k] < n:
                deg[simplices[t, k] + 1] += 1
    for i in range(n):
        deg[i + 1] += deg[i]
    fill = deg[:-1].copy()
    tris = np.empty(deg[n], np.intp)
    for t in range(simplices.shape[0]):
        for k in range(3):
            v = simplices[t, k]
            if v < n:
                tris[fill[v]] = t
                fill[v] += 1
    n_edges = edges.shape[0]
    cap = 0
    for i in range(n):
        cap = max(cap, deg[i + 1] - deg[i])
    cap = 2 * (cap + n_edges + 2)
    return deg, tris, cap


def _cells_sites_py(
    lo: int, hi: int, sites: FloatArray, deg: IntArray, tris: IntArray, cc: FloatArray, edges: FloatArray,
    tol: float, slab_v: FloatArray, slab_t: IntArray, count: IntArray,
) -> None:  # pragma: no cover - runs compiled
    """For `_cells_py`: the ring of each site lo .. hi - 1 into slab_v[i, :count[i]] (its vertices), slab_t (the
    triangle of each, -1 if made by clipping or all -1 if the ring lost a vertex to the tolerance) and count
    (0: no cell). A site's ring depends on that site alone: sites split between threads (`_jit.chunked`)
    give the same rings."""
    n_edges = edges.shape[0]
    cap = slab_v.shape[1]
    poly = np.empty((cap, 2))
    work = np.empty((cap, 2))
    pid = np.empty(cap, np.intp)
    wid = np.empty(cap, np.intp)
    ang = np.empty(cap)
    idx = np.empty(cap, np.intp)
    dist = np.empty(cap)
    keep = np.empty(cap, np.bool_)
    tol2 = tol * tol
    for i in range(lo, hi):
        d = deg[i + 1] - deg[i]
        px, py = sites[i, 0], sites[i, 1]
        for k in range(d):  # circumcentres by angle about the site (insertion sort: d ~ 6)
            t = tris[deg[i] + k]
            # A pseudo-angle in (-2, 2], increasing with atan2(dy, dx) (the same order, far cheaper).
            dx, dy = cc[t, 0] - px, cc[t, 1] - py
            r = dx / (abs(dx) + abs(dy)) if dx != 0.0 or dy != 0.0 else 1.0
            a = r - 1.0 if dy < 0.0 or (dy == 0.0 and math.copysign(1.0, dy) < 0.0) else 1.0 - r
            j = k
            while j > 0 and ang[j - 1] > a:
                ang[j] = ang[j - 1]
                idx[j] = idx[j - 1]
                j -= 1
            ang[j] = a
            idx[j] = t
        lost = False
        for k in range(d):
            poly[k, 0] = cc[idx[k], 0]
            poly[k, 1] = cc[idx[k], 1]
            pid[k] = idx[k]
        n_p = d
        for k in range(n_p):  # `_drop_repeated`: a vertex within tol of its cyclic predecessor goes
            km = k - 1 if k > 0 else n_p - 1
            keep[k] = (poly[k, 0] - poly[km, 0]) ** 2 + (poly[k, 1] - poly[km, 1]) ** 2 > tol2
        j = 0
        for k in range(n_p):
            if keep[k]:
                poly[j, 0] = poly[k, 0]
                poly[j, 1] = poly[k, 1]
                pid[j] = pid[k]
                j += 1
        lost = lost or j < n_p
        n_p = j
        clipped = False
        if n_p >= 3:
            for e in range(n_edges):
                qx, qy, ex, ey = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
                gone = False
                for k in range(n_p):
                    dist[k] = ex * (poly[k, 1] - qy) - ey * (poly[k, 0] - qx)  # < 0 outside
                    if dist[k] < 0.0:
                        gone = True
                if not gone:
                    continue
                clipped = True
                n_w = 0
                if 2 * n_p > cap:  # a convex ring gains at most one vertex per half-plane
                    raise ValueError("partition: clipping overflow")
                for k in range(n_p):
                    k1 = k + 1 if k + 1 < n_p else 0
                    if dist[k] >= 0.0:
                        work[n_w, 0] = poly[k, 0]
                        work[n_w, 1] = poly[k, 1]
                        wid[n_w] = pid[k]
                        n_w += 1
                    if (dist[k] < 0.0) != (dist[k1] < 0.0):
                        tt = dist[k] / (dist[k] - dist[k1])
                        work[n_w, 0] = poly[k, 0] + tt * (poly[k1, 0] - poly[k, 0])
                        work[n_w, 1] = poly[k, 1] + tt * (poly[k1, 1] - poly[k, 1])
                        wid[n_w] = -1
                        n_w += 1
                for k in range(n_w):
                    poly[k, 0] = work[k, 0]
                    poly[k, 1] = work[k, 1]
                    pid[k] = wid[k]
                n_p = n_w
                if n_p == 0:
                    break
            if clipped:
                for k in range(n_p):  # `_drop_repeated`: a vertex within tol of its cyclic predecessor goes
                    km = k - 1 if k > 0 else n_p - 1
                    keep[k] = (poly[k, 0] - poly[km, 0]) ** 2 + (poly[k, 1] - poly[km, 1]) ** 2 > tol2
                j = 0
                for k in range(n_p):
                    if keep[k]:
                        poly[j, 0] = poly[k, 0]
                        poly[j, 1] = poly[k, 1]
                        pid[j] = pid[k]
                        j += 1
                lost = lost or j < n_p
                n_p = j
        count[i] = n_p if n_p >= 3 else 0
        for k in range(count[i]):
            slab_v[i, k, 0] = poly[k, 0]
            slab_v[i, k, 1] = poly[k, 1]
            slab_t[i, k] = -1 if lost else pid[k]

def _cells_join_py(
    simplices: IntArray, neighbors: IntArray, slab_v: FloatArray, slab_t: IntArray, count: IntArray
) -> tuple[FloatArray, IntArray, IntArray, IntArray, IntArray, IntArray]:  # pragma: no cover - runs compiled
    """For `_cells_py`: the rings end to end, their edges paired, and the ring arrays."""
    n = count.size
    m = 0
    for i in range(n):
        m += count[i]
    out_v = np.empty((m, 2))
    out_s = np.empty(m, np.intp)
    out_t = np.empty(m, np.intp)  # triangle of each vertex, -1 if made by clipping
    j = 0
    for i in range(n):
        for k in range(count[i]):
            out_v[j, 0] = slab_v[i, k, 0]
            out_v[j, 1] = slab_v[i, k, 1]
            out_s[j] = i
            out_t[j] = slab_t[i, k]
            j += 1
    # Pair the edges: the edge from the circumcentre of triangle a to that of b (both unclipped) is the
    # Voronoi edge of the Delaunay edge shared by a and b, run the other way in the other site's cell.
    partner = np.full(m, -1, np.intp)
    first = np.full(3 * simplices.shape[0], -1, np.intp)
    k0 = 0
    while k0 < m:
        k_end = k0
        while k_end < m and out_s[k_end] == out_s[k0]:
            k_end += 1
        for k in range(k0, k_end):
            a = out_t[k]
            b = out_t[k + 1 if k + 1 < k_end else k0]
            if a < 0 or b < 0:
                continue
            lo, hi = min(a, b), max(a, b)
            slot = -1
            for j in range(3):
                if neighbors[lo, j] == hi:
                    slot = 3 * lo + j
            if slot < 0:
                continue
            if first[slot] < 0:
                first[slot] = k
            else:
                partner[k] = first[slot]
                partner[first[slot]] = k
        k0 = k_end
    n_rings = 0
    for k in range(m):
        if k == 0 or out_s[k] != out_s[k - 1]:
            n_rings += 1
    ring_start = np.empty(n_rings, np.intp)
    ring_len = np.zeros(n_rings, np.intp)
    ring_site = np.empty(n_rings, np.intp)
    r = -1
    for k in range(m):
        if k == 0 or out_s[k] != out_s[k - 1]:
            r += 1
            ring_start[r] = k
            ring_site[r] = out_s[k]
        ring_len[r] += 1
    return out_v, out_s, partner, ring_start, ring_len, ring_site



def _cells_slabs(n: int, cap: int) -> tuple[FloatArray, IntArray, IntArray]:
    return np.empty((n, cap, 2)), np.empty((n, cap), np.intp), np.empty(n, np.intp)


def _cells_py(
    sites: FloatArray, simplices: IntArray, neighbors: IntArray, cc: FloatArray, edges: FloatArray, tol: float
) -> tuple[FloatArray, IntArray, IntArray, IntArray, IntArray, IntArray]:  # pragma: no cover - runs compiled
    """`_raw_cells`, then (if `edges` (E, 4) = (qx, qy, ex, ey) of a convex CCW region is not empty)
    `_cells_convex`'s clipping, as one loop over the sites: vertices (M, 2), their sites (M,), for each
    vertex the vertex of the neighbouring cell that starts the same Voronoi edge reversed (M,), -1 if none
    (edges made by clipping, rings that lost a vertex to the tolerance), and the rings (one per site with
    a cell): their starts, lengths and sites (R,)."""
    deg, tris, cap = _cells_prep_py(sites, simplices, edges)
    n = sites.shape[0]
    slab_v, slab_t, count = np.empty((n, cap, 2)), np.empty((n, cap), np.intp), np.empty(n, np.intp)
    _cells_sites_py(0, n, sites, deg, tris, cc, edges, tol, slab_v, slab_t, count)
    return _cells_join_py(simplices, neighbors, slab_v, slab_t, count)


def _voronoi_cells(sites: FloatArray, tr: _Triangulation, reg: _Region, vertex_tol: float) -> _Cells:
    """Voronoi cells of the distinct sites (n, 2) clipped to the region."""
    n = sites.shape[0]
    kernel = _compiled(_cells_py)
    if kernel is None:
        verts, vsite = _raw_cells(sites, tr, vertex_tol)
        if reg.convex:
            return _cells_convex(verts, vsite, n, reg, vertex_tol)
        return _cells_geos(verts, vsite, n, reg)
    # A convex region: clip by its edges. Convex coast around islands: clip by the coast here, leaving GEOS
    # only the cells near an island.
    edges = reg.edge_array if reg.convex else reg.exterior_edges
    simp = tr.tri.simplices.astype(np.intp, copy=False)
    nbr = tr.tri.neighbors.astype(np.intp, copy=False)
    try:
        if n >= PARALLEL_MIN_SITES and _jit.parallel_threads() > 1:  # the per-site part on both cores
            deg, tris, cap = _compiled(_cells_prep_py)(sites, simp, edges)
            slab_v, slab_t, count = _cells_slabs(n, cap)
            _jit.chunked(_compiled(_cells_sites_py), n, sites, deg, tris, _circumcentres(tr), edges, vertex_tol,
                         slab_v, slab_t, count, min_per_thread=PARALLEL_MIN_SITES // 2)
            verts, vsite, partner, ring_start, ring_len, ring_site = _compiled(_cells_join_py)(
                simp, nbr, slab_v, slab_t, count)
        else:
            verts, vsite, partner, ring_start, ring_len, ring_site = kernel(
                sites, simp, nbr, _circumcentres(tr), edges, vertex_tol
            )
    except ValueError:  # pragma: no cover - a ring far from convex: the numpy reference copes
        verts, vsite = _raw_cells(sites, tr, vertex_tol)
        if reg.convex:
            return _cells_convex(verts, vsite, n, reg, vertex_tol)
        return _cells_geos(verts, vsite, n, reg)
    if not reg.convex:
        return _cells_geos(verts, vsite, n, reg, holes_only=edges.shape[0] > 0)
    return _Cells(verts, ring_start, ring_len, ring_site, np.ones(ring_site.size, dtype=bool), None, partner,
                  runs=True)


# --- integrals ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Moments:
    """Per distinct site: area, mass, first and second moments about the site itself."""

    area: FloatArray  # (n,)
    area_first: FloatArray  # (n, 2) int (g - p) dA
    mass: FloatArray  # (n,)
    first: FloatArray  # (n, 2) int (g - p) phi
    second: FloatArray  # (n,) int |g - p|^2 phi


def _uniform_moments(a: FloatArray, b: FloatArray, site: IntArray, n: int) -> tuple[FloatArray, ...]:
    """Exact polygon integrals of 1, x, y, x^2 + y^2 from edges a -> b (site-relative, (E, 2))."""
    cross = a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]
    area = np.bincount(site, cross, n) / 2.0
    sx = np.bincount(site, (a[:, 0] + b[:, 0]) * cross, n) / 6.0
    sy = np.bincount(site, (a[:, 1] + b[:, 1]) * cross, n) / 6.0
    quad = a[:, 0] ** 2 + a[:, 0] * b[:, 0] + b[:, 0] ** 2 + a[:, 1] ** 2 + a[:, 1] * b[:, 1] + b[:, 1] ** 2
    second = np.bincount(site, quad * cross, n) / 12.0
    return area, sx, sy, second


def _bump_antiderivatives(
    z: FloatArray,
    zeta: FloatArray,
    right: BoolArray,
    u: FloatArray,
    a: FloatArray,
    c: FloatArray,
    sx2: FloatArray,
    w: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """x-antiderivatives of phi_k, u phi_k and u^2 phi_k at points (arrays broadcast together).

    One bump is phi_k = w exp(-z^2) exp(-zeta^2), z = (x-mx)/(sqrt2 sx), zeta = (y-my)/(sqrt2 sy). With
    site-relative u = x - px, a = mx - px, Y = w exp(-zeta^2), g = exp(-z^2), c = sx sqrt(pi/2):
        F0 = Y E0,  E0 = -s c erfc(s z)                 (int^x phi_k)
        F1 = a F0 - sx^2 Y g                            (int^x u phi_k)
        F2 = (sx^2 + a^2) F0 - sx^2 (u + a) Y g         (int^x u^2 phi_k)
    anchored at x = s * inf, s = +1 where `right`. Any anchor is valid per closed ring (anchors differ by a
    function of y only), so each ring takes the side of the bump nearer to it (right: ring right of the
    mean): F is then small where the ring is far, not a difference of near-equal numbers (the 1 + erf
    cancellation of SPEC section 3).
    """
    y_fac = w * np.exp(-zeta * zeta)
    f0 = y_fac * np.where(right, -c, c) * erfc(np.where(right, z, -z))
    yg = sx2 * (y_fac * np.exp(-z * z))
    return f0, a * f0 - yg, (sx2 + a * a) * f0 - (u + a) * yg


def _rule_of(norm_len: FloatArray) -> IntArray:
    """Index into _RULES of the Gauss-Legendre rule for pieces of this length (in sigma units)."""
    return np.minimum(np.searchsorted(_RULE_LIMITS, norm_len * (1.0 - 1e-12)), len(_RULES) - 1)


def _gaussian_moments(
    cells: _Cells, v0: FloatArray, v1: FloatArray, sites: FloatArray, dens: GaussianMixtureDensity
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Mass, first moments (x, y) and second moment about the site of the bumps (without the floor), per
    distinct site, shapes (n,): SPEC section 3 route (b), int_V f dA = boundary integral of F dy, with the
    closed-form F of `_bump_antiderivatives` and Gauss-Legendre points on all edges at once.

    v0, v1: (M, 2) start and end of every ring edge (ring-contiguous, as `cells.verts`)."""
    n = sites.shape[0]
    n_rings = cells.ring_start.size
    if n_rings == 0:
        z = np.zeros(n)
        return z, z.copy(), z.copy(), z.copy()
    xs = cells.verts[:, 0]
    xmin = np.minimum.reduceat(xs, cells.ring_start)
    xmax = np.maximum.reduceat(xs, cells.ring_start)
    ring_of_edge = np.repeat(np.arange(n_rings), cells.ring_len)
    dy_all = v1[:, 1] - v0[:, 1]
    use = np.flatnonzero(dy_all != 0.0)  # edges parallel to x add nothing to a "F dy" integral
    e_ring = ring_of_edge[use]
    e = _Edges(
        x0=v0[use, 0],
        y0=v0[use, 1],
        dx=v1[use, 0] - v0[use, 0],
        dy=dy_all[use],
        ring=e_ring,
        site=cells.ring_site[e_ring],
        xc=0.5 * (xmin + xmax)[e_ring],
    )
    # (ring, bump) pairs that matter: the ring meets the bump's y-band and is not wholly on its near side
    # beyond CUT_SIGMA (there F ~ 0 with the near-side anchor).
    mx, my = dens.means[:, 0], dens.means[:, 1]
    sx, sy = dens.sigmas[:, 0], dens.sigmas[:, 1]
    ymin = np.minimum.reduceat(cells.verts[:, 1], cells.ring_start)
    ymax = np.maximum.reduceat(cells.verts[:, 1], cells.ring_start)
    right = 0.5 * (xmin + xmax)[:, None] > mx  # (R, K)
    active = (ymax[:, None] > my - CUT_SIGMA * sy) & (ymin[:, None] < my + CUT_SIGMA * sy)
    active &= np.where(right, xmin[:, None] < mx + CUT_SIGMA * sx, xmax[:, None] > mx - CUT_SIGMA * sx)
    n_edges = np.bincount(e_ring, minlength=n_rings)
    n_pairs = int(active.sum(axis=1) @ n_edges)
    # Dense pass: every Gauss point meets every bump, pieces sized by the narrowest bump. The windowed pass
    # works per active (edge, bump) pair instead; it wins with many bumps, each reaching few cells, or with
    # narrow bumps on long edges. The cost of a pair is measured at about that of 16 dense evaluations.
    norm = np.hypot(e.dx / sx.min(), e.dy / sy.min())
    n_pieces = np.maximum(1, np.ceil(norm / PIECE_SIGMA)).astype(np.intp)
    rule = _rule_of(norm / n_pieces)
    n_dense = int(n_pieces @ np.asarray(_RULE_POINTS)[rule]) * mx.size
    if n_dense <= _WINDOWED_PAIR_COST * n_pairs:
        return _dense_pass(e, n_pieces, rule, sites, dens)
    return _windowed_pass(e, right, active, n_edges, sites, dens)


@dataclass(frozen=True)
class _Edges:
    """Ring edges not parallel to x, shapes (E,): start, increments, ring, site, ring centre x."""

    x0: FloatArray
    y0: FloatArray
    dx: FloatArray
    dy: FloatArray
    ring: IntArray
    site: IntArray
    xc: FloatArray


def _accumulate(
    out: FloatArray,
    site: IntArray,
    wdy: FloatArray,
    f0: FloatArray,
    f1: FloatArray,
    f2: FloatArray,
    v: FloatArray,
) -> None:
    """Add weighted node values (Q,) to the per-site sums out (4, n): int phi, int u phi, int v phi, J."""
    n = out.shape[1]
    out[0] += np.bincount(site, wdy * f0, n)
    out[1] += np.bincount(site, wdy * f1, n)
    out[2] += np.bincount(site, wdy * v * f0, n)
    out[3] += np.bincount(site, wdy * (f2 + v * v * f0), n)


def _dense_pass(
    e: _Edges, n_pieces: IntArray, rule: IntArray, sites: FloatArray, dens: GaussianMixtureDensity
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    n = sites.shape[0]
    out = np.zeros((4, n))
    mx, my = dens.means[:, 0], dens.means[:, 1]
    kx, ky = _SQRT_HALF / dens.sigmas[:, 0], _SQRT_HALF / dens.sigmas[:, 1]
    c = dens.sigmas[:, 0] * _SQRT_HALF_PI
    sx2 = dens.sigmas[:, 0] ** 2
    k = mx.size
    for r, (tau, wq) in enumerate(_RULES):
        sel = np.flatnonzero(rule == r)
        if sel.size == 0:
            continue
        # Edge e in n_e equal pieces; node i of piece j at t = (j + tau_i) / n_e.
        ne = n_pieces[sel]
        edge = np.repeat(sel, ne)
        j = np.arange(edge.size) - np.repeat(np.cumsum(ne) - ne, ne)
        inv = 1.0 / n_pieces[edge]
        t = ((j[:, None] + tau) * inv[:, None]).ravel()
        edge = np.repeat(edge, tau.size)
        wdy = (np.outer(inv, wq).ravel()) * e.dy[edge]
        site = e.site[edge]
        px, py = sites[site, 0], sites[site, 1]
        x = e.x0[edge] + t * e.dx[edge]
        y = e.y0[edge] + t * e.dy[edge]
        u = (e.x0[edge] - px) + t * e.dx[edge]
        v = (e.y0[edge] - py) + t * e.dy[edge]
        xc = e.xc[edge]
        step = max(1, _DENSE_CHUNK // k)
        for lo in range(0, t.size, step):  # bounded (chunk, K) temporaries
            sl = slice(lo, lo + step)
            f0, f1, f2 = _bump_antiderivatives(
                (x[sl, None] - mx) * kx,
                (y[sl, None] - my) * ky,
                xc[sl, None] > mx,
                u[sl, None],
                mx - px[sl, None],
                c,
                sx2,
                dens.weights,
            )
            _accumulate(out[:, :], site[sl], wdy[sl], f0.sum(1), f1.sum(1), f2.sum(1), v[sl])
    return out[0], out[1], out[2], out[3]


def _intervals_linear(f0: FloatArray, df: FloatArray, lo: float, hi: float) -> tuple[FloatArray, FloatArray]:
    """The t-interval of [0, 1] where lo < f0 + t df < hi (empty when start >= end); shapes (P,)."""
    flat = df == 0.0
    safe = np.where(flat, 1.0, df)
    t_lo = (lo - f0) / safe
    t_hi = (hi - f0) / safe
    start = np.where(df > 0, t_lo, t_hi)
    end = np.where(df > 0, t_hi, t_lo)
    inside = (f0 > lo) & (f0 < hi)
    start = np.where(flat, np.where(inside, 0.0, 1.0), start)
    end = np.where(flat, np.where(inside, 1.0, 0.0), end)
    return np.clip(start, 0.0, 1.0), np.clip(end, 0.0, 1.0)


def _windowed_pass(
    e: _Edges,
    right: BoolArray,
    active: BoolArray,
    n_edges: IntArray,
    sites: FloatArray,
    dens: GaussianMixtureDensity,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per active (edge, bump) pair ((R, K) masks `right`, `active`), each edge cut to where the bump
    matters (|eta| < CUT_SIGMA) and split in pieces of that bump's sigma: the cost no longer depends on how
    narrow a bump is against the edges."""
    n = sites.shape[0]
    out = np.zeros((4, n))
    mx, my = dens.means[:, 0], dens.means[:, 1]
    sx, sy = dens.sigmas[:, 0], dens.sigmas[:, 1]
    r_idx, k_idx = np.nonzero(active)
    edge_first = np.cumsum(n_edges) - n_edges
    cnt = n_edges[r_idx]
    off = np.cumsum(cnt) - cnt
    pe = np.repeat(edge_first[r_idx] - off, cnt) + np.arange(cnt.sum())  # edge of each pair
    pk = np.repeat(k_idx, cnt)
    ps = np.where(np.repeat(right[r_idx, k_idx], cnt), 1.0, -1.0)

    xi0, dxi = (e.x0[pe] - mx[pk]) / sx[pk], e.dx[pe] / sx[pk]
    eta0, deta = (e.y0[pe] - my[pk]) / sy[pk], e.dy[pe] / sy[pk]
    # Along an edge: the y-band |eta| < CUT, the x-step zone |xi| < CUT where E0 varies, and the far side
    # (s xi < -CUT) where E0 = -2 s c is constant; on the near side E0 ~ 0 and the edge piece is skipped.
    w_lo, w_hi = _intervals_linear(eta0, deta, -CUT_SIGMA, CUT_SIGMA)
    st_lo, st_hi = _intervals_linear(xi0, dxi, -CUT_SIGMA, CUT_SIGMA)
    fa_lo, fa_hi = _intervals_linear(-ps * xi0, -ps * dxi, CUT_SIGMA, np.inf)
    a_lo, a_len = np.maximum(w_lo, st_lo), np.minimum(w_hi, st_hi)
    b_lo, b_len = np.maximum(w_lo, fa_lo), np.minimum(w_hi, fa_hi)
    a_len = np.maximum(a_len - a_lo, 0.0)
    b_len = np.maximum(b_len - b_lo, 0.0)
    # Piece length in sigma units: both axes in the step zone, only y on the far side (E0 constant there).
    seg_len = np.concatenate([a_len, b_len])
    seg_norm = seg_len * np.concatenate([np.hypot(dxi, deta), np.abs(deta)])
    n_pieces = np.where(seg_len > 0, np.maximum(1, np.ceil(seg_norm / PIECE_SIGMA)), 0).astype(np.intp)
    seg_lo = np.concatenate([a_lo, b_lo])
    per = 1.0 / np.maximum(n_pieces, 1)
    seg = np.repeat(np.arange(n_pieces.size), n_pieces)
    j = np.arange(seg.size) - np.repeat(np.cumsum(n_pieces) - n_pieces, n_pieces)
    p = np.where(seg >= pe.size, seg - pe.size, seg)  # pair of each piece
    dt = (seg_len * per)[seg]
    t0 = seg_lo[seg] + j * dt
    rule = _rule_of((seg_norm * per)[seg])
    k = pk[p]
    edge = pe[p]
    right_p = ps[p] > 0
    for r, (tau, wq) in enumerate(_RULES):
        pieces = np.flatnonzero(rule == r)
        step = max(1, _DENSE_CHUNK // tau.size)
        for lo in range(0, pieces.size, step):  # bounded (chunk, n_r) temporaries
            sel = pieces[lo : lo + step]
            ed, kk, ss = edge[sel, None], k[sel, None], e.site[edge[sel]]
            t = t0[sel, None] + dt[sel, None] * tau  # (P_r, n_r)
            px, py = sites[ss, 0][:, None], sites[ss, 1][:, None]
            f0, f1, f2 = _bump_antiderivatives(
                (e.x0[ed] + t * e.dx[ed] - mx[kk]) * (_SQRT_HALF / sx[kk]),
                (e.y0[ed] + t * e.dy[ed] - my[kk]) * (_SQRT_HALF / sy[kk]),
                right_p[sel, None],
                (e.x0[ed] - px) + t * e.dx[ed],
                mx[kk] - px,
                sx[kk] * _SQRT_HALF_PI,
                sx[kk] ** 2,
                dens.weights[kk],
            )
            v = (e.y0[ed] - py) + t * e.dy[ed]
            wdy = (dt[sel, None] * wq) * e.dy[ed]
            site_n = np.broadcast_to(ss[:, None], t.shape).ravel()
            _accumulate(out, site_n, wdy.ravel(), f0.ravel(), f1.ravel(), f2.ravel(), v.ravel())
    return out[0], out[1], out[2], out[3]


# --- tabulated antiderivatives (issue: partition cost independent of the number of bumps) --------------
# A Gaussian mixture's bumps go through `AntiderivativeTable` (per density object): one compiled pass
# evaluates its G and H at every Gauss point from a Chebyshev tile, whatever the number of bumps. The
# closed form (`_gaussian_moments`) stays the reference and integrates the bumps too narrow to tabulate.
_TABULATE = True
# The table's error is absolute, so where a cell's mass is small against it the closed form runs instead
# (`_table_weak`): with a pure mixture (floor 0 or tiny) the cells far from every bump, where the closed
# form's near-side anchors keep full relative precision and few (ring, bump) pairs are active. Against the
# closed form, over 27 mixtures (K = 32, sigma side/3 .. side/30, floor 0) and 6 .. 1000 sites, the table's
# errors were at most 1.9e-14 x S x P in a cell's mass and 1.3e-13 x S x P x R in its first moments (S the
# table's `scale`, P the cell's perimeter in |dx| + |dy|, R its reach from the site); the bounds below hold
# them with a margin of 7-10.
TABLE_ERROR_MASS = 2e-13
TABLE_ERROR_FIRST = 1e-12
# The centroid error allowed to the table, over the region's diagonal (the target: 1e-9 of its side).
TABLE_CENTROID_TOL_REL = 5e-10
_TABLE_D1 = TABLE_DEGREE + 1
_TAUS = np.zeros((len(_RULES), max(_RULE_POINTS)))
_WTS = np.zeros_like(_TAUS)
for _r, (_tau, _wq) in enumerate(_RULES):
    _TAUS[_r, : _tau.size], _WTS[_r, : _wq.size] = _tau - 0.5, _wq  # nodes about the piece's middle
_NPTS = np.asarray(_RULE_POINTS, dtype=np.intp)


def _chebyshev(x: float, t: FloatArray) -> None:  # pragma: no cover - runs compiled
    """T_0 .. T_D at x into t (D + 1,), by T_k = 2 T_(k - k//2) T_(k//2) - T_(k % 2): a dependency chain
    of log2(D) products instead of the recurrence's D."""
    t[0] = 1.0
    t[1] = x
    for k in range(2, _TABLE_D1):
        t[k] = 2.0 * t[k - k // 2] * t[k // 2] - t[k % 2]


def _tile_values(
    coefs: FloatArray, iy: int, ix: int, tx: FloatArray, ty: FloatArray
) -> tuple[float, float]:  # pragma: no cover - runs compiled
    """G and H of tile (ix, iy) of `AntiderivativeTable.coefs` at the point with Chebyshev values tx (D + 1,)
    and ty (TABLE_STRIDE,), zero beyond T_D (the sum over i runs in SIMD lanes)."""
    g = 0.0
    h = 0.0
    for i in range(TABLE_STRIDE):
        cg = coefs[iy, ix, 0, i]
        ch = coefs[iy, ix, 0, TABLE_STRIDE + i]
        for j in range(1, _TABLE_D1):
            cg += coefs[iy, ix, j, i] * tx[j]
            ch += coefs[iy, ix, j, TABLE_STRIDE + i] * tx[j]
        g += ty[i] * cg
        h += ty[i] * ch
    return g, h


def _add_edge(
    out: FloatArray, site: int, ea: float, eb: float, dx: float, dy: float, sign: float,
    s0: float, s1: float, s2: float, r0: float, r1: float, r2: float,
) -> None:  # pragma: no cover - runs compiled
    """Add sign x the integrals along one edge to site's sums out[4:8, site] (see `_table_pass_py`): the
    edge's middle at (ea, eb) from the site, its sums S_0, S_1, S_2, R_0, R_1, R_2."""
    out[4, site] += sign * dy * s0
    out[5, site] -= sign * dx * (ea * r0 + dx * r1)
    out[6, site] += sign * dy * (eb * s0 + dy * s1)
    out[7, site] += sign * (dy * (eb * eb * s0 + 2.0 * eb * dy * s1 + dy * dy * s2)
                            - dx * (ea * ea * r0 + 2.0 * ea * dx * r1 + dx * dx * r2))


def _table_edges_py(
    lo: int,
    hi: int,
    verts: FloatArray,
    ring_start: IntArray,
    ring_len: IntArray,
    partner: IntArray,
    sigma: FloatArray,
    origin: FloatArray,
    tile: FloatArray,
    coefs: FloatArray,
    sums: FloatArray,
) -> None:  # pragma: no cover - runs compiled (its numpy counterpart: AntiderivativeTable.evaluate)
    """The Gauss-point sums of the edges of rings lo .. hi - 1 into sums (M, 7): S_0, S_1, S_2, R_0, R_1, R_2
    and 1 in column 6 (0 there for an edge left to its partner or of zero length), for `_table_pass_py`.

    Each edge in pieces of at most PIECE_SIGMA (sigma (2,): the narrowest tabulated bump), Gauss-Legendre
    rule by piece length (`_rule_of`). On the edge x = xm + tau dx, y = ym + tau dy (xm, ym its middle,
    tau in [-1/2, 1/2]), so its integrals for a site p are quadratics in (xm - p) of the sums
    S_k = sum w tau^k G, R_k = sum w tau^k H (k = 0, 1, 2) over its Gauss points, G and H those of
    `AntiderivativeTable` (coefs, origin, tile (2,)): an edge with a partner (the same edge reversed in the
    neighbouring cell, `partner` (M,)) is evaluated once for both cells. Each edge's sums depend on that edge
    alone: rings split between threads (`_jit.chunked`) give the same numbers."""
    ny, nx = coefs.shape[0], coefs.shape[1]
    isx, isy = 1.0 / sigma[0], 1.0 / sigma[1]
    ihx, ihy = 1.0 / tile[0], 1.0 / tile[1]
    tx, ty = np.empty(_TABLE_D1), np.zeros(TABLE_STRIDE)
    for r in range(lo, hi):
        k0, nr = ring_start[r], ring_len[r]
        for k in range(k0, k0 + nr):
            sums[k, 6] = 0.0
            p = partner[k]
            if p >= 0 and p < k:
                continue  # done with its partner
            k1 = k + 1 if k + 1 < k0 + nr else k0
            dx, dy = verts[k1, 0] - verts[k, 0], verts[k1, 1] - verts[k, 1]
            xm, ym = verts[k, 0] + 0.5 * dx, verts[k, 1] + 0.5 * dy
            lx, ly = dx * isx, dy * isy
            norm = math.sqrt(lx * lx + ly * ly)
            if norm == 0.0:
                continue
            n_pieces = max(1, int(math.ceil(norm / PIECE_SIGMA)))
            piece = norm / n_pieces * (1.0 - 1e-12)
            rule = 0
            for i in range(_NPTS.size - 1):  # as `_rule_of`, without branches
                rule += _RULE_LIMITS[i] < piece
            inv = 1.0 / n_pieces
            fxm, fym = (xm - origin[0]) * ihx, (ym - origin[1]) * ihy
            dfx, dfy = dx * ihx, dy * ihy
            # Both ends in one tile (most edges): so is every point, found once.
            ix = min(max(int(math.floor(fxm - 0.5 * dfx)), 0), nx - 1)
            iy = min(max(int(math.floor(fym - 0.5 * dfy)), 0), ny - 1)
            one_tile = (ix == min(max(int(math.floor(fxm + 0.5 * dfx)), 0), nx - 1)
                        and iy == min(max(int(math.floor(fym + 0.5 * dfy)), 0), ny - 1))
            s0 = s1 = s2 = r0 = r1 = r2 = 0.0
            for j in range(n_pieces):
                mid = (j + 0.5) * inv - 0.5  # the piece's middle, in tau
                for q in range(_NPTS[rule]):
                    tau = mid + _TAUS[rule, q] * inv
                    fx, fy = fxm + tau * dfx, fym + tau * dfy
                    if not one_tile:
                        ix = min(max(int(math.floor(fx)), 0), nx - 1)
                        iy = min(max(int(math.floor(fy)), 0), ny - 1)
                    _chebyshev(2.0 * (fx - ix) - 1.0, tx)
                    _chebyshev(2.0 * (fy - iy) - 1.0, ty)
                    g, h = _tile_values(coefs, iy, ix, tx, ty)
                    wg, wh = _WTS[rule, q] * inv * g, _WTS[rule, q] * inv * h
                    s0 += wg
                    s1 += tau * wg
                    s2 += tau * tau * wg
                    r0 += wh
                    r1 += tau * wh
                    r2 += tau * tau * wh
            sums[k, 0], sums[k, 1], sums[k, 2] = s0, s1, s2
            sums[k, 3], sums[k, 4], sums[k, 5] = r0, r1, r2
            sums[k, 6] = 1.0


def _table_pass_py(
    verts: FloatArray,
    ring_start: IntArray,
    ring_len: IntArray,
    ring_site: IntArray,
    partner: IntArray,
    sites: FloatArray,
    sums: FloatArray,
    floor: float,
    out: FloatArray,
) -> None:  # pragma: no cover - runs compiled
    """Add the integrals over every cell to out (10, n): rows 0-3 those of 1 (`_ring_moments_py`, in the same
    pass), rows 4-7 those of phi = floor + phi_b, int phi, int u phi, int v phi and int (u^2 + v^2) phi, the
    bumps' from the edges' sums (`_table_edges_py`, sums (M, 7)), to the cell of the edge and to its
    partner's; row 8 the sum of |dx| + |dy| over the cell's edges, row 9 the largest squared distance of a
    vertex from the site (`_table_weak`)."""
    site_of = np.empty(verts.shape[0], np.intp)
    for r in range(ring_start.size):
        for k in range(ring_start[r], ring_start[r] + ring_len[r]):
            site_of[k] = ring_site[r]
    for r in range(ring_start.size):
        k0, nr = ring_start[r], ring_len[r]
        s = ring_site[r]
        _add_ring_moments(out, verts, k0, nr, s, sites)
        for k in range(k0, k0 + nr):
            k1 = k + 1 if k + 1 < k0 + nr else k0
            dx, dy = verts[k1, 0] - verts[k, 0], verts[k1, 1] - verts[k, 1]
            out[8, s] += abs(dx) + abs(dy)
            rx, ry = verts[k, 0] - sites[s, 0], verts[k, 1] - sites[s, 1]
            out[9, s] = max(out[9, s], rx * rx + ry * ry)
            if sums[k, 6] == 0.0:
                continue  # left to its partner, or of zero length
            s0, s1, s2, r0, r1, r2 = sums[k, 0], sums[k, 1], sums[k, 2], sums[k, 3], sums[k, 4], sums[k, 5]
            xm, ym = verts[k, 0] + 0.5 * dx, verts[k, 1] + 0.5 * dy
            _add_edge(out, s, xm - sites[s, 0], ym - sites[s, 1], dx, dy, 1.0, s0, s1, s2, r0, r1, r2)
            p = partner[k]
            if p >= 0:
                sp = site_of[p]
                _add_edge(out, sp, xm - sites[sp, 0], ym - sites[sp, 1], dx, dy, -1.0, s0, s1, s2, r0, r1, r2)
    for f in range(4):
        for s in range(sites.shape[0]):
            out[4 + f, s] += floor * out[f, s]


def _example_ring() -> tuple[FloatArray, IntArray, IntArray, IntArray, FloatArray]:
    verts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    one = np.zeros(1, np.intp)
    return verts, one, one + 3, one, np.zeros((1, 2))


_KERNEL_EXAMPLES: dict[str, Callable[[], tuple[Any, ...]]] = {
    "_delaunay_py": lambda: (
        np.array([[0.0, 1.0], [-9.0, -9.0], [9.0, -9.0], [9.0, 9.0], [-9.0, 9.0]]), *_NO_TRIANGULATION,
    ),
    "_cells_py": lambda: (
        np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.array([[0, 1, 2]], np.intp),
        np.full((1, 3), -1, np.intp), np.array([[0.5, 0.5]]), np.zeros((0, 4)), 0.0,
    ),
    "_cells_prep_py": lambda: (
        np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.array([[0, 1, 2]], np.intp), np.zeros((0, 4)),
    ),
    "_cells_sites_py": lambda: (
        0, 1, np.array([[0.0, 0.0]]), np.array([0, 1], np.intp), np.zeros(1, np.intp), np.array([[0.5, 0.5]]),
        np.zeros((0, 4)), 0.0, *_cells_slabs(1, 6),
    ),
    "_cells_join_py": lambda: (
        np.array([[0, 1, 2]], np.intp), np.full((1, 3), -1, np.intp), *_cells_slabs(1, 6)[:2],
        np.zeros(1, np.intp),
    ),
    "_ring_moments_py": _example_ring,
    "_table_edges_py": lambda: (
        0, 1, *_example_ring()[:3], np.full(3, -1, np.intp), np.ones(2), np.zeros(2), np.ones(2),
        np.zeros((1, 1, _TABLE_D1, 2 * TABLE_STRIDE)), np.zeros((3, 7)),
    ),
    "_table_pass_py": lambda: (
        *_example_ring()[:4], np.full(3, -1, np.intp), np.zeros((1, 2)), np.zeros((3, 7)), 1.0, np.zeros((10, 1)),
    ),
}


_KERNELS = ("_delaunay_py", "_cells_py", "_cells_prep_py", "_cells_sites_py", "_cells_join_py", "_ring_moments_py",
            "_table_edges_py", "_table_pass_py")


def _warm_kernels() -> None:
    """Compile every kernel (whatever `_USE_COMPILED` says) and partition a tiny problem with a uniform
    density and with a mixture (the table's Python side too)."""
    global _USE_COMPILED
    was, _USE_COMPILED = _USE_COMPILED, True
    try:
        for name in _KERNELS:
            _compiled(globals()[name])
    finally:
        _USE_COMPILED = was
    region = shapely.box(0.0, 0.0, 10.0, 10.0)
    sites = np.array([[2.0, 3.0], [7.0, 6.0], [4.0, 8.0]])
    # the lists become arrays in __post_init__
    bump = GaussianMixtureDensity(floor=1.0, means=[[5.0, 5.0]], sigmas=[[2.0, 2.0]], weights=[1.0])  # type: ignore[arg-type]
    for dens in (UniformDensity(floor=1.0), bump):
        partition(sites, region, dens)


GROUP = _jit.group("partition", _warm_kernels, "Voronoi cells, clipping, moments, the tabulated mixture pass",
                   kernels=lambda: [k for k in (_dispatcher(globals()[n]) for n in _KERNELS) if k])


def warm_up() -> float:
    """Compile the kernels now (`python -m rsv_engine.warmup`, a server start); returns the seconds it took."""
    t0 = time.perf_counter()
    if _jit.available():
        GROUP.warm()
    else:  # pragma: no cover
        _warm_kernels()
    return time.perf_counter() - t0


def tabulation_ready() -> bool:
    """The compiled tabulated pass is loaded in this process (a mixture partition will not compile)."""
    ks: list[Any] = [_kernels.get(fn.__name__) for fn in (_table_edges_py, _table_pass_py)]  # or None: not loaded
    return all(bool(k) and bool(k.signatures) for k in ks)


def _table_for(density: GaussianMixtureDensity, reg: _Region) -> AntiderivativeTable | None:
    """The density's table on the region's box, or None where the closed form runs instead."""
    if not _TABULATE:
        return None
    if _compiled(_table_pass_py) is None or _compiled(_table_edges_py) is None:
        return None
    return density.antiderivative_table(reg.bounds_key)


def _tabulated_moments(
    cells: _Cells, sites: FloatArray, table: AntiderivativeTable, floor: float
) -> FloatArray:
    """`_ring_moments_py` and, in the same pass, the integrals of floor + the tabulated bumps (these as
    `_gaussian_moments`: Gauss-Legendre points on all edges, pieces sized by the narrowest tabulated bump,
    each point one Chebyshev tile evaluation). Rows: area, int u, int v, int u^2 + v^2, then int phi,
    int u phi, int v phi, int (u^2 + v^2) phi, then the perimeter (sum of |dx| + |dy|) and the squared reach
    from the site of each cell (`_table_weak`); shape (10, n)."""
    out = np.zeros((10, sites.shape[0]))
    if cells.ring_start.size:
        partner = cells.partner if cells.partner is not None else np.full(cells.verts.shape[0], -1, np.intp)
        sums = np.empty((cells.verts.shape[0], 7))
        # the Gauss points (most of the cost) on both cores for a large fleet; the sums in one ordered pass
        _jit.chunked(_compiled(_table_edges_py), cells.ring_start.size, cells.verts, cells.ring_start,
                     cells.ring_len, partner, table.sigma_min, table.origin, table.tile, table.coefs, sums)
        _compiled(_table_pass_py)(cells.verts, cells.ring_start, cells.ring_len, cells.ring_site, partner, sites,
                                  sums, floor, out)
    return out


def _table_weak(out: FloatArray, table: AntiderivativeTable, reg: _Region) -> BoolArray:
    """The cells (n,) whose tabulated centroid may be off by more than TABLE_CENTROID_TOL_REL x the region's
    size (out: `_tabulated_moments`). With the errors of the mass and of the first moments at most
    e_m S P and e_f S P R (TABLE_ERROR_MASS, TABLE_ERROR_FIRST), the centroid's is at most
    (e_f S P R + |c - p| e_m S P) / M <= (e_f + e_m) S P R / M."""
    eps = (TABLE_ERROR_FIRST + TABLE_ERROR_MASS) * table.scale
    return eps * out[8] * np.sqrt(out[9]) >= TABLE_CENTROID_TOL_REL * reg.size * out[4]


def _ring_subset(cells: _Cells, rings: IntArray) -> _Cells:
    """The rings `rings` of `cells` (their vertices gathered end to end)."""
    lens = cells.ring_len[rings]
    starts = cells.ring_start[rings]
    off = np.cumsum(lens) - lens
    idx = np.repeat(starts - off, lens) + np.arange(int(lens.sum()))
    return _Cells(cells.verts[idx], off, lens, cells.ring_site[rings], cells.ring_exterior[rings], None)


def _ring_edges(cells: _Cells) -> tuple[FloatArray, FloatArray]:
    """Start and end of every ring edge, (M, 2) each."""
    nxt = np.arange(1, cells.verts.shape[0] + 1)
    nxt[cells.ring_start + cells.ring_len - 1] = cells.ring_start
    return cells.verts, cells.verts[nxt]


# Cells partitioned with a table, and of them those that took the closed form (`_table_weak`): for the bench.
table_cell_counts = [0, 0]


def _add_ring_moments(
    out: FloatArray, verts: FloatArray, k0: int, nr: int, site: int, sites: FloatArray
) -> None:  # pragma: no cover - runs compiled
    """Add `_uniform_moments` of the ring verts[k0 : k0 + nr] about its site to out[0:4, site]."""
    px, py = sites[site, 0], sites[site, 1]
    area = 0.0
    fx = 0.0
    fy = 0.0
    sec = 0.0
    for k in range(nr):
        k1 = k0 + k + 1 if k + 1 < nr else k0
        ax, ay = verts[k0 + k, 0] - px, verts[k0 + k, 1] - py
        bx, by = verts[k1, 0] - px, verts[k1, 1] - py
        cross = ax * by - bx * ay
        area += cross
        fx += (ax + bx) * cross
        fy += (ay + by) * cross
        sec += (ax * ax + ax * bx + bx * bx + ay * ay + ay * by + by * by) * cross
    out[0, site] += area / 2.0
    out[1, site] += fx / 6.0
    out[2, site] += fy / 6.0
    out[3, site] += sec / 12.0


def _ring_moments_py(
    verts: FloatArray, ring_start: IntArray, ring_len: IntArray, ring_site: IntArray, sites: FloatArray
) -> FloatArray:  # pragma: no cover - runs compiled
    """`_uniform_moments` of all rings, per site: rows area, int u, int v, int u^2 + v^2; shape (4, n)."""
    out = np.zeros((4, sites.shape[0]))
    for r in range(ring_start.size):
        _add_ring_moments(out, verts, ring_start[r], ring_len[r], ring_site[r], sites)
    return out


def _moments(cells: _Cells, sites: FloatArray, density: Density, reg: _Region) -> _Moments:
    n = sites.shape[0]
    kernel = _compiled(_ring_moments_py)

    def edges() -> tuple[FloatArray, FloatArray]:
        return _ring_edges(cells)

    floor = float(density.floor)
    mixture = isinstance(density, GaussianMixtureDensity) and not density.is_uniform
    table = _table_for(density, reg) if mixture else None  # type: ignore[arg-type]
    if table is not None:
        out = _tabulated_moments(cells, sites, table, floor)
        weak = _table_weak(out, table, reg)
        table_cell_counts[0] += n
        if weak.any():  # the tabulated bumps of these cells in closed form (the floor's part stays)
            table_cell_counts[1] += int(weak.sum())
            sub = _ring_subset(cells, np.flatnonzero(weak[cells.ring_site]))
            gm, gx, gy, gj = _gaussian_moments(sub, *_ring_edges(sub), sites, table.tabulated)
            for row, geo, bump in ((4, 0, gm), (5, 1, gx), (6, 2, gy), (7, 3, gj)):
                out[row, weak] = floor * out[geo, weak] + bump[weak]
        area, area_first, mass, first, second = out[0], out[1:3].T, out[4], out[5:7].T, out[7]
    else:
        if kernel is not None:
            area, sx, sy, second = kernel(cells.verts, cells.ring_start, cells.ring_len, cells.ring_site, sites)
        else:
            v0, v1 = edges()
            site_v = np.repeat(cells.ring_site, cells.ring_len)
            # Site-relative coordinates keep the second moment about the site exact (no |p|^2 M - 2 p.S + J).
            a, b = v0 - sites[site_v], v1 - sites[site_v]
            area, sx, sy, second = _uniform_moments(a, b, site_v, n)
        area_first = np.stack([sx, sy], axis=1)
        mass, first, second = floor * area, floor * area_first, floor * second
    rest = table.rest if table is not None else density if mixture else None
    if rest is not None:
        gm, gx, gy, gj = _gaussian_moments(cells, *edges(), sites, rest)  # type: ignore[arg-type]
        mass, first, second = mass + gm, first + np.stack([gx, gy], axis=1), second + gj
    return _Moments(area=area, area_first=area_first, mass=mass, first=first, second=second)


# --- partition ---------------------------------------------------------------------------------------------


def _empty_partition() -> Partition:
    z2, z1 = np.zeros((0, 2)), np.zeros(0)
    return Partition(cells=(), centroids=z2, targets=z2.copy(), masses=z1, costs=z1.copy(), H=0.0, holes=())


def _centroids(mom: _Moments, sites: FloatArray, region: shapely.Geometry) -> FloatArray:
    """Mass centroids (n, 2). Zero mass cannot happen inside the region (floor > 0): an empty cell (a site
    outside the region whose cell misses it) takes the nearest point of the region to its site."""
    good = np.isfinite(mom.mass) & (mom.mass > 0)
    if good.all():
        return sites + mom.first / mom.mass[:, None]
    out = np.empty_like(sites)
    out[good] = sites[good] + mom.first[good] / mom.mass[good, None]
    geo = ~good & (mom.area > 0)
    out[geo] = sites[geo] + mom.area_first[geo] / mom.area[geo, None]
    rest = ~good & ~geo
    out[rest] = nearest_inside(sites[rest], region)
    return out


def _cell_geometry(cells: _Cells, i: int) -> shapely.Geometry | None:
    """The clipped cell of distinct site i as a shapely geometry (None if it misses the water)."""
    if cells.geoms is not None and cells.geoms[i] is not None:
        return cells.geoms[i]
    rings = np.flatnonzero(cells.ring_site == i)  # cells not clipped by GEOS: exterior rings only
    if rings.size == 0:
        return None
    polys = [shapely.Polygon(cells.verts[cells.ring_start[r] : cells.ring_start[r] + cells.ring_len[r]])
             for r in rings]
    return polys[0] if len(polys) == 1 else shapely.MultiPolygon(polys)


def _targets(centroids: FloatArray, cells: _Cells, reg: _Region, water: shapely.Geometry) -> FloatArray:
    """Centroids (n, 2) moved into `water` (the region shrunk by the clearance, or the region itself):
    to the nearest point of their own cell within it, else of it. A centroid of a convex region's cell is
    in that convex cell, hence in the region."""
    targets = centroids.copy()
    if water is reg.geom and reg.convex:
        return targets
    if water.is_empty:
        # [reading] A clearance wider than the water leaves nothing: keep the targets in the water itself.
        water = reg.geom
    out = np.flatnonzero(~shapely.intersects_xy(water, centroids[:, 0], centroids[:, 1]))
    if out.size == 0:
        return targets
    own = np.array([_cell_geometry(cells, int(i)) for i in out] + [None], dtype=object)[:-1]
    if water is not reg.geom:
        own = shapely.intersection(own, water)  # None stays None
    where = np.where(shapely.is_missing(own) | shapely.is_empty(own), water, own)
    lines = shapely.shortest_line(where, shapely.points(centroids[out]))
    targets[out] = shapely.get_coordinates(lines)[0::2]
    return targets


def _flat_exterior(cells: _Cells, n: int) -> tuple[FloatArray, IntArray, IntArray]:
    """Partition.flat_cells of the distinct sites' cells: the exterior rings in site order (stable: each
    site's in ring order, as _ring_tuples lists them) gathered from the vertex buffer."""
    if cells.runs and cells.ring_site.tolist() == list(range(n)):
        # a ring per cell, in order, and nothing else in the buffer (convex regions): the buffer itself
        # (numpy calls on tiny arrays cost more than the views at small N: ~1 us each)
        return cells.verts, cells.ring_len.astype(np.int64, copy=False), np.ones(n, dtype=np.int64)
    ext = np.flatnonzero(cells.ring_exterior)
    order = ext[np.argsort(cells.ring_site[ext], kind="stable")]
    starts, lens = cells.ring_start[order], cells.ring_len[order].astype(np.int64)
    counts = np.bincount(cells.ring_site[order], minlength=n).astype(np.int64)
    offsets = np.cumsum(lens) - lens
    return cells.verts[np.repeat(starts - offsets, lens) + np.arange(int(lens.sum()))], lens, counts


def _ring_tuples(cells: _Cells, n: int) -> tuple[list[tuple[FloatArray, ...]], list[tuple[FloatArray, ...]]]:
    """Per distinct site, its exterior rings and its interior rings as read-only views of the vertices."""
    verts = cells.verts
    verts.flags.writeable = False
    starts, ends = cells.ring_start.tolist(), (cells.ring_start + cells.ring_len).tolist()
    ring_site, exterior = cells.ring_site.tolist(), cells.ring_exterior.tolist()
    if len(ring_site) == n and all(exterior) and ring_site == list(range(n)):  # a ring per cell, in order
        return [(verts[a:b],) for a, b in zip(starts, ends, strict=True)], [()] * n
    if all(exterior) and len(set(ring_site)) == len(ring_site):  # one ring per cell (convex regions)
        rings: list[tuple[FloatArray, ...]] = [()] * n
        for a, b, si in zip(starts, ends, ring_site, strict=True):
            rings[si] = (verts[a:b],)
        return rings, [()] * n
    outer: list[list[FloatArray]] = [[] for _ in range(n)]
    inner: list[list[FloatArray]] = [[] for _ in range(n)]
    for a, b, si, ext in zip(starts, ends, ring_site, exterior, strict=True):
        (outer if ext else inner)[si].append(verts[a:b])
    return [tuple(x) for x in outer], [tuple(x) for x in inner]


def partition(
    positions: npt.ArrayLike, region: shapely.Polygon, density: Density, *, clearance_m: float = 0.0
) -> Partition:
    """Voronoi partition of the water `region` among the sites `positions` (N, 2) under `density` (eq. (3)).

    The region is a polygon, convex or not, with or without holes (islands). Cells are clipped to it; every
    piece of a cell is kept, and a cell may enclose an island. Masses, centroids and costs are exact
    boundary integrals over all rings of the clipped cells, hole rings included (they run clockwise, so
    they subtract): polygon formulas for a uniform density, Gauss-Legendre rules on closed-form
    antiderivatives for a Gaussian mixture. Coincident sites share a cell and split its mass and cost
    equally. `targets` keep `clearance_m` (>= 0, in m) from land.
    """
    clearance_m = float(clearance_m)
    if not (math.isfinite(clearance_m) and clearance_m >= 0.0):
        raise ValueError("clearance_m: must be finite and >= 0")
    pts = np.array(positions, dtype=np.float64)
    if pts.size == 0:
        return _empty_partition()
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"positions: expected shape (N, 2), got {pts.shape}")
    xs, ys = pts[:, 0], pts[:, 1]  # per column: far faster than reductions along axis 0 of (N, 2)
    x0, y0, x1, y1 = float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())  # NaN propagates
    if not (math.isfinite(x0) and math.isfinite(y0) and math.isfinite(x1) and math.isfinite(y1)):
        raise ValueError("positions: values must be finite")
    reg = _region(region)
    bx0, by0, bx1, by1 = reg.bounds_key
    x0, y0, x1, y1 = min(x0, bx0), min(y0, by0), max(x1, bx1), max(y1, by1)
    centre, half_diag = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)]), 0.5 * float(np.hypot(x1 - x0, y1 - y0))
    region_size = reg.size

    reps, group, tri = _distinct_sites(pts, MERGE_TOL_REL * region_size, centre, half_diag)
    sites = pts[reps]
    n = reps.size
    cells = _voronoi_cells(sites, tri, reg, VERTEX_TOL_REL * half_diag)
    mom = _moments(cells, sites, density, reg)
    centroids = _centroids(mom, sites, reg.geom)
    targets = _targets(centroids, cells, reg, _shrunk(reg, clearance_m))
    cells.verts.flags.writeable = False  # the rings are views of it

    # Back to the input sites: members of a group share the cell and split its integrals equally; the
    # cost moves to each member's own position, J_p = J_r + 2 (r - p).S_r + |r - p|^2 M, |r - p| <= tol.
    if n == pts.shape[0]:  # no coincident sites

        def rings() -> tuple[tuple[tuple[FloatArray, ...], ...], tuple[tuple[FloatArray, ...], ...]]:
            outer, inner = _ring_tuples(cells, n)
            return tuple(outer), tuple(inner)

        return _LazyRings(rings, n, centroids, targets, mom.mass, mom.second, float(mom.second.sum()),
                          lambda: _flat_exterior(cells, n))
    cell_rings, holes = _ring_tuples(cells, n)
    local = np.empty(pts.shape[0], dtype=np.intp)
    local[reps] = np.arange(n)
    gi = local[group]
    mult = np.bincount(gi, minlength=n).astype(np.float64)[gi]
    shift = sites[gi] - pts
    costs = mom.second[gi] + 2.0 * np.einsum("ij,ij->i", shift, mom.first[gi])
    costs = (costs + np.einsum("ij,ij->i", shift, shift) * mom.mass[gi]) / mult
    gl = gi.tolist()
    return Partition(
        cells=tuple(cell_rings[g] for g in gl),
        holes=tuple(holes[g] for g in gl),
        centroids=centroids[gi],
        targets=targets[gi],
        masses=mom.mass[gi] / mult,
        costs=costs,
        H=float(costs.sum()),
    )
