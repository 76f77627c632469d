"""python -m services.perception"""

from services.perception.service import PerceptionService
from shared.config import BusSettings, PerceptionSettings
from shared.logs import configure_logging
from shared.runner import run_service

if __name__ == "__main__":
    bus = BusSettings()
    configure_logging("perception", bus.log_level)
    settings = PerceptionSettings()
    run_service(PerceptionService(settings), bus, settings.http_port)
