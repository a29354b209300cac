"""The history columns' units and labels as the JSON routes give them: engine.columns, read here,
never retyped. A route names the columns it serves; the page labels its axes and legends from what
it is served (static/job.js, static/compare.js)."""
from __future__ import annotations

from engine.columns import HISTORY_UNITS, column


def units(*names: str) -> dict[str, str]:
    """name -> the engine's unit of that history column."""
    return {k: HISTORY_UNITS[k] for k in names}


def labels(*names: str) -> dict[str, str]:
    """name -> the engine's label of that history column (for an axis or a legend)."""
    return {k: column(k).label for k in names}
