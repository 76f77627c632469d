"""python -m services.mapping"""

from services.mapping.service import MappingService
from shared.config import BusSettings, MappingSettings
from shared.logs import configure_logging
from shared.runner import run_service

if __name__ == "__main__":
    bus = BusSettings()
    configure_logging("mapping", bus.log_level)
    settings = MappingSettings()
    run_service(MappingService(settings), bus, settings.http_port)
