"""`FleetViewer`: the viser server, its gate (only connections through the API's proxy), the runs it
follows (one subscription per run, shared by its tabs) and the update thread that pushes frames to the tabs."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import viser

from server.viewer.panel import _Panel
from server.viewer.scene import _Scene
from server.viewer.state import LABEL_HZ, RUNS_REFRESH_S, TRAIL_HZ, UPDATE_HZ, _ClientView, _field, _RunFeed

__all__ = ["CLOSE_POLICY", "PROXY_TOKEN_HEADER", "FleetViewer"]

log = logging.getLogger(__name__)

# A tab that closes between a tick's start and its end gets a few updates viser can no longer deliver.
warnings.filterwarnings("ignore", message="Queued a .* on a closed connection", category=UserWarning)

PROXY_TOKEN_HEADER = "x-rsv-viewer-token"  # added by the /viser/ proxy; viser refuses websockets without it
CLOSE_POLICY = 1008

class FleetViewer(_Panel, _Scene):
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
            # Minimized to its rail until asked for: open, it covers a third of a 3D tab embedded in the page.
            server.gui.main_panel.minimize()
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
        # tests/service/test_viewer_proxy.py fails if a viser upgrade changes that.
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
        if loop is None:  # not listening yet: nothing can have connected
            return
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

    # --- GUI -----------------------------------------------------------------------------------------------

    def _requested_run(self, client: viser.ClientHandle) -> str | None:
        """The run named in the websocket path (`ws://host:port/run/<id>`, used by the dashboard iframe)."""
        with contextlib.suppress(Exception):
            # viser keeps the handshake request on its (private) connection object; absent -> no preference.
            conn = self.server._websock_server._live_connections[client.client_id]  # type: ignore[union-attr]
            if conn.request is None:
                return None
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
            watched = feeds.get(view.run_id or "")
            if watched is None or watched.scene is None:
                if view.run_id is not None and refresh:
                    note = f"run {view.run_id[:8]}: no live frames (a batch run, or one that has ended)"
                    if view.gui["status"].content != note:
                        view.gui["status"].content = note
                continue
            if watched.scene.seq != view.pushed_seq or now - view.last_label >= 1.0 / LABEL_HZ:
                try:
                    self._push(view, watched, watched.scene, now)
                except Exception:
                    log.exception("scene update failed for client %s", view.client.client_id)
        ms = (time.perf_counter() - t0) * 1e3
        self.tick_times_ms.append(ms)
        self.tick_cpu_ms.append((time.thread_time() - c0) * 1e3)
        return ms

