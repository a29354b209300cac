"""The figures' ledger: every term of the engine's table (engine.columns), its label the engine's, its
colour the figures' own, keyed by the engine's name."""
from __future__ import annotations

from engine.columns import LEDGER_TERMS, column
from service.results.render import LEDGER, LEDGER_COLOURS, LEDGER_STYLE


def test_the_figures_style_every_ledger_term_of_the_engine_by_its_name():
    assert set(LEDGER_COLOURS) == set(LEDGER_TERMS) and list(LEDGER_STYLE) == list(LEDGER_TERMS)
    assert all(LEDGER_STYLE[k] == (column(k).label, LEDGER_COLOURS[k]) for k in LEDGER_TERMS)
    # the energy figure stacks every term the sheet holds or dissipated, the projectile's apart
    assert {k for k, _ in LEDGER} == {k for k in LEDGER_TERMS if column(k).of == "sheet"}
