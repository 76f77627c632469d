"""python -m services.llm"""

from services.llm.service import LlmService
from services.llm.settings import LlmSettings
from shared.runner import service_main

if __name__ == "__main__":
    service_main("llm", LlmService, LlmSettings)
