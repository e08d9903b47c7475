"""The attack benches (tools/bench_kill9.py, tools/bench_link_faults.py) on a small budget:
they run end to end against the emulator and a real mosquitto, and what must never happen
(a repeated cut, a dose given twice, travel with the blade on or a tool lowered, a cut the
journal gets wrong) does not. Their full figures are in the README. The benches' own time
bounds are set far out of reach, so only the subprocess timeout (a hang) limits them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
UNBOUNDED_S = "100000"


def _bench(tmp_path: Path, script: str, *args: str) -> dict:
    out = tmp_path / "figures.json"
    done = subprocess.run([sys.executable, str(ROOT / "tools" / script), *args,
                           "--json", str(out)], cwd=ROOT, timeout=600, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads(out.read_text())


def test_kill9_repeats_no_cut_and_moves_nothing_unsafely(tmp_path: Path) -> None:
    found = _bench(tmp_path, "bench_kill9.py", "--seed", "4", "--kills", "4", "--days", "1",
                   "--max-s", UNBOUNDED_S)
    assert found["kills"] >= 1 and found["finished"]
    assert found["physical_cuts"] >= 1 and found["valve_doses"] >= 1  # it did something
    assert found["repeated_cuts"] == 0 and found["cuts_off_plan"] == 0
    assert found["cuts_journaled_wrongly"] == 0
    assert found["lowered_moves"] == 0 and found["blade_on_moves"] == 0
    assert found["valve_open_moves"] == 0
    assert found["doses_twice_valve"] == 0 and found["doses_twice_journal"] == 0
    assert found["final_exit"] == 0


def test_link_faults_journal_what_happened_and_move_nothing_unsafely(tmp_path: Path) -> None:
    found = _bench(tmp_path, "bench_link_faults.py", "--seed", "4", "--trials", "1",
                   "--faults", "garble_reply", "usb_unplug", "board_reset",
                   "--max-s", UNBOUNDED_S, "--trial-max-s", UNBOUNDED_S)
    assert len(found["trials"]) == 3
    for trial in found["trials"]:  # each fault was injected into a session that ran
        assert trial["through"] and not trial["detail"].startswith("its session never"), trial
        assert trial["done"] > 0, trial
    totals = found["totals"]
    assert totals["wrongly"] == 0
    for unsafe in ("blade_travel", "valve_travel", "blade_homing", "lowered"):
        assert totals[unsafe] == 0, unsafe
