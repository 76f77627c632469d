"""python -m services.mapping"""

from services.mapping.service import MappingService
from shared.config import MappingSettings
from shared.runner import service_main

if __name__ == "__main__":
    service_main("mapping", MappingService, MappingSettings)
