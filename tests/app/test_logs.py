"""Log lines: one per record, with the syslog priority under systemd, and events as
`type: key=value` lines at a level that says how much they matter."""

from __future__ import annotations

import logging
import subprocess
import sys

from edge.logs import JournalFormatter, event_level, event_line, priority


def record(level: int, message: str) -> logging.LogRecord:
    return logging.LogRecord("edge.app", level, __file__, 1, message, None, None)


def test_journal_lines_carry_the_priority_and_stay_one_line():
    f = JournalFormatter("%(name)s: %(message)s")
    assert f.format(record(logging.ERROR, "camera: no frame")) == "<3>edge.app: camera: no frame"
    assert f.format(record(logging.WARNING, "a\nb")) == "<4>edge.app: a | b"
    assert [priority(v) for v in (logging.DEBUG, logging.INFO, logging.CRITICAL)] == [7, 6, 2]


def test_events_are_key_value_lines_not_dicts():
    doc = {"type": "state estimated", "cycle": 2, "day": 31, "coverage": 0.41,
           "normalised": {"kale": 0.1}, "reason": "two words"}
    assert event_line(doc) == ('state estimated: cycle=2 day=31 coverage=0.41'
                               ' normalised={"kale":0.1} reason="two words"')
    assert event_level(doc) == logging.INFO
    assert event_level({"type": "error", "source": "camera"}) == logging.ERROR
    assert event_level({"type": "transition", "new": "e-stopped"}) == logging.ERROR
    assert event_level({"type": "servo failed"}) == logging.WARNING
    assert event_level({"type": "prune skipped"}) == logging.WARNING
    assert event_level({"type": "missed"}) == logging.INFO  # the runner warns in its own line


def test_under_systemd_the_command_writes_priority_prefixes():
    code = ("import logging, sys; from edge.logs import configure; configure(logging.INFO);"
            " logging.getLogger('edge.x').error('bad'); logging.getLogger('edge.x').info('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"JOURNAL_STREAM": "8:1234", "PATH": "/usr/bin:/bin"})
    assert out.stderr.splitlines() == ["<3>edge.x: bad", "<6>edge.x: ok"]
    plain = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env={"PATH": "/usr/bin:/bin"})
    assert plain.stderr.splitlines()[0].endswith(" ERROR edge.x: bad")
