"""A fine-tune records what its weights learnt before: from a checkpoint that predates the
records, only with the card of the model exported from it (needs the `train` extra)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--cycles", "1", "--days", "12:12:1", "--iterations", "2", "--patch", "64",
        "--batch", "2", "--threads", "1", "--checkpoint-every", "2"]


def train(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "tools" / "train_segmentation.py"),
                           *TINY, *args], capture_output=True, text=True, cwd=ROOT)


def test_a_checkpoint_without_records_needs_the_card_of_its_ancestors(tmp_path: Path) -> None:
    first = train("--seed", "11", "--run", str(tmp_path / "a"), "--export",
                  str(tmp_path / "a" / "seg"))
    assert first.returncode == 0, first.stderr
    ckpt = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    for key in ("lineage_garden_seeds", "history", "garden_seeds", "command"):
        ckpt.pop(key, None)  # as the checkpoints written before the records were
    torch.save(ckpt, tmp_path / "old.pt")

    refused = train("--seed", "12", "--run", str(tmp_path / "b"),
                    "--init-from", str(tmp_path / "old.pt"))
    assert refused.returncode == 2
    assert "predates the records" in refused.stderr and "--lineage-from" in refused.stderr

    done = train("--seed", "12", "--run", str(tmp_path / "b"), "--init-from",
                 str(tmp_path / "old.pt"), "--lineage-from", str(tmp_path / "a" / "seg.json"),
                 "--export", str(tmp_path / "b" / "seg"))
    assert done.returncode == 0, done.stderr
    training = json.loads((tmp_path / "b" / "seg.json").read_text())["training"]
    assert training["lineage_garden_seeds"] == [11000]
    assert training["garden_seeds"] == [12000]
    assert len(training["history"]) == 2 and "--seed 11" in training["history"][0]
