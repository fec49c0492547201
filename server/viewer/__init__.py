"""Live 3D view of the fleet (viser): one scene per browser tab, fed by the run manager's stream frames.

`bridge` holds `FleetViewer` (the viser server, its gate, the runs followed, the update thread); `panel` the
tab's controls; `scene` its 3D nodes; `geometry` what they draw, computed from frames without viser; `state`
the feeds and views they share.
"""

from server.viewer.bridge import PROXY_TOKEN_HEADER, FleetViewer
from server.viewer.geometry import SceneFrame, battery_colors, density_grid, vehicle_color
from server.viewer.state import _ClientView

__all__ = [
    "PROXY_TOKEN_HEADER",
    "FleetViewer",
    "SceneFrame",
    "_ClientView",
    "battery_colors",
    "density_grid",
    "vehicle_color",
]
