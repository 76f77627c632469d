"""`lfg router`: a local Zenoh router (a Python session in router mode), loopback by default."""

from __future__ import annotations

import logging
import signal
import threading

from shared.bus import open_router
from shared.config import RouterSettings

log = logging.getLogger(__name__)


def run_router(settings: RouterSettings | None = None, listen: str | None = None) -> None:
    settings = settings or RouterSettings()
    endpoints = [e.strip() for e in (listen or settings.listen).split(",") if e.strip()]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = open_router(endpoints)
    log.info("router up", extra={"listen": endpoints, "zid": str(session.zid())})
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
