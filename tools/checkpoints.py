"""Resumable training runs: what a checkpoint holds and how a run continues from it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def resume(path: Path, net: Any, optimizer: Any, scheduler: Any,
           rng: np.random.Generator) -> dict[str, Any]:
    """Load model, optimizer, scheduler and RNG state from the checkpoint at `path` into
    the run; the checkpoint (its "iteration" is where the run goes on)."""
    import torch

    checkpoint = torch.load(path, weights_only=False)
    net.load_state_dict(checkpoint["model"])
    optimizer.load_state_dict(checkpoint["optimizer"])
    scheduler.load_state_dict(checkpoint["scheduler"])
    rng.bit_generator.state = checkpoint["rng"]
    return checkpoint
