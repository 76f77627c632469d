"""python -m services.perception"""

from services.perception.service import PerceptionService
from shared.config import PerceptionSettings
from shared.runner import service_main

if __name__ == "__main__":
    service_main("perception", PerceptionService, PerceptionSettings)
