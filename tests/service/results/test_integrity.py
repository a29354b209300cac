"""The integrity check's history columns are the engine's (engine.columns), less the ones no reader
needs: a file missing any other column is corrupt, one missing only those is served."""
from __future__ import annotations

import shutil

import h5py
import pytest

from engine.columns import HISTORY_FIELDS, LEDGER_TERMS
from engine.io.hdf5 import write_result
from service.results.integrity import OPTIONAL_HISTORY, REQUIRED_HISTORY, ResultCorrupt, check_structure


@pytest.fixture(scope="module")
def good(tmp_path_factory, tiny_hemi_150):
    path = write_result(tiny_hemi_150, tmp_path_factory.mktemp("integrity") / "r.h5", xdmf=False)
    check_structure(path)
    return path


def without(good, tmp_path, name):
    path = tmp_path / f"without-{name}.h5"
    shutil.copy(good, path)
    with h5py.File(path, "a") as f:
        del f["history"][name]
    return path


def test_the_required_columns_are_the_engine_s_less_the_optional_ones():
    assert set(OPTIONAL_HISTORY) < set(HISTORY_FIELDS)  # a typo here would require nothing less
    assert REQUIRED_HISTORY == tuple(k for k in HISTORY_FIELDS if k not in OPTIONAL_HISTORY)
    assert set(LEDGER_TERMS) <= set(REQUIRED_HISTORY)  # the energy figure reads every term
    # every stored file holds these ten (the engine wrote all twelve columns from its first version);
    # a column the engine adds must be decided on here, or files written before it read as corrupt
    assert REQUIRED_HISTORY == ("time", "tip_z", "velocity", "contact_force", "ke_projectile", "ke_plate",
                                "elastic", "plastic", "broken", "contact_loss")


@pytest.mark.parametrize("name", REQUIRED_HISTORY)
def test_a_file_missing_a_required_column_is_corrupt(good, tmp_path, name):
    with pytest.raises(ResultCorrupt, match=f"history/{name} is missing"):
        check_structure(without(good, tmp_path, name))


@pytest.mark.parametrize("name", OPTIONAL_HISTORY)
def test_a_file_missing_an_optional_column_is_good(good, tmp_path, name):
    check_structure(without(good, tmp_path, name))

