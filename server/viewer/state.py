"""The viewer's state: rates, one run's feed (shared by its tabs), one tab's view and scene nodes, and the
base every part of the viewer (panel, scene, bridge) shares."""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import viser

from rsv_engine.mission.scenario import GaussianSpec
from server.viewer.geometry import SceneFrame

# Rates. Boats, bars, edges follow the stream at UPDATE_HZ; labels are slow in viser (~18 us each) and
# trails are the heaviest payload, so both refresh at a lower rate.
UPDATE_HZ = 20.0  # Hz, scene pushes per client
LABEL_HZ = 4.0  # Hz
TRAIL_HZ = 4.0  # Hz
RUNS_REFRESH_S = 2.0  # s, run selector refresh period
TRAIL_MAX_SAMPLES = 400  # per vehicle, at TRAIL_HZ of wall time
DEFAULT_TRAIL_S = 20.0  # s of wall time shown by default
LABELS_DEFAULT_MAX_N = 40  # labels start hidden for larger fleets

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
        self.h_ref: tuple[str, float, float] | None = None  # (run, t_s, H): the first coverage cost seen



class _ViewerBase:
    """What the panel, the scene and the bridge of `FleetViewer` share: its state and the hooks each part
    offers the others (defined by the part that owns them)."""

    manager: Any
    server: viser.ViserServer | None
    _views: dict[int, _ClientView]
    _feeds: dict[str, _RunFeed]
    _lock: threading.RLock

    def _attach(self, view: _ClientView, run_id: str | None) -> None:  # the bridge
        raise NotImplementedError

    def _station_drag_callback(self, view: _ClientView, station_id: str) -> Callable[[Any], Any]:  # the panel
        raise NotImplementedError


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
