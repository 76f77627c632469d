"""python -m services.planner"""

from services.planner.service import PlannerService
from shared.config import BusSettings, PlannerSettings
from shared.logs import configure_logging
from shared.runner import run_service

if __name__ == "__main__":
    bus = BusSettings()
    configure_logging("planner", bus.log_level)
    settings = PlannerSettings()
    run_service(PlannerService(settings), bus, settings.http_port)
