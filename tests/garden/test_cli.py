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
    assert all(p["day"] == 30 for p in doc["analytic"]["prunes"])


def test_the_cut_effect_is_chosen_and_named(capsys):
    args = ["sim", "--days", "45", "--policy", "analytic", "--json"]
    results = {}
    for cut in ("ideal", "rotary"):
        assert main([*args, "--cut", cut]) == 0
        results[cut] = json.loads(capsys.readouterr().out)["analytic"]["daily"][-1]
    assert results["rotary"]["coverage"] < results["ideal"]["coverage"]
    assert main(["sim", "--days", "31", "--cut", "shears"]) == 0
    assert "shears cut" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--cut", "blade"], "unknown cut 'blade' (choose from ideal, rotary, shears)"),
        (["--placement", "missing.json"], "cannot read placement file missing.json"),
        (["--policy", "magic"], "unknown policy 'magic'"),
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
