"""One collected episode: its LeRobot frames (dataset keys) and outcome, whatever the simulator."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Episode:
    scenario: str
    seed: int
    frames: list[dict[str, Any]] = field(default_factory=list)
    outcome: str = "timeout"
    ret: float = 0.0
    context: Any = None  # what the simulator's `storage` needs besides the frames (the road map)

    @property
    def finite(self) -> bool:
        return all(np.all(np.isfinite(v)) for f in self.frames for v in f.values()
                   if isinstance(v, np.ndarray) and v.dtype.kind == "f")
