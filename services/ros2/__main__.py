"""python -m services.ros2"""

from services.ros2.service import Ros2Bridge
from shared.config import Ros2Settings
from shared.runner import service_main

if __name__ == "__main__":
    service_main("ros2", Ros2Bridge, Ros2Settings)
