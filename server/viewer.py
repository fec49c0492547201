"""Live 3D view of the fleet (viser): one scene per browser tab, fed by the run manager's stream frames."""

from __future__ import annotations

import asyncio
import colorsys
import contextlib
import json
import logging
import math
import secrets
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import viser
from shapely import contains_xy
from shapely.geometry import Point, Polygon

from rsv_engine.control.modes import MARGIN_DANGER_MV, MARGIN_WARN_MV
from rsv_engine.mission.edits import EditError, GainsPatch, ParamEdit, StationEdit
from rsv_engine.mission.scenario import DensitySpec, GaussianSpec

__all__ = [
    "PROXY_TOKEN_HEADER",
    "FleetViewer",
    "SceneFrame",
    "battery_colors",
    "density_grid",
    "vehicle_color",
]

log = logging.getLogger(__name__)

# A tab that closes between a tick's start and its end gets a few updates viser can no longer deliver.
warnings.filterwarnings("ignore", message="Queued a .* on a closed connection", category=UserWarning)

PROXY_TOKEN_HEADER = "x-rsv-viewer-token"  # added by the /viser/ proxy; viser refuses websockets without it
CLOSE_POLICY = 1008

# Rates. Boats, bars, edges follow the stream at UPDATE_HZ; labels are slow in viser (~18 us each) and
# trails are the heaviest payload, so both refresh at a lower rate.
UPDATE_HZ = 20.0  # Hz, scene pushes per client
LABEL_HZ = 4.0  # Hz
TRAIL_HZ = 4.0  # Hz
RUNS_REFRESH_S = 2.0  # s, run selector refresh period
TRAIL_MAX_SAMPLES = 400  # per vehicle, at TRAIL_HZ of wall time
DEFAULT_TRAIL_S = 20.0  # s of wall time shown by default
LABELS_DEFAULT_MAX_N = 40  # labels start hidden for larger fleets

# Energy margin h_en thresholds for the battery bar colour (mV): red at or below the return trigger region,
# amber while the margin is thin.
H_EN_AMBER_MV = MARGIN_WARN_MV
H_EN_RED_MV = MARGIN_DANGER_MV
GREEN = (46, 204, 113)
AMBER = (255, 179, 0)
RED = (231, 76, 60)

BOAT_LENGTH_PER_EXTENT = 22.0  # drawn boat length = area extent / this (true size would be invisible)
HEATMAP_PX = 192  # samples along the longer side of the density image
WATER_LOW = np.array([9, 30, 56], dtype=float)  # deep navy
WATER_MID = np.array([18, 112, 140], dtype=float)  # teal
WATER_HIGH = np.array([255, 196, 92], dtype=float)  # warm sand: hot spots
LAND = np.array([5, 12, 22], dtype=float)  # outside the region

PALETTE: tuple[tuple[int, int, int], ...] = (
    (255, 112, 67),
    (41, 182, 246),
    (255, 213, 79),
    (171, 71, 188),
    (102, 187, 106),
    (236, 64, 122),
    (38, 198, 218),
    (255, 167, 38),
    (126, 87, 194),
    (212, 225, 87),
    (239, 83, 80),
    (77, 208, 225),
)

GAIN_SLIDERS: tuple[tuple[str, str, float, float, float], ...] = (
    # (group, name, min, max, step)
    ("guidance", "k_q_m_per_s", 0.1, 5.0, 0.1),
    ("guidance", "delta_q_m", 0.1, 10.0, 0.1),
    ("guidance", "k_r_rad_per_s", 0.05, 3.0, 0.05),
    ("barrier", "alpha_per_s", 0.05, 5.0, 0.05),
    ("barrier", "trigger_mv", 0.0, 100.0, 1.0),
)


def vehicle_color(i: int) -> tuple[int, int, int]:
    """Colour of the i-th vehicle; the dashboard's `vehicleColor` in app.js gives the same one."""
    if i < len(PALETTE):
        return PALETTE[i]
    r, g, b = colorsys.hls_to_rgb(((i * 137.508) % 360) / 360, 0.6, 0.65)
    return (round(r * 255), round(g * 255), round(b * 255))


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


# --- per-frame geometry, computed once per run and shared by every tab watching it -------------------------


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


def _field(obj: Any, name: str, default: Any = None) -> Any:
    """Attribute or key `name` of a RunPublic-like object."""
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


class _RunFeed:
    """One run's frames: the subscription (its callback only stores the frame) and shared derived state."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self.frame: dict[str, Any] | None = None
        self.seq = 0
        self.unsubscribe: Callable[[], None] | None = None
        self.watchers = 0
        self.scene: SceneFrame | None = None
        self.region: npt.NDArray[np.float64] | None = None  # (V, 2)
        self.trail: deque[npt.NDArray[np.float64]] = deque(maxlen=TRAIL_MAX_SAMPLES)
        self.trail_time = 0.0
        self.heat: tuple[str, npt.NDArray[np.uint8]] | None = None
        self.scenario: dict[str, Any] | None = None

    def on_frame(self, frame: dict[str, Any]) -> None:
        """Subscriber callback (simulation thread): keep the newest frame, nothing else."""
        self.frame = frame
        self.seq += 1

    def refresh(self) -> SceneFrame | None:
        """The SceneFrame of the newest frame (converted once per frame)."""
        frame, seq = self.frame, self.seq
        if frame is None:
            return None
        if self.scene is None or self.scene.seq != seq:
            self.scene = SceneFrame.from_frame(frame, seq)
        return self.scene


@dataclass
class _Handles:
    """Scene nodes of one tab for one run."""

    n: int
    boats: Any
    bars: Any
    bar_frames: Any
    centroids: Any
    edges: Any
    trails: Any
    links: Any
    rings: Any
    chargers: Any
    outline: Any
    heat: Any | None = None
    heat_key: str = ""
    labels: list[Any] = field(default_factory=list)
    controls: dict[str, Any] = field(default_factory=dict)
    station_key: tuple[Any, ...] = ()
    water: list[Any] = field(default_factory=list)  # islands and the clearance line (static)
    paths: Any | None = None  # planned paths (dynamic)


class _ClientView:
    """One browser tab: its run, its GUI and its scene nodes."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self.client = client
        self.run_id: str | None = None
        self.lock = threading.RLock()
        self.handles: _Handles | None = None
        self.pushed_seq = -1
        self.last_label = 0.0
        self.last_trail = 0.0
        self.trail_s = DEFAULT_TRAIL_S
        self.labels_on: bool | None = None
        self.drag_stations = True
        self.click_adds = True
        self.gui: dict[str, Any] = {}
        self.run_labels: dict[str, str] = {}
        self.scale = 1.0  # boat length in m
        self.dragging: set[str] = set()
        self.components: list[GaussianSpec] = []
        self.last_status = ""
        self.camera_set_for: str | None = None
        self.speed_known: float | None = None  # the run's speed as last seen or set
        self.gains_known: dict[str, float] = {}  # "group.name" -> value as last seen or set


