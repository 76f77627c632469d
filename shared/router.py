"""`lfg router`: a local Zenoh router (a Python session in router mode), loopback by default."""

from __future__ import annotations

import logging
import signal
import sys
import threading

import zenoh

from shared.bus import open_router
from shared.config import EXIT_PORT_IN_USE, RouterSettings

log = logging.getLogger(__name__)


def run_router(settings: RouterSettings | None = None, listen: str | None = None) -> None:
    settings = settings or RouterSettings()
    endpoints = [e.strip() for e in (listen or settings.listen).split(",") if e.strip()]
    peers = [e.strip() for e in settings.connect.split(",") if e.strip()]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        session = open_router(endpoints, connect=peers)
    except zenoh.ZError as exc:  # a stack that picked the port itself tries another on EXIT_PORT_IN_USE
        print(f"router: cannot listen on {', '.join(endpoints)}: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_PORT_IN_USE if "Address already in use" in str(exc) else 1) from None
    log.info("router up", extra={"listen": endpoints, "connect": peers, "zid": str(session.zid())})
    print(f"lfg router listening on {', '.join(endpoints)}", flush=True)
    try:
        stop.wait()
    finally:
        session.close()


if __name__ == "__main__":
    import os

    from shared.logs import configure_logging

    configure_logging("router", os.environ.get("LFG_LOG_LEVEL", "INFO"))
    run_router()
