"""python -m services.console"""

from services.console.service import ConsoleService
from shared.config import ConsoleSettings
from shared.runner import service_main

if __name__ == "__main__":
    service_main("console", ConsoleService, ConsoleSettings)
