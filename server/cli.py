"""`rsv serve`: the REST + WebSocket service (and the viser viewer), registered through the rsv.commands entry point."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

__all__ = ["register", "serve"]


def register(subparsers: Any) -> None:
    """Add the `serve` subcommand to the `rsv` parser."""
    p = subparsers.add_parser(
        "serve",
        help="run the mission service (REST + WebSocket API, dashboard, viser viewer)",
        description="Run the service. Settings come from RSV_* environment variables; flags win over them.",
    )
    p.add_argument("--host", help="bind address (RSV_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, help="API port (RSV_PORT, default 8000)")
    p.add_argument(
        "--viser-port",
        type=int,
        help="internal loopback port of viser (RSV_VISER_PORT, default any free one); browsers open /viser/",
    )
    p.add_argument("--data-dir", help="registry and logs (RSV_DATA_DIR, default ./runs)")
    p.add_argument("--no-viser", action="store_true", help="do not start the viser viewer")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="allow a non-loopback --host without RSV_API_KEY (anyone who can reach the port controls the runs)",
    )
    p.add_argument(
        "--rebuild-registry",
        action="store_true",
        help="move the run registry (runs.sqlite3) aside and rebuild it from the run logs, then serve",
    )
    p.add_argument("--log-level", choices=["critical", "error", "warning", "info", "debug"], help="(RSV_LOG_LEVEL)")
    p.set_defaults(func=serve)


def _signal_noting_server() -> Any:
    import signal

    import uvicorn

    class SignalNotingServer(uvicorn.Server):
        """uvicorn's server noting which signal stopped it (runs it interrupts say why)."""

        def handle_exit(self, sig: int, frame: Any) -> None:
            app: Any = self.config.app  # the FastAPI app (uvicorn types it as any ASGI app)
            if getattr(app, "state", None) is not None and not getattr(app.state, "shutdown_signal", None):
                try:
                    app.state.shutdown_signal = signal.Signals(sig).name
                except ValueError:
                    app.state.shutdown_signal = f"signal {sig}"
            super().handle_exit(sig, frame)

    return SignalNotingServer


def serve(args: argparse.Namespace) -> int:
    """Build the settings (flags over environment) and run uvicorn until SIGTERM / Ctrl-C."""
    import logging

    import uvicorn
    from pydantic import ValidationError

    from server.core.config import Settings
    from server.core.http_transport import ensure_descriptors, guarded_http_protocol
    from server.core.security import is_loopback
    from server.core.ws_transport import PING_INTERVAL_S, PING_TIMEOUT_S, StreamWebSocketProtocol

    overrides: dict[str, Any] = {
        name: value
        for name, value in (
            ("host", args.host),
            ("port", args.port),
            ("viser_port", args.viser_port),
            ("data_dir", args.data_dir),
            ("log_level", args.log_level),
        )
        if value is not None
    }
    if args.no_viser:
        overrides["viser_enabled"] = False
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        for err in exc.errors():
            print(f"rsv serve: {'.'.join(str(p) for p in err['loc'])}: {err['msg']}", file=sys.stderr)
        return 2
    if settings.api_key is None and not is_loopback(settings.host) and not args.insecure:
        print(
            f"rsv serve: refusing to serve on {settings.host} without RSV_API_KEY: set one, bind 127.0.0.1, "
            "or pass --insecure",
            file=sys.stderr,
        )
        return 2
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not _registry_ready(settings, rebuild=bool(getattr(args, "rebuild_registry", False))):
        return 2
    from server.main import create_app  # after the checks: a refusal does not wait for the app's imports

    # The key lives in the settings from here on: no process we start (pool and Dask workers, which run
    # engine code on request) inherits it in its environment.
    os.environ.pop("RSV_API_KEY", None)
    ensure_descriptors(settings.max_connections)  # before the app opens anything: the cap needs the room
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        # Connections get this long to close on shutdown; then the lifespan finishes every open log.
        timeout_graceful_shutdown=3,
        proxy_headers=False,
        # Stream clients that stop reading are dropped, closes are bounded (server/core/ws_transport.py).
        ws=StreamWebSocketProtocol,
        ws_ping_interval=PING_INTERVAL_S,
        ws_ping_timeout=PING_TIMEOUT_S,
        # Request headers within RSV_HEADER_TIMEOUT_S, at most RSV_MAX_CONNECTIONS open (server/core/http_transport.py).
        http=guarded_http_protocol(header_timeout_s=settings.header_timeout_s,
                                   max_connections=settings.max_connections),
    )
    _signal_noting_server()(config).run()
    return 0


def _registry_ready(settings: Any, *, rebuild: bool) -> bool:
    """Rebuild the registry if asked, then check it opens; False (after one line on stderr) if it does not."""
    import sys

    from server.runs.registry import Registry, RegistryError

    if rebuild:
        from server.runs.rebuild import rebuild_registry

        try:
            print(f"rsv serve: {rebuild_registry(settings).line()}", file=sys.stderr)
        except (OSError, RegistryError) as exc:
            print(f"rsv serve: could not rebuild {settings.registry_path}: {exc}", file=sys.stderr)
            return False
    try:
        Registry(settings.registry_path, logs_dir=settings.logs_dir).close()
    except RegistryError as exc:
        print(f"rsv serve: {exc}", file=sys.stderr)
        return False
    return True
