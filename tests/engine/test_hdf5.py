"""HDF5 results with an XDMF sidecar: written, read back equal, and the sidecar points at real data."""
import xml.etree.ElementTree as ET

import h5py
import numpy as np

from engine.io.hdf5 import mirror_to_full, read_result, read_snapshot, write_result, xdmf_path


def test_roundtrip(tmp_path, tiny_hemi_150):
    r = tiny_hemi_150
    path = write_result(r, tmp_path / "run.h5")
    back = read_result(path)
    assert back.summary == r.summary()
    assert back.symmetry == r.symmetry
    for k, col in r.history.columns.items():
        np.testing.assert_array_equal(back.history[k], col)
    assert len(back.snapshots) == len(r.snapshots)
    for a, b in zip(back.snapshots, r.snapshots):
        assert a.time == b.time
        np.testing.assert_array_equal(a.damage, b.damage)
        np.testing.assert_array_equal(a.position, b.position)
    k = len(r.snapshots) - 1
    np.testing.assert_array_equal(read_snapshot(path, k).displacement, r.snapshots[k].displacement)
    assert not (tmp_path / "run.h5.part").exists()  # written atomically


def test_xdmf_references_existing_datasets(tmp_path, tiny_hemi_150):
    path = write_result(tiny_hemi_150, tmp_path / "run.h5")
    root = ET.parse(xdmf_path(path)).getroot()
    grids = root.findall(".//Grid[@GridType='Uniform']")
    assert len(grids) == len(tiny_hemi_150.snapshots)
    with h5py.File(path) as f:
        for item in root.iter("DataItem"):
            fname, ds = item.text.split(":")
            assert fname == path.name
            dims = tuple(int(d) for d in item.attrib["Dimensions"].split())
            assert f[ds].shape == dims
        assert f["snapshots/0/damage"].compression == "gzip"
    times = [float(g.find("Time").attrib["Value"]) for g in grids]
    assert times == sorted(times)


def test_mirror_to_full_quadruples_a_quarter():
    pts = np.array([[1.0, 2.0, 0.5]])
    full, vals = mirror_to_full(pts, np.array([0.3]), "quarter")
    assert full.shape == (4, 3) and set(map(tuple, full[:, :2])) == {(1, 2), (-1, 2), (1, -2), (-1, -2)}
    assert np.all(vals == 0.3)
    assert mirror_to_full(pts, None, "full")[0] is pts
