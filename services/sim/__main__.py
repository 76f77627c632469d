"""python -m services.sim"""

from services.sim.service import SimService
from shared.config import BusSettings, SimSettings
from shared.logs import configure_logging
from shared.runner import run_service

if __name__ == "__main__":
    bus = BusSettings()
    configure_logging("sim", bus.log_level)
    settings = SimSettings()
    run_service(SimService(settings), bus, settings.http_port)
