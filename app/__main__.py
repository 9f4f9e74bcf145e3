"""``acv-server`` / ``python -m app``: run the service (HTTP + WebSocket + viser 3D view).

    acv-server --host 127.0.0.1 --port 8000 --viser-port 8081 --data-dir ./data

All options are optional (these are the defaults) and also read from ACV_* environment variables.
"""
from __future__ import annotations

import argparse
import sys

from .core.settings import SettingsError, load_settings


def parse_args(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="acv-server", description=__doc__.split("\n\n")[0])
    p.add_argument("--host", help="HTTP address (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="HTTP port (default 8000)")
    p.add_argument("--viser-host", help="3D view address (default: --host)")
    p.add_argument("--viser-port", type=int, help="3D view port (default 8081)")
    p.add_argument("--no-viser", dest="viser", action="store_const", const=False, help="no 3D view")
    p.add_argument("--physics-thread", dest="physics_process", action="store_const", const=False,
                   help="run the real-time loop in a thread of the server (default: its own process)")
    p.add_argument("--physics-nice", type=int,
                   help="niceness change of the physics process (default -10: a higher priority "
                        "when allowed (CAP_SYS_NICE); 0 to keep the priority)")
    p.add_argument("--server-nice", type=int,
                   help="niceness change of the server process at start (default -10: a higher priority "
                        "than the browser's renderer when allowed (CAP_SYS_NICE); 0 to keep the priority)")
    p.add_argument("--no-physics-realtime", dest="physics_realtime", action="store_const", const=False,
                   help="do not ask for real-time (SCHED_FIFO) scheduling of the physics process")
    p.add_argument("--data-dir", help="data directory (default ./data)")
    p.add_argument("--physics-hz", type=float, help="physics rate (default 50)")
    p.add_argument("--stream-hz", type=float, help="state stream rate (default 20)")
    p.add_argument("--scene-hz", type=float, help="3D scene update rate (default 20)")
    p.add_argument("--max-sessions", type=int, help="most sessions at once (default 500)")
    p.add_argument("--track-s", type=float, help="the longest a session's recording takes rows "
                                                 "[s of session time] (default 14400; 0: no recording)")
    p.add_argument("--predictor-hz", type=float, help="rate of the predictor messages (default 1; 0: none)")
    p.add_argument("--session-idle-s", type=float, help="end a session without clients for this long "
                                                        "(default 1800; 0: never); its track stays")
    p.add_argument("--dask-scheduler", help="run identification jobs on this Dask scheduler's workers "
                                            "(tcp://host:8786; default: local worker processes)")
    p.add_argument("--public-url", help="base URL for the printed links")
    p.add_argument("--print-tokens", dest="print_tokens", action="store_const", const=True,
                   help="print the page links with the role tokens (default: only when they were just made)")
    p.add_argument("--log-level", default="warning", help="uvicorn log level (default warning)")
    a = vars(p.parse_args(argv))
    return a


def port_free(host: str, port: int) -> bool:
    import socket
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def raise_priority(nice: int) -> None:
    """The server's niceness change (settings.server_nice), before any thread or process starts
    (they inherit it).  Without CAP_SYS_NICE a negative change is refused: a note, and on."""
    import os
    if not nice:
        return
    try:
        os.nice(nice)
    except OSError as e:
        print(f"  (the server keeps its priority: niceness {nice} needs CAP_SYS_NICE: {e.strerror})",
              file=sys.stderr)


def main(argv=None) -> int:
    args = parse_args(argv)
    log_level = args.pop("log_level")
    try:
        settings = load_settings(args)
    except SettingsError as e:
        print(f"acv-server: {e}", file=sys.stderr)
        return 2
    for what, host, port in (("port", settings.host, settings.port),
                             ("viser port", settings.viser_bind, settings.viser_port if settings.viser else 0)):
        if port and not port_free(host, port):
            print(f"acv-server: {what} {port} on {host} is busy; choose another with "
                  f"--{what.replace(' ', '-')}", file=sys.stderr)
            return 1
    raise_priority(settings.server_nice)
    import uvicorn
    from .core import redact
    from .main import create_app
    from .training.ratelimit import limited_ws_protocol
    app = create_app(settings)
    # ws_max_size: frames above 64 KiB are refused by the protocol layer (1009) before they are
    # read; the app itself closes anything above settings.ws_max_message_bytes (4 KiB) with 1009.
    # The protocol counts the client's ping frames against the connection's rate limit.
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level=log_level,
                            ws=limited_ws_protocol(settings), ws_max_size=64 * 1024, ws_ping_interval=20,
                            ws_ping_timeout=20, timeout_graceful_shutdown=3, lifespan="on",
                            ws_per_message_deflate=settings.ws_compression)
    redact.install()           # after uvicorn configured its loggers: no tokens in the access log
    server = uvicorn.Server(config)
    try:
        server.run()
    except KeyboardInterrupt:          # uvicorn re-raises the interrupt after a clean shutdown
        return 0
    except RuntimeError as e:          # e.g. the viser port was busy
        print(f"acv-server: {e}", file=sys.stderr)
        return 1
    return 0 if server.started else 1


if __name__ == "__main__":
    sys.exit(main())
