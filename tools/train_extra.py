"""The training tools' check for the `train` extra: a one-line error instead of a
traceback when PyTorch is not installed."""

from __future__ import annotations

import importlib.util
import sys

INSTALL = "pip install -e '.[train]'"


def require_torch(tool: str) -> None:
    """Exit with a one-line message naming the install command when torch is missing."""
    if importlib.util.find_spec("torch") is None:
        sys.exit(f"{tool}: needs PyTorch, which the `train` extra installs: {INSTALL}")
