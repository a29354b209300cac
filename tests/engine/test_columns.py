"""The table of history columns (engine/columns.py) is what a run records, what its HDF5 file's units
say and what its ledger sums: checked against a real tiny run, so a column added, renamed or
mis-flagged in one place and not the other fails here."""
import json
import math

import h5py
import pytest

from engine.columns import HISTORY, HISTORY_FIELDS, HISTORY_UNITS, LEDGER_TERMS, LEDGER_UNIT, column, column_table
from engine.io.hdf5 import write_result
from engine.model import build_model
from engine.solver.stepper import Stepper


def test_the_run_records_exactly_the_table_s_columns_in_its_order(tiny_hemi_150):
    assert tuple(tiny_hemi_150.history.columns) == HISTORY_FIELDS == tuple(c.name for c in HISTORY)
    assert len(set(HISTORY_FIELDS)) == len(HISTORY_FIELDS)


def test_the_ledger_books_the_table_s_terms_and_they_close_against_the_impact_energy(tiny_hemi_150):
    scene = tiny_hemi_150.scene
    run = Stepper(build_model(scene))
    run.advance(20)
    e = run.ledger()
    assert set(e) == set(LEDGER_TERMS) | {"balance_error", "mechanical_error"}
    # the terms flagged in the table are the whole ledger: they sum to E0 = 1/2 M v0^2 up to the
    # row's balance error, on every row of a real run
    h = tiny_hemi_150.history
    p = scene.projectile
    e0 = 0.5 * p.mass * p.impact_velocity ** 2
    for i in (0, len(h) // 2, len(h) - 1):
        total = math.fsum(float(h[k][i]) for k in LEDGER_TERMS)
        assert abs(e0 - total) / e0 == pytest.approx(float(h["balance_error"][i]), rel=1e-9, abs=1e-15)
    assert all(HISTORY_UNITS[k] == "J" == LEDGER_UNIT for k in LEDGER_TERMS)
    assert {c.name for c in HISTORY if c.unit == "J"} == set(LEDGER_TERMS)


def test_the_hdf5_units_are_the_table_s(tmp_path, tiny_hemi_150):
    path = write_result(tiny_hemi_150, tmp_path / "r.h5", xdmf=False)
    with h5py.File(path, "r") as f:
        units = {k: f["history"][k].attrs["units"] for k in f["history"]}
    assert units == HISTORY_UNITS


def test_the_table_is_json_for_readers_outside_the_engine():
    table = json.loads(json.dumps(column_table()))
    assert [c["name"] for c in table] == list(HISTORY_FIELDS)
    assert all(set(c) == {"name", "unit", "label", "description", "ledger", "of"} for c in table)
    assert all(c["label"] and c["description"] and c["unit"] for c in table)
    assert [c["name"] for c in table if c["ledger"] is not None] == list(LEDGER_TERMS)
    assert column("contact_force").unit == "N" and column("velocity").label == "projectile velocity"
    with pytest.raises(KeyError):
        column("speed")
