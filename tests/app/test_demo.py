"""A short garden cycle on the digital twin through the real application: days 25-40 of
both bed halves, pruning from day 30 every 5 days, then the report."""

from __future__ import annotations

import csv

import pytest

from drivers.farmbot.codec import CodecError, parse_command
from edge.app.demo import DemoOptions, DemoRun, run_demo
from edge.app.demo_report import write_report
from edge.app.journal import Journal
from edge.app.twin import world_of
from edge.garden.state import load_placement

DAYS = range(25, 41)


@pytest.fixture(scope="module")
def short_cycle(tmp_path_factory: pytest.TempPathFactory) -> DemoRun:
    import asyncio

    out = tmp_path_factory.mktemp("demo")
    options = DemoOptions(days=40, start_day=25, out=out, first_prune_day=30,
                          prune_every_days=5)
    return asyncio.run(run_demo(options))


def moves(run: DemoRun, name: str) -> list[tuple[float, float, float]]:
    half = next(h for h in run.halves if h.name == name)
    emulator = half.app.machinery.emulator  # type: ignore[attr-defined]
    found = []
    for line in emulator.received:
        try:
            command = parse_command(line)
        except CodecError:
            continue
        if command.code == "G00":
            found.append((command.get("X"), command.get("Y"), command.get("Z")))
    return found


def test_pruning_went_through_the_serial_link_and_the_tools(short_cycle: DemoRun) -> None:
    pruned = next(h for h in short_cycle.halves if h.name == "pruned")
    emulator = pruned.app.machinery.emulator  # type: ignore[attr-defined]
    motor_on = [line for line in emulator.received if line.startswith("F41 P48 V1")]
    cuts = [e for e in pruned.events if e["type"] == "pruned"]
    assert len(cuts) >= 4 and len(motor_on) >= len(cuts)
    world = world_of(pruned.app.machinery)
    assert world is not None and sum(bool(c.plants) for c in world.cuts) >= len(cuts) // 2
    assert world.cut_models["rotary"].reach_cm == pruned.app.config.twin.rotary_reach_cm
    assert any(p.taken for c in world.cuts for p in c.plants)
    unpruned = next(h for h in short_cycle.halves if h.name == "unpruned")
    unpruned_world = world_of(unpruned.app.machinery)
    assert unpruned_world is not None and unpruned_world.cuts == []


def test_the_pruned_half_ends_more_diverse(short_cycle: DemoRun) -> None:
    last = {}
    for half in short_cycle.halves:
        estimates = [e for e in half.events if e["type"] == "state estimated"]
        assert [e["day"] for e in estimates] == list(DAYS)
        last[half.name] = estimates[-1]
    assert last["pruned"]["diversity"] > last["unpruned"]["diversity"]
    assert last["pruned"]["coverage"] < last["unpruned"]["coverage"]


def test_no_command_left_the_limits(short_cycle: DemoRun) -> None:
    for half in short_cycle.halves:
        hw = half.app.config.hardware
        for x, y, z in moves(short_cycle, half.name):
            assert 0 <= x <= hw.x_max_mm and 0 <= y <= hw.y_max_mm
            assert hw.z_soil_mm <= z <= hw.z_safe_mm
    pruned = next(h for h in short_cycle.halves if h.name == "pruned")
    bed = load_placement("paper-20").bed
    for cut in world_of(pruned.app.machinery).cuts:  # type: ignore[union-attr]
        assert 0 <= cut.point_cm[0] <= bed.width_cm and 0 <= cut.point_cm[1] <= bed.height_cm


def test_the_journal_holds_every_action(short_cycle: DemoRun) -> None:
    plants = {p.id for p in load_placement("paper-20").plants}
    for half in short_cycle.halves:
        with Journal(short_cycle.options.out / half.name / "journal.sqlite") as journal:
            actions = journal.actions()
            for day in DAYS:
                watered = {a.plant for a in actions
                           if a.day == day and a.action == "irrigate" and a.status == "done"}
                assert watered == plants, (half.name, day)
            assert {r["day"] for r in journal.rows("states")} == set(DAYS)
            assert all(a.status in ("done", "skipped", "failed") for a in actions)
            prunes = [a for a in actions if a.action == "prune"]
            if half.name == "pruned":
                assert {a.day for a in prunes} == {30, 35}
                done = [a for a in prunes if a.status == "done"]
                assert len(journal.rows("prunes")) >= len(done) > 0
            else:
                assert prunes == []
            assert {r["day"] for r in journal.rows("doses")} == set(DAYS)
            # the days grown by the protocol before the start are not the service's misses
            tasks = journal.rows("tasks")
            before = [t for t in tasks if t["day"] < min(DAYS)]
            assert before and {t["status"] for t in before} == {"skipped"}
            assert "grown by the protocol" in before[0]["reason"]
            assert not [t for t in tasks if t["status"] == "missed"]