class FleetViewer:
    """A viser server showing the runs of `manager`; `start()` binds host/port, `stop()` shuts it down."""

    def __init__(
        self, manager: Any, *, host: str = "127.0.0.1", port: int = 8080, update_hz: float = UPDATE_HZ,
        require_proxy_token: bool = True,
    ) -> None:
        # require_proxy_token=False only for a viewer embedded without the API in front of it (a measurement of
        # the viewer alone): browsers send no custom header on a websocket handshake, so a tab opened on the
        # viser port itself cannot carry the token. The service always requires it.
        self.require_proxy_token = require_proxy_token
        self.manager = manager
        self.host = host
        self.port = port
        self.update_hz = update_hz
        self.server: viser.ViserServer | None = None
        self._views: dict[int, _ClientView] = {}
        self._feeds: dict[str, _RunFeed] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_runs_refresh = 0.0
        self.tick_times_ms: deque[float] = deque(maxlen=200)  # wall time of the last update ticks
        self.tick_cpu_ms: deque[float] = deque(maxlen=200)  # CPU time of the update thread in those ticks
        # viser has no authentication of its own: it listens on loopback and serves only connections that carry
        # this token, which the API's /viser/ proxy adds after its key and Origin checks (server/api/routes/viewer.py).
        self.proxy_token = secrets.token_urlsafe(32)

    # --- lifecycle -----------------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the viser server (own thread) and the scene update thread; raises if the port is taken."""
        if self.server is not None:
            return
        server = viser.ViserServer(host=self.host, port=self.port, label="RSV coverage", verbose=False)
        if self.port and server.get_port() != self.port:
            actual = server.get_port()
            server.stop()
            raise OSError(f"viser port {self.port} is busy (viser picked {actual})")
        self.server = server
        if self.require_proxy_token:
            self._install_gate(server)
        server.gui.configure_theme(
            dark_mode=True,
            control_width="medium",
            show_logo=False,
            show_share_button=False,
            brand_color=(38, 198, 218),
        )
        with contextlib.suppress(AttributeError):  # viser >= 1.1: the panel placement API
            server.gui.main_panel.dock_right()
        server.scene.set_up_direction("+z")
        # No HDRI: under software WebGL its first render takes ~10 s, and it washes the vehicle colours out.
        server.scene.configure_environment_map(hdri=None)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="fleet-viewer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the update thread, drop the subscriptions and stop the viser server."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        with self._lock:
            for feed in self._feeds.values():
                if feed.unsubscribe is not None:
                    with contextlib.suppress(Exception):
                        feed.unsubscribe()
            self._feeds.clear()
            self._views.clear()
        if self.server is not None:
            self.server.stop()
            self.server = None

    def _install_gate(self, server: viser.ViserServer) -> None:
        """Close, before viser sends it anything, every websocket that did not come through the API's proxy."""
        # [reading] viser has no handshake hook; its websocket server runs connect callbacks in order, after
        # the upgrade and before the first message, so a callback put first can close a foreign connection.
        # tests/server/test_viewer_proxy.py fails if a viser upgrade changes that.
        ws_server = server._websock_server  # type: ignore[attr-defined]
        token = self.proxy_token

        async def gate(conn: Any) -> None:
            connection = ws_server._live_connections.get(conn.client_id)
            request = getattr(connection, "request", None)
            given = request.headers.get(PROXY_TOKEN_HEADER, "") if request is not None else ""
            if not secrets.compare_digest(given.encode(), token.encode()) and connection is not None:
                await connection.close(CLOSE_POLICY, "connect through the API's /viser/ path")

        ws_server._client_connect_cb.insert(0, gate)
        # viser was already listening while the gate went in: close whatever connected in that window.
        loop = ws_server._background_event_loop
        for connection in list(ws_server._live_connections.values()):
            with contextlib.suppress(Exception):
                asyncio.run_coroutine_threadsafe(connection.close(CLOSE_POLICY, "gate"), loop).result(2.0)

    def get_port(self) -> int:
        """The port viser listens on."""
        return self.server.get_port() if self.server is not None else self.port

    # --- runs and subscriptions ---------------------------------------------------------------------------

    def _run_ids(self) -> list[tuple[str, str]]:
        """(run_id, label) for every run the manager knows, in its order (newest first)."""
        out: list[tuple[str, str]] = []
        try:
            runs = list(self.manager.list_runs())
        except Exception:  # the manager may be shutting down
            log.exception("list_runs failed")
            return out
        for run in runs:
            rid = str(_field(run, "id", _field(run, "run_id", "")))
            name = _field(run, "name") or _field(run, "preset") or _field(run, "scenario_name") or "run"
            if rid:
                out.append((rid, f"{name} · {rid[:8]}"))
        return out

    def _attach(self, view: _ClientView, run_id: str | None) -> None:
        """Point a tab at a run (or at none), subscribing on first use."""
        with self._lock:
            if view.run_id == run_id:
                return
            self._detach(view)
            view.run_id = run_id
            view.pushed_seq = -1
            view.camera_set_for = None
            if run_id is None:
                return
            feed = self._feeds.get(run_id)
            if feed is None:
                feed = self._feeds[run_id] = _RunFeed(run_id)
                try:
                    first = self.manager.latest_frame(run_id)
                    if first is not None:
                        feed.on_frame(first)
                    feed.unsubscribe = self.manager.subscribe(run_id, feed.on_frame)
                except Exception as exc:  # unknown or deleted run
                    log.warning("cannot watch run %s: %s", run_id, exc)
                feed.scenario = self._scenario_of(run_id)
                feed.region = self._region_of(run_id, feed.scenario)
            feed.watchers += 1
            scenario = feed.scenario
        self._sync_controls(view, run_id, scenario)

    def _detach(self, view: _ClientView) -> None:
        with self._lock:
            self._clear_scene(view)
            rid, view.run_id = view.run_id, None
            feed = self._feeds.get(rid) if rid else None
            if feed is None:
                return
            feed.watchers -= 1
            if feed.watchers <= 0:
                if feed.unsubscribe is not None:
                    with contextlib.suppress(Exception):
                        feed.unsubscribe()
                del self._feeds[feed.run_id]

    def _scenario_of(self, run_id: str) -> dict[str, Any] | None:
        """The scenario (JSON-ready) a run started from, if the manager exposes it."""
        getters: list[Callable[[], Any]] = [
            lambda: _field(self.manager.get(run_id), "scenario"),
            lambda: self.manager.registry.get(run_id).scenario,  # the service's registry keeps it
            lambda: self.manager.scenario(run_id),
        ]
        for get in getters:
            with contextlib.suppress(Exception):
                scen = get()
                if scen is not None:
                    return scen.model_dump(mode="json") if hasattr(scen, "model_dump") else dict(scen)
        return None

    def _region_of(self, run_id: str, scenario: dict[str, Any] | None) -> npt.NDArray[np.float64] | None:
        """The region polygon (V, 2) of a run: from its frames if they carry it, else from its scenario."""
        frame = None
        with contextlib.suppress(Exception):
            frame = self.manager.latest_frame(run_id)
        for c in ((frame or {}).get("region"), (scenario or {}).get("region")):
            if isinstance(c, dict):  # {exterior, holes}: the outline is the exterior (islands: _draw_water)
                c = c.get("exterior")
            if c is not None:
                with contextlib.suppress(Exception):
                    arr = np.asarray(c, dtype=float).reshape(-1, 2)
                    if len(arr) >= 3:
                        return arr
        return None

    def _sync_controls(self, view: _ClientView, run_id: str, scenario: dict[str, Any] | None) -> None:
        """Show the run's current speed and gains in the tab's sliders (without sending anything)."""
        g = view.gui
        with contextlib.suppress(Exception):
            speed = float(_field(self.manager.get(run_id), "speed"))
            view.speed_known = speed
            g["speed"].value = min(max(speed, 0.0), 20.0)
        gains = (scenario or {}).get("gains") or {}
        for group, name, lo, hi, _step in GAIN_SLIDERS:
            value = (gains.get(group) or {}).get(name)
            if value is None:
                continue
            view.gains_known[f"{group}.{name}"] = float(value)
            g[f"{group}.{name}"].value = min(max(float(value), lo), hi)

    # --- GUI -----------------------------------------------------------------------------------------------

    def _requested_run(self, client: viser.ClientHandle) -> str | None:
        """The run named in the websocket path (`ws://host:port/run/<id>`, used by the dashboard iframe)."""
        with contextlib.suppress(Exception):
            # viser keeps the handshake request on its (private) connection object; absent -> no preference.
            conn = self.server._websock_server._live_connections[client.client_id]  # type: ignore[union-attr]
            path = str(conn.request.path).partition("?")[0]
            parts = [p for p in path.split("/") if p]
            if len(parts) >= 2 and parts[0] == "run":
                return parts[1]
        return None

    def _on_connect(self, client: viser.ClientHandle) -> None:
        view = _ClientView(client)
        client.scene.set_up_direction("+z")
        self._build_gui(view)
        runs = self._run_ids()
        wanted = self._requested_run(client)
        ids = [r for r, _ in runs]
        run_id = wanted if wanted in ids else (ids[0] if ids else None)
        self._set_run_options(view, runs, run_id)
        self._attach(view, run_id)
        with self._lock:  # only now visible to the update thread
            self._views[client.client_id] = view

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self._views.pop(client.client_id, None)
            if view is not None:
                view.handles = None  # the client is gone: nothing to remove on its side
                self._detach(view)

    def _build_gui(self, view: _ClientView) -> None:
        gui = view.client.gui
        g = view.gui
        with gui.add_folder("Run", order=0):
            g["run"] = gui.add_dropdown("Run", ["(no runs)"], initial_value="(no runs)", hint="Run shown in this tab")
            g["status"] = gui.add_markdown("_waiting for a run_")
            g["play"] = gui.add_button_group("Playback", ["Pause", "Resume"])
            g["speed"] = gui.add_slider("Speed (x real time)", 0.0, 20.0, 0.5, 1.0, hint="0 = as fast as possible")
        with gui.add_folder("Gains", order=1, expand_by_default=False):
            for group, name, lo, hi, step in GAIN_SLIDERS:
                key = f"{group}.{name}"
                g[key] = gui.add_slider(name, lo, hi, step, lo, hint=f"gains.{key}")
            g["gains_apply"] = gui.add_button("Apply gains", icon=viser.Icon.CHECK)
        with gui.add_folder("Density", order=2):
            g["click_adds"] = gui.add_checkbox("Click water adds hotspot", True)
            g["weight"] = gui.add_slider("Hotspot weight", 0.1, 20.0, 0.1, 4.0)
            g["spread"] = gui.add_slider("Hotspot spread (m)", 1.0, 100.0, 0.5, 10.0)
            g["hotspot"] = gui.add_dropdown("Hotspot", ["(none)"], initial_value="(none)")
            g["hot_apply"] = gui.add_button("Set weight/spread of selected")
            g["hot_remove"] = gui.add_button("Remove selected", color="red", icon=viser.Icon.TRASH)
        with gui.add_folder("View", order=3, expand_by_default=False):
            g["trail"] = gui.add_slider("Trail (s)", 0.0, TRAIL_MAX_SAMPLES / TRAIL_HZ, 1.0, DEFAULT_TRAIL_S)
            g["labels"] = gui.add_checkbox("Labels", True)
            g["drag"] = gui.add_checkbox("Drag stations", True)
            g["reset_cam"] = gui.add_button("Reset camera", icon=viser.Icon.HOME)
        g["last_edit"] = gui.add_markdown("", order=4)

        @g["run"].on_update
        def _(_: Any) -> None:
            rid = view.run_labels.get(g["run"].value)
            if rid is not None and rid != view.run_id:
                self._attach(view, rid)

        @g["play"].on_click
        def _(event: Any) -> None:
            rid = view.run_id
            if rid is None:
                return
            try:
                (self.manager.pause if event.target.value == "Pause" else self.manager.resume)(rid)
            except Exception as exc:
                self._notify_error(view, "Playback", _error_text(exc))

        @g["speed"].on_update
        def _(_: Any) -> None:
            speed = float(g["speed"].value)
            if view.speed_known is None or abs(speed - view.speed_known) > 1e-9:  # not our own sync
                view.speed_known = speed
                self._submit(view, ParamEdit(speed=speed))

        @g["gains_apply"].on_click
        def _(_: Any) -> None:
            patch: dict[str, dict[str, float]] = {}
            changed: dict[str, float] = {}
            for group, name, *_rest in GAIN_SLIDERS:
                key = f"{group}.{name}"
                value = float(g[key].value)
                if key not in view.gains_known or abs(value - view.gains_known[key]) > 1e-12:
                    patch.setdefault(group, {})[name] = value
                    changed[key] = value
            if not patch:
                self._notify_error(view, "Gains", "no gain changed")
                return
            if self._submit(view, ParamEdit(gains=GainsPatch.model_validate(patch))):
                view.gains_known.update(changed)

        @g["click_adds"].on_update
        def _(_: Any) -> None:
            view.click_adds = bool(g["click_adds"].value)

        @g["hot_apply"].on_click
        def _(_: Any) -> None:
            k = self._selected_hotspot(view)
            if k is None:
                return
            old = view.components[k]
            s = float(g["spread"].value)
            new = GaussianSpec(mean=old.mean, sigma=(s, s), weight=float(g["weight"].value))
            self._submit(view, ParamEdit(remove_gaussians=[k], add_gaussians=[new]))

        @g["hot_remove"].on_click
        def _(_: Any) -> None:
            k = self._selected_hotspot(view)
            if k is not None:
                self._submit(view, ParamEdit(remove_gaussians=[k]))

        @g["trail"].on_update
        def _(_: Any) -> None:
            view.trail_s = float(g["trail"].value)
            view.last_trail = 0.0

        @g["labels"].on_update
        def _(_: Any) -> None:
            view.labels_on = bool(g["labels"].value)
            view.last_label = 0.0

        @g["drag"].on_update
        def _(_: Any) -> None:
            view.drag_stations = bool(g["drag"].value)
            with view.lock:
                if view.handles is not None:
                    for c in view.handles.controls.values():
                        c.visible = view.drag_stations

        @g["reset_cam"].on_click
        def _(_: Any) -> None:
            view.camera_set_for = None

        @view.client.scene.on_click()
        def _(event: Any) -> None:
            self._on_scene_click(view, event)

    def _set_run_options(self, view: _ClientView, runs: list[tuple[str, str]], selected: str | None) -> None:
        labels = {label: rid for rid, label in runs}
        if labels == view.run_labels:
            return
        view.run_labels = labels
        dd = view.gui["run"]
        options = list(labels) or ["(no runs)"]
        sel_label = next((lab for lab, rid in labels.items() if rid == selected), options[0])
        dd.options = options
        dd.value = sel_label

    def _selected_hotspot(self, view: _ClientView) -> int | None:
        value = str(view.gui["hotspot"].value)
        if not value.startswith("#"):
            self._notify_error(view, "Hotspot", "no hotspot selected")
            return None
        return int(value[1:].split(" ", 1)[0])

    def _on_scene_click(self, view: _ClientView, event: Any) -> None:
        """Click on the water: add a Gaussian hotspot at the ray's intersection with z = 0."""
        if not view.click_adds or view.run_id is None:
            return
        o = np.asarray(event.ray_origin, dtype=float)
        d = np.asarray(event.ray_direction, dtype=float)
        if abs(d[2]) < 1e-9 or -o[2] / d[2] <= 0:
            return
        p = o - o[2] / d[2] * d
        feed = self._feeds.get(view.run_id)
        if (
            feed is not None
            and feed.region is not None
            and not Polygon(feed.region).buffer(1e-6).contains(Point(p[0], p[1]))
        ):
            self._notify_error(view, "Hotspot", f"({p[0]:.1f}, {p[1]:.1f}) is outside the area")
            return
        s = float(view.gui["spread"].value)
        spec = GaussianSpec(mean=(float(p[0]), float(p[1])), sigma=(s, s), weight=float(view.gui["weight"].value))
        self._submit(view, ParamEdit(add_gaussians=[spec]))

    def _station_drag_callback(self, view: _ClientView, station_id: str) -> Callable[[Any], Any]:
        """A drag callback for a station's gizmo: the move is one edit, sent when the drag ends."""

        async def on_drag(event: Any) -> None:  # async: viser keeps the phases in order
            if event.phase == "start":
                view.dragging.add(station_id)
            elif event.phase == "end":
                view.dragging.discard(station_id)
                x, y = float(event.target.position[0]), float(event.target.position[1])
                self._submit(view, ParamEdit(stations=[StationEdit(id=station_id, position=(x, y))]))

        return on_drag

    def _submit(self, view: _ClientView, edit: ParamEdit) -> bool:
        """Send an edit through the manager (the same validated, logged path as PATCH /params)."""
        rid = view.run_id
        if rid is None:
            return False
        try:
            self.manager.edit(rid, edit)
        except EditError as exc:
            self._notify_error(view, "Edit refused", f"{exc.field}: {exc.message}")
            return False
        except Exception as exc:  # RunLimitError (422 errors naming the field), RunConflict (run ended), ...
            self._notify_error(view, "Edit refused", _error_text(exc))
            return False
        summary = edit.model_dump(mode="json", exclude_defaults=True)
        view.gui["last_edit"].content = f"**Sent** `{_short(summary)}`"
        return True

    def _notify_error(self, view: _ClientView, title: str, body: str) -> None:
        with contextlib.suppress(Exception):
            view.client.add_notification(title, body, color="red", auto_close_seconds=6.0)

    # --- scene ---------------------------------------------------------------------------------------------

    def _clear_scene(self, view: _ClientView) -> None:
        with view.lock:
            h, view.handles = view.handles, None
            if h is None:
                return
            nodes = [
                h.boats,
                h.bars,
                h.bar_frames,
                h.centroids,
                h.edges,
                h.trails,
                h.links,
                h.rings,
                h.chargers,
            ]
            nodes += [h.outline, h.heat, *h.labels, *h.controls.values(), *h.water, h.paths]
            for node in nodes:
                if node is not None:
                    with contextlib.suppress(Exception):
                        node.remove()

    def _build_scene(self, view: _ClientView, feed: _RunFeed, sf: SceneFrame) -> _Handles:
        """Create a tab's nodes for a run with N vehicles."""
        scene = view.client.scene
        n = len(sf.ids)
        region = feed.region if feed.region is not None else _bbox_region(sf)
        extent = float(np.ptp(region, axis=0).max()) if len(region) else 100.0
        view.scale = L = max(extent / BOAT_LENGTH_PER_EXTENT, 0.5)
        colors = np.array([vehicle_color(i) for i in range(n)], dtype=np.uint8).reshape(n, 3)
        zeros = np.zeros((n, 3), dtype=np.float32)
        ident = np.tile(np.array([1, 0, 0, 0], dtype=np.float32), (n, 1))
        hv, hf = hull_mesh()
        bv, bf = box_mesh(-0.5, 0.5, -0.5, 0.5, 0.0, 1.0)
        fv, ff = box_mesh(-0.6, 0.6, -0.6, 0.6, 0.0, 1.0)
        dv, df = diamond_mesh()
        boats = scene.add_batched_meshes_simple(
            "/fleet/boats",
            hv * L,
            hf,
            ident,
            zeros,
            batched_colors=colors,
            flat_shading=True,
            side="double",
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        bar_w = 0.16 * L
        bars = scene.add_batched_meshes_simple(
            "/fleet/battery",
            bv,
            bf,
            ident,
            zeros,
            batched_scales=np.ones((n, 3), dtype=np.float32),
            batched_colors=np.tile(np.array(GREEN, dtype=np.uint8), (n, 1)),
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        frames_scale = np.tile(np.array([bar_w, bar_w, self._bar_height(L)], dtype=np.float32), (n, 1))
        bar_frames = scene.add_batched_meshes_simple(
            "/fleet/battery_case",
            fv,
            ff,
            ident,
            zeros,
            batched_scales=frames_scale,
            batched_colors=(60, 72, 90),
            opacity=0.35,
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        centroids = scene.add_batched_meshes_simple(
            "/coverage/centroids",
            dv * (0.45 * L),
            df,
            ident,
            zeros,
            batched_colors=colors,
            flat_shading=True,
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        edges = scene.add_line_segments(
            "/coverage/cells", sf.edges, colors=(190, 230, 255), thickness=1.6, thickness_units="screen"
        )
        empty = np.zeros((1, 2, 3), dtype=np.float32)
        trails = scene.add_line_segments(
            "/fleet/trails", empty, colors=(0, 0, 0), thickness=2.0, thickness_units="screen"
        )
        links = scene.add_line_segments(
            "/coverage/targets", empty, colors=(120, 140, 160), thickness=1.0, thickness_units="screen"
        )
        rings = scene.add_line_segments(
            "/stations/radius", empty, colors=(255, 213, 79), thickness=2.5, thickness_units="screen"
        )
        pv, pf = box_mesh(-0.12, 0.12, -0.12, 0.12, 0.0, 0.45)
        chargers = scene.add_batched_meshes_simple(
            "/stations/chargers",
            pv * np.array([L, L, L], dtype=np.float32),
            pf,
            np.tile(np.array([1, 0, 0, 0], dtype=np.float32), (max(len(sf.station_ids), 1), 1)),
            np.zeros((max(len(sf.station_ids), 1), 3), dtype=np.float32),
            batched_colors=(255, 213, 79),
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        closed = np.vstack([region, region[:1]])
        outline_seg = np.stack([closed[:-1], closed[1:]], axis=1)
        outline_seg = np.concatenate([outline_seg, np.full(outline_seg.shape[:2] + (1,), 0.1)], axis=-1)
        outline = scene.add_line_segments(
            "/area/outline",
            outline_seg.astype(np.float32),
            colors=(236, 240, 241),
            thickness=3.0,
            thickness_units="screen",
        )
        h = _Handles(n, boats, bars, bar_frames, centroids, edges, trails, links, rings, chargers, outline)
        self._draw_water(scene, feed, h)
        if view.labels_on is None:
            view.labels_on = n <= LABELS_DEFAULT_MAX_N
            view.gui["labels"].value = view.labels_on
        return h

    @staticmethod
    def _bar_height(L: float) -> float:
        return 1.2 * L

    def _update_heat(self, view: _ClientView, h: _Handles, feed: _RunFeed, sf: SceneFrame) -> None:
        if h.heat is not None and h.heat_key == sf.density_key:
            return
        region = feed.region if feed.region is not None else _bbox_region(sf)
        xmin, ymin = region.min(axis=0)
        xmax, ymax = region.max(axis=0)
        pad = 0.04 * max(xmax - xmin, ymax - ymin)
        bounds = (xmin - pad, ymin - pad, xmax + pad, ymax + pad)
        if feed.heat is None or feed.heat[0] != sf.density_key:
            w, hgt = bounds[2] - bounds[0], bounds[3] - bounds[1]
            nx = HEATMAP_PX if w >= hgt else max(8, round(HEATMAP_PX * w / hgt))
            ny = HEATMAP_PX if hgt >= w else max(8, round(HEATMAP_PX * hgt / w))
            phi = density_grid(sf.density, bounds, nx, ny)
            gx, gy = np.meshgrid(np.linspace(bounds[0], bounds[2], nx), np.linspace(bounds[1], bounds[3], ny))
            inside = contains_xy(self._water_polygon(feed, region), gx, gy)
            feed.heat = (sf.density_key, heat_image(phi, inside))
        img = feed.heat[1]
        center = ((bounds[0] + bounds[2]) / 2, (bounds[1] + bounds[3]) / 2, -0.02)
        if h.heat is None:
            h.heat = view.client.scene.add_image(
                "/area/density",
                img,
                bounds[2] - bounds[0],
                bounds[3] - bounds[1],
                format="png",
                position=center,
                cast_shadow=False,
                receive_shadow=False,
            )
        else:
            h.heat.image = img
        h.heat_key = sf.density_key
        comps = list(sf.density.components)
        view.components = comps
        options = [
            f"#{k} ({c.mean[0]:.0f}, {c.mean[1]:.0f}) w={c.weight:g} s={c.sigma[0]:g}" for k, c in enumerate(comps)
        ] or ["(none)"]
        dd = view.gui["hotspot"]
        if tuple(dd.options) != tuple(options):
            dd.options = options
            dd.value = options[-1]

    def _update_stations(self, view: _ClientView, h: _Handles, sf: SceneFrame) -> None:
        key = (tuple(sf.station_ids), sf.station_xy.tobytes(), sf.station_r.tobytes())
        if key == h.station_key:
            return
        h.station_key = key
        k = len(sf.station_ids)
        if k:
            h.rings.points = circle_segments(sf.station_xy, sf.station_r)
            h.rings.colors = np.array([255, 213, 79], dtype=np.uint8)
            h.chargers.batched_positions = np.concatenate([sf.station_xy, np.zeros((k, 1))], axis=1).astype(np.float32)
            h.chargers.batched_wxyzs = np.tile(np.array([1, 0, 0, 0], dtype=np.float32), (k, 1))
        for sid, (x, y) in zip(sf.station_ids, sf.station_xy, strict=True):
            ctl = h.controls.get(sid)
            if ctl is None:
                ctl = view.client.scene.add_transform_controls(
                    f"/stations/drag/{sid}",
                    scale=1.1 * view.scale,
                    active_axes=(True, True, False),
                    disable_rotations=True,
                    disable_sliders=False,
                    depth_test=False,
                    position=(float(x), float(y), 0.3),
                    visible=view.drag_stations,
                )
                h.controls[sid] = ctl
                ctl.on_update(self._station_drag_callback(view, sid))
            elif sid not in view.dragging:
                ctl.position = (float(x), float(y), 0.3)

    def _push(self, view: _ClientView, feed: _RunFeed, sf: SceneFrame, now: float) -> None:
        """Update one tab's scene to frame `sf` (called by the update thread)."""
        with view.lock:
            if view.run_id != feed.run_id:
                return
            h = view.handles
            if h is None or h.n != len(sf.ids):
                self._clear_scene(view)
                h = view.handles = self._build_scene(view, feed, sf)
            L = view.scale
            n = h.n
            client = view.client
            with client.atomic():
                xyz = np.zeros((n, 3), dtype=np.float32)
                xyz[:, :2] = sf.xy
                h.boats.batched_positions = xyz
                h.boats.batched_wxyzs = sf.wxyz
                bar_pos = xyz.copy()
                bar_pos[:, 2] = 0.55 * L
                top = self._bar_height(L)
                h.bar_frames.batched_positions = bar_pos
                scales = np.empty((n, 3), dtype=np.float32)
                scales[:, 0] = scales[:, 1] = 0.16 * L
                scales[:, 2] = np.maximum(sf.energy_frac, 0.02) * top
                h.bars.batched_positions = bar_pos
                h.bars.batched_scales = scales
                h.bars.batched_colors = sf.bar_colors
                cz = np.zeros((n, 3), dtype=np.float32)
                cz[:, :2] = sf.centroids
                cz[:, 2] = 0.3 * L
                h.centroids.batched_positions = cz
                h.edges.points = sf.edges  # viser skips unchanged arrays
                links = np.zeros((n, 2, 3), dtype=np.float32)
                links[:, 0, :2] = sf.xy
                links[:, 1, :2] = sf.centroids
                links[:, :, 2] = 0.06
                h.links.points = links
                self._update_heat(view, h, feed, sf)
                self._update_paths(h, feed)
                self._update_stations(view, h, sf)
                if now - view.last_trail >= 1.0 / TRAIL_HZ:
                    view.last_trail = now
                    self._update_trails(view, h, feed, sf)
                if now - view.last_label >= 1.0 / LABEL_HZ:
                    view.last_label = now
                    self._update_labels(view, h, sf, bar_pos, top)
            if view.camera_set_for != feed.run_id:
                view.camera_set_for = feed.run_id
                region = feed.region if feed.region is not None else _bbox_region(sf)
                c = region.mean(axis=0)
                ext = float(np.ptp(region, axis=0).max())
                with contextlib.suppress(Exception):
                    client.camera.up_direction = (0.0, 0.0, 1.0)
                    client.camera.position = (float(c[0]), float(c[1] - 0.52 * ext), 0.8 * ext)
                    client.camera.look_at = (float(c[0]), float(c[1] + 0.04 * ext), 0.0)
            self._update_status(view, sf)
            view.pushed_seq = sf.seq

    # ----------------------------------------------------------------------------- real waters

    @staticmethod
    def _water_polygon(feed: _RunFeed, region: npt.NDArray[np.float64]) -> Polygon:
        """The run's water with its islands as holes (the outline alone when the scenario has none)."""
        reg = (feed.scenario or {}).get("region")
        holes = reg.get("holes", []) if isinstance(reg, dict) else []
        with contextlib.suppress(Exception):
            return Polygon(region, [np.asarray(hh, dtype=float) for hh in holes])
        return Polygon(region)

    def _draw_water(self, scene: Any, feed: _RunFeed, h: _Handles) -> None:
        """Islands (land-coloured outlines, thick), the clearance line boats keep inside, the paths node."""
        region = feed.region
        if region is None:
            return
        poly = self._water_polygon(feed, region)
        clearance = float((feed.scenario or {}).get("clearance_m", 2.0) or 0.0)
        segs: list[npt.NDArray[np.float64]] = []
        for ring in poly.interiors:
            c = np.asarray(ring.coords)[:, :2]
            segs.append(np.stack([c[:-1], c[1:]], axis=1))
        if segs:
            pts = np.concatenate(segs)
            pts = np.concatenate([pts, np.full(pts.shape[:2] + (1,), 0.1)], axis=-1).astype(np.float32)
            h.water.append(scene.add_line_segments("/area/islands", pts, colors=(140, 115, 75),
                                                   thickness=4.0, thickness_units="screen"))
        if clearance > 0:
            with contextlib.suppress(Exception):
                from rsv_engine.world.water import Water

                rings = Water(poly, clearance_m=clearance).clearance_rings()
                cs = [np.stack([r[:-1], r[1:]], axis=1) for r in rings if len(r) > 2]
                if cs:
                    pts = np.concatenate(cs)
                    pts = np.concatenate([pts, np.full(pts.shape[:2] + (1,), 0.08)], axis=-1).astype(np.float32)
                    h.water.append(scene.add_line_segments("/area/clearance", pts, colors=(255, 140, 26),
                                                           thickness=1.2, thickness_units="screen"))
        h.paths = scene.add_line_segments("/fleet/paths", np.zeros((1, 2, 3), dtype=np.float32),
                                          colors=(242, 242, 77), thickness=2.0, thickness_units="screen")
        h.paths.visible = False

    @staticmethod
    def _update_paths(h: _Handles, feed: _RunFeed) -> None:
        """Each boat's planned path (from the frame) when it bends round land."""
        if h.paths is None:
            return
        segs = []
        for v in (feed.frame or {}).get("vehicles", []):
            path = v.get("path")
            if path and len(path) > 2:
                a = np.asarray(path, dtype=float)
                segs.append(np.stack([a[:-1], a[1:]], axis=1))
        if not segs:
            h.paths.visible = False
            return
        pts = np.concatenate(segs)
        h.paths.points = np.concatenate([pts, np.full(pts.shape[:2] + (1,), 0.12)], axis=-1).astype(np.float32)
        h.paths.visible = True

    def _update_trails(self, view: _ClientView, h: _Handles, feed: _RunFeed, sf: SceneFrame) -> None:
        k = min(len(feed.trail), int(view.trail_s * TRAIL_HZ))
        if k < 2 or view.trail_s <= 0:
            h.trails.visible = False
            return
        hist = np.stack(list(feed.trail)[-k:], axis=1)  # (N, k, 2)
        if hist.shape[0] != h.n:
            return
        seg = np.stack([hist[:, :-1], hist[:, 1:]], axis=2)  # (N, k-1, 2, 2)
        pts = np.concatenate([seg, np.full(seg.shape[:3] + (1,), 0.04)], axis=-1).reshape(-1, 2, 3)
        base = np.array([vehicle_color(i) for i in range(h.n)], dtype=float)  # (N, 3)
        age = np.linspace(0.0, 1.0, k)  # 0 oldest .. 1 newest
        fade = np.stack([age[:-1], age[1:]], axis=-1)[None, :, :, None]  # (1, k-1, 2, 1)
        cols = WATER_LOW + (base[:, None, None, :] - WATER_LOW) * (0.15 + 0.85 * fade)
        h.trails.points = pts.astype(np.float32)
        h.trails.colors = cols.reshape(-1, 2, 3).astype(np.uint8)
        h.trails.visible = True

    def _update_labels(self, view: _ClientView, h: _Handles, sf: SceneFrame, bar_pos: np.ndarray, top: float) -> None:
        if not view.labels_on:
            for lab in h.labels:
                lab.visible = False
            return
        scene = view.client.scene
        for i in range(h.n):
            text = f"{sf.ids[i]}  {sf.E[i]:.0f} mV  {sf.modes[i]}"
            pos = (float(bar_pos[i, 0]), float(bar_pos[i, 1]), float(bar_pos[i, 2] + top + 0.4 * view.scale))
            if i >= len(h.labels):
                h.labels.append(
                    scene.add_label(
                        f"/fleet/labels/{i}",
                        text,
                        position=pos,
                        font_screen_scale=0.75,
                        anchor="bottom-center",
                    )
                )
            else:
                lab = h.labels[i]
                lab.text = text
                lab.position = pos
                lab.visible = True

    def _update_status(self, view: _ClientView, sf: SceneFrame) -> None:
        counts: dict[str, int] = {}
        for m in sf.modes:
            counts[m] = counts.get(m, 0) + 1
        modes = ", ".join(f"{k.lower()} {v}" for k, v in sorted(counts.items()))
        rid = (view.run_id or "")[:8]
        text = f"**{sf.status or '?'}** · run {rid} · t = {sf.t_s:.1f} s · H = {sf.H:.4g}"
        text += f"  \n{len(sf.ids)} boats: {modes}"
        if sf.edits:
            last = sf.edits[-1]
            when = float(last.get("t_s", 0.0))
            text += f"  \nlast applied edit (#{sf.n_edits}, t = {when:.1f} s): `{_short(last.get('edit'))}`"
        if view.gui["status"].content != text:
            view.gui["status"].content = text

    # --- update thread -------------------------------------------------------------------------------------

    def _loop(self) -> None:
        period = 1.0 / self.update_hz
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self.tick()
            except Exception:
                log.exception("viewer tick failed")
            self._stop.wait(max(0.0, period - (time.perf_counter() - t0)))

    def tick(self) -> float:
        """Push the newest frame of each watched run to the tabs watching it; returns the time taken (ms)."""
        t0, c0 = time.perf_counter(), time.thread_time()
        now = time.monotonic()
        refresh = now - self._last_runs_refresh >= RUNS_REFRESH_S
        runs = self._run_ids() if refresh else None
        if refresh:
            self._last_runs_refresh = now
        with self._lock:
            views = list(self._views.values())
            feeds = dict(self._feeds)
        for feed in feeds.values():
            sf = feed.refresh()
            if sf is not None and now - feed.trail_time >= 1.0 / TRAIL_HZ:
                feed.trail_time = now
                if feed.trail and len(feed.trail[-1]) != len(sf.xy):
                    feed.trail.clear()
                feed.trail.append(sf.xy.copy())
        for view in views:
            if runs is not None:
                self._set_run_options(view, runs, view.run_id)
                if view.run_id is None and runs:
                    self._attach(view, runs[0][0])
            feed = feeds.get(view.run_id or "")
            if feed is None or feed.scene is None:
                if view.run_id is not None and refresh:
                    note = f"run {view.run_id[:8]}: no live frames (a batch run, or one that has ended)"
                    if view.gui["status"].content != note:
                        view.gui["status"].content = note
                continue
            if feed.scene.seq != view.pushed_seq or now - view.last_label >= 1.0 / LABEL_HZ:
                try:
                    self._push(view, feed, feed.scene, now)
                except Exception:
                    log.exception("scene update failed for client %s", view.client.client_id)
        ms = (time.perf_counter() - t0) * 1e3
        self.tick_times_ms.append(ms)
        self.tick_cpu_ms.append((time.thread_time() - c0) * 1e3)
        return ms


def _bbox_region(sf: SceneFrame) -> npt.NDArray[np.float64]:
    """A rectangle around the vehicles, stations and cells (when the run's region is unknown)."""
    pts = [sf.xy, sf.station_xy, sf.edges[:, :, :2].reshape(-1, 2)]
    allp = np.concatenate([p for p in pts if len(p)])
    allp = allp[np.abs(allp).max(axis=1) < 1e6]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return np.array([lo, (hi[0], lo[1]), hi, (lo[0], hi[1])], dtype=float)


def _error_text(exc: Exception) -> str:
    """A manager refusal as text: "field: message" for 422-style errors, else its detail."""
    errors = getattr(exc, "errors", None)
    if isinstance(errors, list) and errors:
        parts = []
        for err in errors:
            loc = [str(p) for p in err.get("loc", ()) if p != "body"]
            parts.append(f"{'.'.join(loc) or 'edit'}: {err.get('msg', '')}")
        return "; ".join(parts)
    return str(getattr(exc, "detail", None) or exc)


def _rounded(obj: Any) -> Any:
    """`obj` with floats rounded to 4 significant digits (for display)."""
    if isinstance(obj, float):
        return float(f"{obj:.4g}")
    if isinstance(obj, dict):
        return {k: _rounded(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_rounded(v) for v in obj]
    return obj


def _short(obj: Any, limit: int = 160) -> str:
    """A compact one-line JSON rendering of an edit (floats rounded)."""
    obj = _rounded(obj)
    text = json.dumps(obj, separators=(",", ":"), default=str)
    return text if len(text) <= limit else text[: limit - 1] + "…"
