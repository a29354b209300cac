"""HDF5 results with an XDMF sidecar: written, read back equal, the whole plate mirrored with the
clamp marked, and a sidecar that readers (meshio here, ParaView by the same rules) open as points
with cells from a relative or an absolute path."""
import dataclasses
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from engine.io.hdf5 import mirror_to_full, read_result, read_snapshot, write_result, write_xdmf, xdmf_path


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


def test_whole_plate_is_the_model_mirrored_with_the_clamp_marked(tmp_path, tiny_hemi_150):
    r = tiny_hemi_150
    assert r.symmetry == "quarter"
    path = write_result(r, tmp_path / "run.h5")
    n = r.n_points
    with h5py.File(path) as f:
        p = f["plate"]
        ref = p["reference"][()]
        assert ref.shape == (4 * n, 3) and p.attrs["mirrored_from"] == "quarter"
        # every quadrant is there once: the mirror images of each model point
        for sx, sy in ((1, 1), (-1, 1), (1, -1), (-1, -1)):
            np.testing.assert_array_equal(np.sort(ref[(np.sign(ref[:, 0]) == sx) & (np.sign(ref[:, 1]) == sy), 2]),
                                          np.sort(r.reference[:, 2]))
        idx = p["model_index"][()]
        np.testing.assert_array_equal(np.abs(ref), np.abs(r.reference[idx]))
        clamped = p["clamped"][()]
        assert clamped.dtype == np.uint8 and clamped.sum() == 4 * r.fixed.sum() > 0
        np.testing.assert_array_equal(clamped, r.fixed[idx])
        # the clamp is the rim: every clamped point lies farther out than every free one
        radius = np.hypot(ref[:, 0], ref[:, 1])
        assert radius[clamped == 1].min() > radius[clamped == 0].max()
        np.testing.assert_array_equal(p["time"][()], [s.time for s in r.snapshots])
        last = r.snapshots[-1]
        g = p[f"snapshots/{len(r.snapshots) - 1}"]
        np.testing.assert_array_equal(g["damage"][()], last.damage[idx])
        for name in ("position", "displacement", "velocity"):
            full = g[name][()]
            model = getattr(last, name)[idx]
            # a mirrored vector flips the components normal to the mirror planes
            np.testing.assert_array_equal(np.abs(full), np.abs(model), err_msg=name)
            np.testing.assert_array_equal(full[:, 2], model[:, 2], err_msg=name)
        np.testing.assert_array_equal(np.sign(g["position"][()][:, :2]), np.sign(ref[:, :2]))
        assert f[f"snapshots/{len(r.snapshots) - 1}/velocity"].shape == (n, 3)
    back = read_snapshot(path, len(r.snapshots) - 1)
    np.testing.assert_array_equal(back.velocity, last.velocity)


def test_a_full_model_links_its_plate_to_the_model_datasets(tmp_path, tiny_hemi_150):
    full = dataclasses.replace(tiny_hemi_150, symmetry="full")  # the writer's full-model path
    path = write_result(full, tmp_path / "full.h5")
    with h5py.File(path) as f:
        assert f["plate"].get("reference", getlink=True).path == "/points/reference"
        assert f["plate/snapshots/0"].get("damage", getlink=True).path == "/snapshots/0/damage"
        np.testing.assert_array_equal(f["plate/clamped"][()], full.fixed)
        assert f["plate/vertices"].shape == (full.n_points, 1)
    root = ET.parse(xdmf_path(path)).getroot()
    assert root.find(".//Topology").attrib["NumberOfElements"] == str(full.n_points)


def xdmf_grids(path):
    return ET.parse(xdmf_path(path)).getroot().findall(".//Grid[@GridType='Uniform']")