def test_the_report(short_cycle: DemoRun) -> None:
    summary = write_report(short_cycle)
    out = summary.parent
    text = summary.read_text()
    for name in ("coverage_diversity.png", "prunes.csv", "series.csv", "overlay_day30.png",
                 "overlay_day40.png"):
        assert (out / name).is_file(), name
        assert f"({name})" in text, f"the summary does not link {name}"
    assert (out / "table_ii.md").read_text() in text  # the table is on the page
    assert "| **diversity** |" in text and "Perception against the truth" in text
    with (out / "series.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * len(DAYS)
    assert all(0 < float(r["true_coverage"]) <= 1 for r in rows)
    with (out / "prunes.csv").open() as f:
        prunes = list(csv.DictReader(f))
    assert prunes and {p["status"] for p in prunes} <= {"done", "skipped", "failed"}
    assert not (out / "overlay_day20.png").exists()  # day 20 was not run
    with (out / "table_ii.csv").open() as f:
        table = list(csv.reader(f))
    assert table[0][0] == "plant type" and [r[0] for r in table[-2:]] == ["diversity",
                                                                          "coverage"]
    for row in table[1:]:
        assert all(v == "" or 0 <= float(v) <= 1 for v in row[1:]), row  # numbers only
    disks = [table[0].index("unpruned disks"), table[0].index("pruned disks")]
    assert all(row[i] != "" for row in table[1:] for i in disks)  # the simulator's view too


def test_a_gardens_own_report_from_its_journal(short_cycle: DemoRun, tmp_path,
                                                capsys) -> None:
    """`polyprune report` on the pruned half's journal and captures, as for a real garden:
    the figures are the journal's, for the days asked, drawn by the demo's own code."""
    import json
    import shutil

    from edge.cli import main

    half = short_cycle.options.out / "pruned"
    # the journal and the archive copied elsewhere, as a grower would back them up
    copy = tmp_path / "backup"
    shutil.copytree(half, copy)
    out = tmp_path / "report"
    assert main(["report", "--db", str(copy / "journal.sqlite"), "--images",
                 str(copy / "images"), "--out", str(out), "--from-day", "28",
                 "--to-day", "40"]) == 0
    with Journal(copy / "journal.sqlite") as journal:
        metrics = {r["day"]: r for r in journal.rows("metrics")}
        prunes = [a for a in journal.actions() if a.action == "prune" and 28 <= a.day <= 40]
        doses = [r for r in journal.rows("doses") if 28 <= r["day"] <= 40]
    with (out / "series.csv").open() as f:
        series = list(csv.DictReader(f))
    assert [int(r["day"]) for r in series] == list(range(28, 41))
    assert [float(r["diversity"]) for r in series] == [metrics[d]["diversity"]
                                                       for d in range(28, 41)]
    assert sum(float(r["water_ml"]) for r in series) == sum(r["dose_ml"] for r in doses) > 0
    with (out / "table_ii.csv").open() as f:
        table = list(csv.reader(f))
    assert table[0] == ["plant type", "paper 1L (no pruning)", "paper 1R (rotary)",
                        "day 40: image", "day 40: tracked disks"]
    image = {row[0]: row[3] for row in table[1:]}
    assert float(image["diversity"]) == metrics[40]["diversity"]
    for name, share in json.loads(metrics[40]["normalised"]).items():
        assert float(image[name]) == pytest.approx(share)
    with (out / "prunes.csv").open() as f:
        assert len(list(csv.DictReader(f))) == len(prunes) > 0
    with (out / "doses.csv").open() as f:
        assert len(list(csv.DictReader(f))) == len(doses)
    text = (out / "summary.md").read_text()
    for name in ("coverage_diversity.png", "overlay_day30.png", "overlay_day40.png"):
        assert (out / name).is_file() and f"({name})" in text, name
    assert "Water:" in text and "cuts planned" in text
    # the demo's own report shows the same pipeline figures for day 40
    write_report(short_cycle)  # (whichever test ran first)
    with (short_cycle.options.out / "table_ii.csv").open() as f:
        demo = {row[0]: row for row in csv.reader(f)}
    column = demo["plant type"].index("pruned")
    assert float(demo["diversity"][column]) == float(image["diversity"])
    # a cycle the journal does not hold, and a day range with nothing estimated
    assert main(["report", "--db", str(copy / "journal.sqlite"), "--out", str(out),
                 "--cycle", "7"]) == 2
    assert main(["report", "--db", str(copy / "journal.sqlite"), "--out", str(out),
                 "--from-day", "50"]) == 2
    errors = capsys.readouterr().err
    assert "no cycle 7 (cycles: 1)" in errors and "no estimated day from day 50\n" in errors
