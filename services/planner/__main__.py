"""python -m services.planner"""

from services.planner.service import PlannerService
from shared.config import PlannerSettings
from shared.runner import service_main

if __name__ == "__main__":
    service_main("planner", PlannerService, PlannerSettings)
