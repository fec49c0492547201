"""What the 3D view draws, computed from stream frames without viser: colours, meshes, the density image,
and `SceneFrame` (one frame's arrays, computed once per run and shared by every tab watching it)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from rsv_engine.control.modes import MARGIN_COLORS, MARGIN_DANGER_MV, MARGIN_WARN_MV
from rsv_engine.mission.scenario import DensitySpec
from server.display import vehicle_color

__all__ = [
    "SceneFrame",
    "battery_colors",
    "box_mesh",
    "circle_segments",
    "density_grid",
    "diamond_mesh",
    "heat_image",
    "hull_mesh",
    "ring_segments",
    "vehicle_color",
    "yaw_quaternions",
]

# Energy margin h_en thresholds for the battery bar colour (mV): red at or below the return trigger region,
# amber while the margin is thin.
H_EN_AMBER_MV = MARGIN_WARN_MV
H_EN_RED_MV = MARGIN_DANGER_MV


def _rgb(hex_color: str) -> tuple[int, int, int]:
    return int(hex_color[1:3], 16), int(hex_color[3:5], 16), int(hex_color[5:7], 16)


GREEN, AMBER, RED = _rgb(MARGIN_COLORS["ok"]), _rgb(MARGIN_COLORS["warn"]), _rgb(MARGIN_COLORS["danger"])

BOAT_LENGTH_PER_EXTENT = 22.0  # drawn boat length = area extent / this (true size would be invisible)
HEATMAP_PX = 192  # samples along the longer side of the density image
WATER_LOW = np.array([9, 30, 56], dtype=float)  # deep navy
WATER_MID = np.array([18, 112, 140], dtype=float)  # teal
WATER_HIGH = np.array([255, 196, 92], dtype=float)  # warm sand: hot spots
LAND = np.array([5, 12, 22], dtype=float)  # outside the region

def battery_colors(h_en: npt.NDArray[np.floating]) -> npt.NDArray[np.uint8]:
    """Bar colours (N, 3) from the energy margins h_en (N,) in mV: green, amber, red."""
    out = np.empty((len(h_en), 3), dtype=np.uint8)
    out[:] = GREEN
    out[h_en < H_EN_AMBER_MV] = AMBER
    out[h_en <= H_EN_RED_MV] = RED
    return out


def yaw_quaternions(psi: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
    """Quaternions wxyz (N, 4) of rotations by psi (N,) rad about +z."""
    q = np.zeros((len(psi), 4), dtype=np.float32)
    q[:, 0] = np.cos(psi / 2)
    q[:, 3] = np.sin(psi / 2)
    return q


def density_grid(
    spec: DensitySpec, bounds: tuple[float, float, float, float], nx: int, ny: int
) -> npt.NDArray[np.float64]:
    """phi sampled on an (ny, nx) grid over bounds (xmin, ymin, xmax, ymax); row 0 is ymin."""
    xmin, ymin, xmax, ymax = bounds
    try:
        from rsv_engine.world.density import build_density  # the engine's own evaluation when it exists

        return np.asarray(build_density(spec).grid(xmin, xmax, ymin, ymax, nx, ny), dtype=float).reshape(ny, nx)
    except (ImportError, AttributeError):
        pass
    x = np.linspace(xmin, xmax, nx)[None, :]
    y = np.linspace(ymin, ymax, ny)[:, None]
    phi = np.full((ny, nx), spec.floor, dtype=float)
    for c in spec.components:
        phi += c.weight * np.exp(-0.5 * ((x - c.mean[0]) / c.sigma[0]) ** 2 - 0.5 * ((y - c.mean[1]) / c.sigma[1]) ** 2)
    return phi


def heat_image(phi: npt.NDArray[np.floating], inside: npt.NDArray[np.bool_]) -> npt.NDArray[np.uint8]:
    """RGB image (ny, nx, 3) of phi (row 0 = smallest y, as viser maps it), dark outside the region."""
    lo, hi = float(phi[inside].min()) if inside.any() else 0.0, float(phi.max())
    s = (phi - lo) / (hi - lo) if hi - lo > 1e-12 else np.zeros_like(phi)
    s = np.clip(s, 0.0, 1.0)[..., None]
    low_half = WATER_LOW + (WATER_MID - WATER_LOW) * np.clip(2 * s, 0, 1)
    rgb = np.where(s < 0.5, low_half, WATER_MID + (WATER_HIGH - WATER_MID) * np.clip(2 * s - 1, 0, 1))
    rgb = np.where(inside[..., None], rgb, LAND)
    return np.ascontiguousarray(rgb.astype(np.uint8))


# --- meshes (unit sizes; scaled by the scene's boat length) ------------------------------------------------


def hull_mesh() -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """A small boat (length 1 along +x, bow at +x): deck outline, narrower keel, and a cabin."""
    deck = [(-0.5, -0.2), (0.1, -0.22), (0.32, -0.15), (0.5, 0.0), (0.32, 0.15), (0.1, 0.22), (-0.5, 0.2)]
    keel = [(-0.46, -0.12), (0.1, -0.14), (0.3, -0.08), (0.44, 0.0), (0.3, 0.08), (0.1, 0.14), (-0.46, 0.12)]
    k = len(deck)
    verts = [(x, y, 0.22) for x, y in deck] + [(x, y, 0.0) for x, y in keel]
    faces: list[tuple[int, int, int]] = []
    for i in range(1, k - 1):
        faces.append((0, i, i + 1))  # deck, facing +z
        faces.append((k, k + i + 1, k + i))  # bottom, facing -z
    for i in range(k):
        j = (i + 1) % k
        faces.append((i, k + i, k + j))
        faces.append((i, k + j, j))
    # Cabin: a box on the aft half of the deck.
    base = len(verts)
    cabin_v, cabin_f = box_mesh(-0.3, 0.05, -0.11, 0.11, 0.22, 0.38)
    verts += [tuple(v) for v in cabin_v.tolist()]
    faces += [tuple(f) for f in (cabin_f + base).tolist()]
    return np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.uint32)


_BOX_FACES = (
    (0, 2, 1),
    (0, 3, 2),
    (4, 5, 6),
    (4, 6, 7),
    (0, 1, 5),
    (0, 5, 4),
    (1, 2, 6),
    (1, 6, 5),
    (2, 3, 7),
    (2, 7, 6),
    (3, 0, 4),
    (3, 4, 7),
)


def box_mesh(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box as (vertices (8, 3), faces (12, 3))."""
    v = [
        (x0, y0, z0),
        (x1, y0, z0),
        (x1, y1, z0),
        (x0, y1, z0),
        (x0, y0, z1),
        (x1, y0, z1),
        (x1, y1, z1),
        (x0, y1, z1),
    ]
    return np.asarray(v, dtype=np.float32), np.asarray(_BOX_FACES, dtype=np.uint32)