def test_xdmf_topology_is_one_vertex_cell_per_point_of_the_whole_plate(tmp_path, tiny_hemi_150):
    path = write_result(tiny_hemi_150, tmp_path / "run.h5")
    n = 4 * tiny_hemi_150.n_points
    grids = xdmf_grids(path)
    with h5py.File(path) as f:
        for k, g in enumerate(grids):
            top = g.find("Topology")
            assert top.attrib == {"TopologyType": "Polyvertex", "NumberOfElements": str(n), "NodesPerElement": "1"}
            conn = top.find("DataItem")
            assert conn.attrib["Dimensions"] == f"{n} 1" and conn.attrib["NumberType"] == "Int"
            assert conn.text == "run.h5:/plate/vertices"  # relative to the .xdmf's folder
            np.testing.assert_array_equal(f["plate/vertices"][()][:, 0], np.arange(n))
            geo = g.find("Geometry/DataItem")
            assert geo.text == f"run.h5:/plate/snapshots/{k}/position" and geo.attrib["Dimensions"] == f"{n} 3"
            names = {a.attrib["Name"]: a for a in g.findall("Attribute")}
            assert set(names) == {"damage", "displacement", "velocity", "clamped"}
            assert names["clamped"].find("DataItem").attrib["NumberType"] == "UInt"
            assert float(g.find("Time").attrib["Value"]) == tiny_hemi_150.snapshots[k].time


@pytest.mark.parametrize("how", ["relative", "absolute"])
def test_meshio_reads_points_cells_and_arrays(tmp_path, tiny_hemi_150, monkeypatch, how):
    meshio = pytest.importorskip("meshio")
    r = tiny_hemi_150
    (tmp_path / "out").mkdir()
    path = write_result(r, tmp_path / "out" / "run.h5")
    monkeypatch.chdir(tmp_path)
    name = "out/run.xdmf" if how == "relative" else str(xdmf_path(path))
    with meshio.xdmf.TimeSeriesReader(name) as reader:
        points, cells = reader.read_points_cells()
        assert reader.num_steps == len(r.snapshots)
        assert points.shape == (4 * r.n_points, 3)
        assert [c.type for c in cells] == ["vertex"] and cells[0].data.shape == (4 * r.n_points, 1)
        t, data, _ = reader.read_data(reader.num_steps - 1)
    assert t == r.snapshots[-1].time
    assert data["damage"].max() == r.snapshots[-1].damage.max() > 0.5
    assert data["clamped"].sum() == 4 * r.fixed.sum()
    assert data["velocity"].shape == data["displacement"].shape == (4 * r.n_points, 3)


def test_an_older_file_without_the_plate_still_gets_a_sidecar(tmp_path, tiny_hemi_150):
    path = write_result(tiny_hemi_150, tmp_path / "old.h5")
    with h5py.File(path, "a") as f:
        del f["plate"]
    write_xdmf(path)
    grids = xdmf_grids(path)
    assert len(grids) == len(tiny_hemi_150.snapshots)
    assert grids[0].find("Topology").attrib["NumberOfElements"] == str(tiny_hemi_150.n_points)
    assert grids[0].find("Geometry/DataItem").text == "old.h5:/snapshots/0/position"


def test_a_folder_without_room_refuses_before_hdf5_starts(tmp_path, tiny_hemi_150):
    """HDF5 running out of space mid-file can crash the process: write_result checks first."""
    import errno
    import os
    import shutil
    import subprocess

    from engine.io.hdf5 import raw_bytes

    small = tmp_path / "small"
    small.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(small)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        assert raw_bytes(tiny_hemi_150) > shutil.disk_usage(small).free
        with pytest.raises(OSError) as e:
            write_result(tiny_hemi_150, small / "run.h5")
        assert e.value.errno == errno.ENOSPC and "needs up to" in str(e.value)
        assert list(small.iterdir()) == []  # nothing half-written
    finally:
        subprocess.run(["umount", "-l", str(small)], capture_output=True)


def test_an_xdmf_name_for_the_fields_is_refused_before_anything_is_written(tmp_path, tiny_hemi_150):
    target = tmp_path / "run.xdmf"  # the sidecar's name: writing it would replace the HDF5 file
    with pytest.raises(ValueError, match="use .h5"):
        write_result(tiny_hemi_150, target)
    assert list(tmp_path.iterdir()) == []
