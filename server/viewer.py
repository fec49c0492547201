"""Live 3D view of the fleet (viser), one scene per browser tab, fed by the run manager."""

from __future__ import annotations

from typing import Any

import viser

__all__ = ["FleetViewer"]


class FleetViewer:
    """A viser server showing runs of `manager`; `start()` binds host/port, `stop()` shuts it down."""

    def __init__(self, manager: Any, *, host: str = "127.0.0.1", port: int = 8080) -> None:
        self.manager = manager
        self.host = host
        self.port = port
        self.server: viser.ViserServer | None = None

    def start(self) -> None:
        """Start the viser server (its own thread); raises if the port was taken."""
        if self.server is not None:
            return
        self.server = viser.ViserServer(host=self.host, port=self.port, verbose=False)
        if self.port and self.server.get_port() != self.port:
            actual = self.server.get_port()
            self.server.stop()
            self.server = None
            raise OSError(f"viser port {self.port} is busy (viser picked {actual})")

    def stop(self) -> None:
        """Stop the viser server."""
        if self.server is not None:
            self.server.stop()
            self.server = None