def diamond_mesh() -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """An octahedron of radius 0.5 (centroid marker)."""
    v = np.array([(0.5, 0, 0), (-0.5, 0, 0), (0, 0.5, 0), (0, -0.5, 0), (0, 0, 0.5), (0, 0, -0.5)], dtype=np.float32)
    f = np.array(
        [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)],
        dtype=np.uint32,
    )
    return v, f


def circle_segments(
    centers: npt.NDArray[np.floating], radii: npt.NDArray[np.floating], n: int = 48, z: float = 0.05
) -> npt.NDArray[np.float32]:
    """Line segments (K*n, 2, 3) drawing circles of radii (K,) around centers (K, 2)."""
    a = np.linspace(0.0, 2 * math.pi, n + 1)
    ring = np.stack([np.cos(a), np.sin(a)], axis=-1)  # (n+1, 2)
    pts = centers[:, None, :] + radii[:, None, None] * ring[None]  # (K, n+1, 2)
    seg = np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 2)
    return np.concatenate([seg, np.full(seg.shape[:2] + (1,), z)], axis=-1).astype(np.float32)


def ring_segments(cells: Sequence[dict[str, Any]], z: float = 0.08) -> npt.NDArray[np.float32]:
    """Line segments (M, 2, 3) of every ring of every Voronoi cell (each ring closed)."""
    parts: list[np.ndarray] = []
    for cell in cells:
        for ring in cell.get("rings", ()):
            r = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
            if len(r) < 2:
                continue
            if not np.array_equal(r[0], r[-1]):
                r = np.vstack([r, r[:1]])
            parts.append(np.stack([r[:-1], r[1:]], axis=1))
    if not parts:
        return np.zeros((1, 2, 3), dtype=np.float32) + np.float32(-1e3)  # one hidden, degenerate segment
    seg = np.concatenate(parts)
    return np.concatenate([seg, np.full(seg.shape[:2] + (1,), z)], axis=-1).astype(np.float32)


