"""The `polyprune` command as a shell user meets it: --version, a closed pipe, unwritable
outputs, lossy masks, and the training tools without the train extra."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edge.cli import main
from tools.train_extra import INSTALL, require_torch

POLYPRUNE = [sys.executable, "-m", "edge.cli"]


def test_version_names_the_package(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.startswith("polyprune ")


def test_a_reader_that_stops_early_gets_no_traceback():
    """More output than a pipe holds (about 67 kB), read 10 bytes of it: `... | head`."""
    proc = subprocess.Popen([*POLYPRUNE, "sim", "--days", "120", "--policy", "none,analytic",
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    assert proc.stdout.read(10)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0 and "Traceback" not in err, err


def test_a_demo_report_folder_that_cannot_be_written_is_one_line(tmp_path: Path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    proc = subprocess.run([*POLYPRUNE, "demo", "--days", "2", "--out", str(blocker / "x")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (f"polyprune: --out {blocker / 'x'}: cannot write the report"
                                   " there (Not a directory)")


def test_the_demos_progress_leaves_out_the_diversity_of_an_empty_bed(tmp_path: Path):
    proc = subprocess.run([*POLYPRUNE, "demo", "--days", "3", "--out", str(tmp_path / "d")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    days = {line.split("day ")[1].split("/")[0].strip(): line
            for line in proc.stderr.splitlines() if "] day " in line}
    assert "coverage 0.00 diversity - |" in days["1"]  # no canopy yet: 0 / 0
    assert re.search(r"pruned: coverage 0\.\d\d diversity \d\.\d\d", days["3"])  # leaves up
    assert proc.stdout.startswith("demo done in ")


def test_a_lossy_mask_format_is_refused(tmp_path: Path, capsys):
    import cv2

    image = tmp_path / "capture.png"
    cv2.imwrite(str(image), np.full((64, 64, 3), 90, np.uint8))
    assert main(["segment", str(image), "--out", str(tmp_path / "mask.jpg")]) == 2
    assert "a mask must be lossless (.png" in capsys.readouterr().err
    assert not (tmp_path / "mask.jpg").exists()


def test_the_training_tools_say_how_to_install_torch(monkeypatch):
    import importlib.util

    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(SystemExit) as done:
        require_torch("train_segmentation")
    assert done.value.code == f"train_segmentation: needs PyTorch, which the `train` extra" \
                              f" installs: {INSTALL}"


def test_every_option_has_help_that_says_its_default():
    import argparse

    from edge.cli import build_parser

    missing = []

    def walk(parser: argparse.ArgumentParser, path: str) -> None:
        formatter = parser._get_formatter()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, f"{path} {name}")
            elif action.option_strings and action.dest not in ("help", "version"):
                text = formatter._get_help_string(action) if action.help else ""
                telling = action.default not in (None, False, [], argparse.SUPPRESS) and \
                    not isinstance(action, argparse._CountAction)
                if not text or (telling and "default" not in text):
                    missing.append(f"{path} {action.option_strings[0]}")

    walk(build_parser(), "polyprune")
    assert missing == []
