"""The state machine's transitions and refusals, and command validation."""

from __future__ import annotations

import pytest

from edge.app.commands import CommandError, IrrigateCommand, PruneCommand, parse_command
from edge.app.machine import AppState, IllegalTransition, Machine


def test_transitions_are_logged_and_illegal_ones_refused() -> None:
    machine = Machine()
    seen: list[tuple[str, str, str]] = []
    machine.listen(lambda old, new, why: seen.append((old.value, new.value, why)))
    machine.to(AppState.IDLE, "up")
    machine.to(AppState.PRUNING, "prune day")
    machine.to(AppState.PAUSED, "pause")
    assert machine.paused_from == AppState.PRUNING
    assert machine.resume("resume") == AppState.PRUNING
    machine.to(AppState.ESTOPPED, "estop")
    assert seen[-1] == ("pruning", "e-stopped", "estop")
    with pytest.raises(IllegalTransition):
        machine.to(AppState.PRUNING, "no: e-stopped")
    assert len(seen) == 5


@pytest.mark.parametrize(("state", "command", "reason"), [
    (AppState.ESTOPPED, "prune", "cannot trigger prune while e-stopped: unlock first"),
    (AppState.ESTOPPED, "irrigate", "cannot trigger irrigate while e-stopped: unlock first"),
    (AppState.FAULT, "capture", "cannot trigger capture while in fault: unlock first"),
    (AppState.IDLE, "pause", "cannot pause while idle: nothing is running"),
    (AppState.IDLE, "resume", "cannot resume while idle: not paused"),
    (AppState.IDLE, "unlock", "cannot unlock while idle: nothing to unlock"),
    (AppState.PRUNING, "irrigate", "cannot trigger irrigate while pruning: wait until idle"),
    (AppState.PAUSED, "prune", "cannot trigger prune while paused: resume first"),
    (AppState.STARTING, "prune", "cannot trigger prune while starting"),
])
def test_refusals_have_reasons(state: AppState, command: str, reason: str) -> None:
    machine = Machine()
    machine.state = state
    assert machine.refusal(command) == reason


def test_allowed_commands() -> None:
    machine = Machine()
    machine.state = AppState.IDLE
    assert machine.refusal("prune") is None and machine.refusal("estop") is None
    machine.state = AppState.ESTOPPED
    assert machine.refusal("unlock") is None and machine.refusal("estop") is None
    machine.state = AppState.IRRIGATING
    assert machine.refusal("pause") is None


def test_commands_are_validated() -> None:
    assert parse_command("prune", b"{}") == PruneCommand()
    for everything in ("prune", "irrigate"):  # an empty message never means every plant
        with pytest.raises(CommandError, match=r"empty payload: send \{\}"):
            parse_command(everything, b"")
    assert parse_command("pause", b"") is not None
    with pytest.raises(CommandError, match="nested too deeply"):
        parse_command("prune", b"[" * 8000 + b"]" * 8000)
    with pytest.raises(CommandError, match="payload of 20000 bytes"):
        parse_command("irrigate", b" " * 20_000)
    cmd = parse_command("prune", b'{"plant": "kale_1", "rate": 0.2, "id": "7"}')
    assert isinstance(cmd, PruneCommand) and cmd.plant == "kale_1" and cmd.id == "7"
    cmd = parse_command("irrigate", b'{"plants": ["a"], "dose_ml": 50}')
    assert isinstance(cmd, IrrigateCommand) and cmd.dose_ml == 50
    for name, payload, fragment in [
        ("prune", b"[1]", "JSON object"),
        ("prune", b'{"rate": 1.5}', "prune: rate: Input should be less than 1"),
        ("irrigate", b'{"plants": []}', "irrigate: plants"),
        ("estop", b'{"now": 1}', "estop: now: Extra inputs are not permitted"),
        ("dance", b"", "unknown command 'dance'"),
        ("pause", b"\xff\xfe", "not JSON"),
    ]:
        with pytest.raises(CommandError, match=fragment):
            parse_command(name, payload)


def test_a_pause_holds_while_the_action_moves_on_to_its_next_phase() -> None:
    machine = Machine()
    machine.to(AppState.IDLE, "up")
    machine.to(AppState.SENSING, "estimate")
    machine.to(AppState.PAUSED, "pause command")
    machine.to(AppState.PLANNING, "the estimate is done")  # the worker's job finished
    machine.to(AppState.PRUNING, "planned")
    assert machine.state == AppState.PAUSED and machine.paused_from == AppState.PRUNING
    assert machine.refusal("resume") is None
    machine.resume("resume command")
    assert machine.state == AppState.PRUNING
