"""python -m services.sim"""

from services.sim.service import SimService
from shared.config import SimSettings
from shared.runner import service_main

if __name__ == "__main__":
    service_main("sim", SimService, SimSettings)
