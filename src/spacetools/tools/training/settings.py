"""The tool models' training knobs, without torch: a profile's ``tools.training`` is checked against them when it
loads (``spacetools.config``), and the trainers (``depth``, ``pointing``) build them."""

from __future__ import annotations

from dataclasses import dataclass

from ...validation import build_dataclass

__all__ = ["ARCHITECTURES", "TRAINING_CONFIGS", "DepthTrainConfig", "PointerTrainConfig"]

ARCHITECTURES = ("film", "xattn")


@dataclass
class DepthTrainConfig:
    """Knobs of the depth model; ``steps`` is capped at ``max_epochs`` passes over a small split."""

    image_size: int = 64
    base_channels: int = 12
    steps: int = 400
    batch_size: int = 12
    learning_rate: float = 3e-3
    weight_decay: float = 1e-4
    max_epochs: float = 40.0
    checkpoint_every: int = 200
    seed: int = 0
    max_train_scenes: int | None = None
    max_test_scenes: int | None = None

    @classmethod
    def from_dict(cls, data: dict | None) -> DepthTrainConfig:
        return build_dataclass(cls, dict(data or {}), "depth_training")


@dataclass
class PointerTrainConfig:
    """Knobs of a pointer; ``architecture`` picks the network (and its augmentation)."""

    architecture: str = "film"
    image_size: int = 64
    width: int = 40
    steps: int = 300
    batch_size: int = 32
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    max_epochs: float = 10.0
    checkpoint_every: int = 200
    seed: int = 0
    max_train_scenes: int | None = None
    max_test_scenes: int | None = None
    #: queries a scene for free table space beside or between objects (0: objects only), as RoboRefer points at
    #: vacant space in the paper (RoboSpatial vacant, RefSpatial placement)
    free_space_per_scene: int = 3

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"pointer architecture {self.architecture!r}; expected one of {ARCHITECTURES}")

    @classmethod
    def from_dict(cls, data: dict | None) -> PointerTrainConfig:
        return build_dataclass(cls, dict(data or {}), "pointer_training")


#: ``tools.training`` keys of a profile: which trainer's knobs each one overrides (``pointer``: both pointers).
TRAINING_CONFIGS = {"depth": DepthTrainConfig, "pointer": PointerTrainConfig}
