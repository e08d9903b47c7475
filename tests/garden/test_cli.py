"""`polyprune sim`: output forms and bad input."""

import json
import subprocess
import sys

import pytest

from edge.cli import main


def test_table_and_files(tmp_path, capsys):
    assert main(["sim", "--params", "research", "--days", "35", "--policy", "none,analytic",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "DIVERSITY" in out and "COVERAGE" in out and "analytic" in out
    assert (tmp_path / "coverage_diversity.png").stat().st_size > 1000
    rows = (tmp_path / "daily_none.csv").read_text().splitlines()
    assert rows[0].startswith("day,coverage,diversity,v_kale") and len(rows) == 36


def test_json(capsys):
    assert main(["sim", "--params", "research", "--days", "31", "--policy", "analytic",
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["analytic"]["daily"]) == 31
    # the research set's analytic policy looks every day from day 21, as AlphaGardenSim's
    assert doc["analytic"]["prunes"] and all(21 <= p["day"] <= 31
                                              for p in doc["analytic"]["prunes"])


def test_the_cut_effect_is_chosen_and_named(capsys):
    args = ["sim", "--days", "45", "--policy", "analytic", "--json"]
    results = {}
    for cut in ("ideal", "rotary"):
        assert main([*args, "--cut", cut]) == 0
        results[cut] = json.loads(capsys.readouterr().out)["analytic"]["daily"][-1]
    assert results["rotary"]["coverage"] < results["ideal"]["coverage"]
    assert main(["sim", "--days", "31", "--cut", "shears"]) == 0
    assert "shears cut" in capsys.readouterr().out


def test_the_over_representation_basis_is_chosen_and_named(capsys):
    args = ["sim", "--days", "45", "--policy", "analytic", "--json"]
    reasons = {}
    for basis in ("canopy", "normalised"):
        assert main([*args, "--over-representation", basis]) == 0
        prunes = json.loads(capsys.readouterr().out)["analytic"]["prunes"]
        reasons[basis] = {p["reason"] for p in prunes}
    assert reasons["canopy"] and not any("size-normalised" in r for r in reasons["canopy"])
    assert all("of the size-normalised canopy" in r for r in reasons["normalised"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--cut", "blade"], "argument --cut: invalid choice: 'blade' (choose from 'ideal',"),
        (["--placement", "missing.json"], "cannot read placement file missing.json"),
        (["--policy", "magic"], "unknown policy 'magic'"),
        (["--over-representation", "cells"], "argument --over-representation: invalid choice"),
        (["--days", "-3"], "--days must be a positive number of days"),
        (["--params", "nonsense"], "unknown parameter set 'nonsense'"),
    ],
)
def test_bad_input_one_line_exit_2(args, message):
    proc = subprocess.run([sys.executable, "-m", "edge.cli", "sim", *args],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and message in proc.stderr
    assert "Traceback" not in proc.stderr


def test_sim_imports_neither_the_service_nor_the_hardware_nor_opencv():
    """`polyprune sim` loads only what simulating needs (its start-up is most of a run)."""
    code = ("import sys; from edge.cli import main; "
            "main(['sim', '--days', '3', '--policy', 'none', '--json']); "
            "loaded = [m for m in ('edge.app', 'drivers.farmbot', 'drivers.tools', 'cv2', "
            "'onnxruntime', 'edge.perception') if m in sys.modules]; "
            "print('LOADED', loaded, file=sys.stderr)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert "LOADED []" in done.stderr


def test_every_subcommand_is_registered_without_a_command_and_for_its_own():
    from edge.cli import REGISTRARS, build_parser

    commands = {c for names in REGISTRARS.values() for c in names}
    every = build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert set(every) == commands  # a module adding one REGISTRARS does not list fails
    for command in commands:
        own = build_parser([command])._subparsers._group_actions[0].choices  # type: ignore
        assert command in own
