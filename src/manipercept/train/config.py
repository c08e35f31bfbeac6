"""The recipe of ``train-detector`` (torch-free, so the CLI can show its defaults)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from manipercept.core.config import Range


@dataclass(frozen=True)
class TrainConfig:
    """How the detector is trained.

    Attributes:
        input_width / input_height: the network's input, pixels (multiples of 16); frames are
            letterboxed into it.
        width: channels of the network's first stage.
        coefficients: mask prototypes K.
        inputs: what the network sees: ``rgbd`` the colour image and the depth image (the
            data set's ``depth/``), ``rgb`` colour alone (a model for frames without depth).
        epochs: passes over the training images.
        batch: images per step.
        learning_rate: AdamW's peak rate (one-cycle schedule, cosine down to 1/100).
        weight_decay: AdamW's decoupled weight decay.
        seed: initial weights, batch order and augmentation.
        threads: torch CPU threads.
    """

    input_width: Annotated[int, Range(32, 2048)] = 320
    input_height: Annotated[int, Range(32, 2048)] = 240
    width: Annotated[int, Range(4, 128)] = 16
    coefficients: Annotated[int, Range(1, 64)] = 8
    inputs: Literal["rgb", "rgbd"] = "rgbd"
    epochs: Annotated[int, Range(1, 10000)] = 30
    batch: Annotated[int, Range(1, 512)] = 16
    learning_rate: Annotated[float, Range(0.0, 1.0, low_open=True)] = 3e-3
    weight_decay: Annotated[float, Range(0.0, 1.0)] = 1e-4
    seed: int = 0
    threads: Annotated[int, Range(1, 256)] = 2

    def __post_init__(self) -> None:
        if self.input_width % 16 or self.input_height % 16:
            raise ValueError(f"the input must be a multiple of 16 on each side, got "
                             f"{self.input_width}x{self.input_height}")
