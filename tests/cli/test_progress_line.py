"""The CLI's progress line (pdimpact.cli.Progress) says when and why the run stopped, in µs, and
nothing for a run over before the bar showed."""
from __future__ import annotations

import io

from pdimpact.cli import Progress


def bar_text(calls, finished) -> str:
    out = io.StringIO()  # not a tty: one line per report
    bar = Progress(out, after=0.0)
    for f, t in calls:
        bar(f, t)
    bar.finished(*finished)
    bar.close()
    return out.getvalue()


def test_cli_line_says_when_and_why_it_stopped():
    text = bar_text([(0.3, 20e-6), (1.0, 61.7e-6)], ("perforated", 61.7e-6, 61.7e-6))
    lines = text.splitlines()
    assert "µs" in lines[0] and " us " not in text
    assert lines[-1].endswith("100.0%  decided at 61.7 µs: perforated"), lines
    undecided = bar_text([(1.0, 1e-3)], ("undecided", None, 1e-3)).splitlines()[-1]
    assert "undecided: reached the cap at 1000.0 µs" in undecided
    # a run over before the bar showed says nothing on stderr (stdout has the outcome)
    quiet = io.StringIO()
    bar = Progress(quiet, after=60.0)
    bar(1.0, 5e-5)
    bar.finished("perforated", 5e-5, 5e-5)
    assert quiet.getvalue() == ""
