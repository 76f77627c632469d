"""Tiny real TorchScript models for the detector tests; importing this module skips the importing test
module when torch is not installed."""

from __future__ import annotations

from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
# torch 2.13 marks torch.jit as deprecated; TorchScript files are still the robot model format here.
TORCH_JIT_WARNINGS = pytest.mark.filterwarnings("ignore:.*torch\\.jit.*deprecated:DeprecationWarning")

RED = (1.0, 0.0, 0.0)


class ColourFinder(torch.nn.Module):
    """Tiny real model: the bounding box of the pixels of one colour, as one detection."""

    def __init__(self, colour: tuple[float, float, float], label_id: int, score: float) -> None:
        super().__init__()
        self.register_buffer("colour", torch.tensor(colour, dtype=torch.float32).view(3, 1, 1))
        self.label_id = label_id
        self.score = score

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        match = (image[0] - self.colour).abs().amax(dim=0) < 0.02
        where = torch.nonzero(match)
        if where.shape[0] == 0:
            return torch.zeros((0, 4)), torch.zeros((0,), dtype=torch.int64), torch.zeros((0,))
        ys = where[:, 0]
        xs = where[:, 1]
        box = torch.stack([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]).to(torch.float32).unsqueeze(0)
        return box, torch.tensor([self.label_id], dtype=torch.int64), torch.tensor([self.score])


def save_model(module: torch.nn.Module, path: Path) -> Path:
    torch.jit.script(module).save(str(path))
    return path


def save_red_finder(directory: Path) -> Path:
    """The model that finds red pixels, labels them 1 and scores them 0.9, saved in ``directory``."""
    return save_model(ColourFinder(RED, label_id=1, score=0.9), directory / "red.pt")