@dataclass
class SceneFrame:
    """The arrays the scene needs from one stream frame (N vehicles, K stations)."""

    seq: int
    t_s: float
    status: str
    H: float
    ids: list[str]
    modes: list[str]
    xy: npt.NDArray[np.float64]  # (N, 2) positions
    wxyz: npt.NDArray[np.float32]  # (N, 4) hull orientations (psi_b about +z)
    energy_frac: npt.NDArray[np.float64]  # (N,) (E - E_min) / (E_max - E_min), clipped to [0, 1]
    E: npt.NDArray[np.float64]  # (N,) mV
    bar_colors: npt.NDArray[np.uint8]  # (N, 3)
    centroids: npt.NDArray[np.float64]  # (N, 2)
    edges: npt.NDArray[np.float32]  # (M, 2, 3) Voronoi cell edges
    station_ids: list[str]
    station_xy: npt.NDArray[np.float64]  # (K, 2)
    station_r: npt.NDArray[np.float64]  # (K,)
    density: DensitySpec
    density_key: str
    edits: list[dict[str, Any]] = field(default_factory=list)
    n_edits: int = 0
    H0: float | None = None  # the run's first coverage cost (the 100 % of the page's H)

    @classmethod
    def from_frame(cls, frame: dict[str, Any], seq: int) -> SceneFrame:
        """Convert a stream frame (docs/ARCHITECTURE.md) to arrays."""
        vs = frame.get("vehicles") or []
        n = len(vs)
        xy = np.array([(v["x"], v["y"]) for v in vs], dtype=float).reshape(n, 2)
        psi = np.array([v.get("psi_b", 0.0) for v in vs], dtype=float)
        E = np.array([v.get("E", 0.0) for v in vs], dtype=float)
        h_en = np.array([v.get("h_en", 0.0) for v in vs], dtype=float)
        bat = frame.get("battery") or {}
        e_min, e_max = float(bat.get("e_min_mv", 3000.0)), float(bat.get("e_max_mv", 4200.0))
        cmap = {c["id"]: c["p"] for c in frame.get("centroids") or []}
        cen = np.array([cmap.get(v["id"], v.get("target", (v["x"], v["y"]))) for v in vs], dtype=float).reshape(n, 2)
        st = frame.get("stations") or []
        dens = frame.get("density") or {"kind": "uniform"}
        return cls(
            seq=seq,
            t_s=float(frame.get("t_s", 0.0)),
            status=str(frame.get("status", "")),
            H=float(frame.get("H") or 0.0),
            H0=float(frame["H0"]) if isinstance(frame.get("H0"), int | float) else None,
            ids=[str(v["id"]) for v in vs],
            modes=[str(v.get("mode", "")) for v in vs],
            xy=xy,
            wxyz=yaw_quaternions(psi),
            energy_frac=np.clip((E - e_min) / max(e_max - e_min, 1e-9), 0.0, 1.0),
            E=E,
            bar_colors=battery_colors(h_en),
            centroids=cen,
            edges=ring_segments(frame.get("cells") or []),
            station_ids=[str(s["id"]) for s in st],
            station_xy=np.array([s["position"] for s in st], dtype=float).reshape(len(st), 2),
            station_r=np.array([s.get("radius_m", 1.0) for s in st], dtype=float),
            density=DensitySpec.model_validate(dens),
            density_key=repr(sorted(dens.items())) if isinstance(dens, dict) else repr(dens),
            edits=list(frame.get("edits") or []),
            n_edits=int(frame.get("n_edits") or 0),
        )

