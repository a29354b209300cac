"""Result <-> HDF5 (h5py, gzip), with an XDMF sidecar (engine.io.xdmf) so ParaView opens the
whole plate as a time series of points with named arrays. Layout, units and what reads it:
docs/results.md ("HDF5 layout").

  /            attrs: summary (JSON of Result.summary()), scene (canonical JSON), symmetry, outcome, ...
  /history/<column>          1-D float64, see engine.columns.HISTORY
  the model that ran (a quarter or half of the plate where symmetry allowed):
  /points/reference (n,3) m;  /points/fixed (n,) uint8 (1: clamped)
  /snapshots/<k>/position (n,3) m, displacement (n,3) m, velocity (n,3) m/s, damage (n,) -;  attrs: time (s)
  the whole plate, mirrored from the model (for ParaView and other readers):
  /plate/reference (N,3) m, clamped (N,) uint8, model_index (N,) int64, vertices (N,1) int64, time (K,) s
  /plate/snapshots/<k>/position, displacement, velocity, damage as above with N points;  attrs: time (s)
"""
from __future__ import annotations

import errno
import json
import os
import shutil
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from ..columns import HISTORY_UNITS
from ..result import Result
from .xdmf import write_xdmf, xdmf_path

# fletcher32: a checksum per chunk, so a read of a damaged chunk fails (OSError) instead of
# returning wrong numbers; every dataset is chunked (gzip needs it, the small ones ask for it)
_GZ = dict(compression="gzip", compression_opts=4, shuffle=True, fletcher32=True)
_CHECKED = dict(chunks=True, fletcher32=True)
# HDF5 1.10 object headers carry checksums too: a flipped attribute (a snapshot's time, the
# summary) fails to open instead of being read wrong; readers need HDF5 >= 1.10 (2017)
_LIBVER = ("v110", "latest")
# the `units` attribute of each dataset, by its name (SI; "-" dimensionless, "1" a count or an index):
# the history's columns (engine.columns), then the points' and snapshots' fields
UNITS = {**HISTORY_UNITS, "reference": "m", "fixed": "1", "clamped": "1", "model_index": "1", "vertices": "1",
         "position": "m", "displacement": "m", "damage": "-"}
# the fields of a snapshot, each in the model's group and in the plate's; vectors mirror with the points
_VECTORS = ("position", "displacement", "velocity")


def raw_bytes(result: Result) -> int:
    """Bytes of every array write_result stores, before compression (float64 fields compress
    little: about what the file takes), plus 1 MiB of headers and history."""
    n, k = len(result.reference), len(result.snapshots)
    plate_n = len(mirror_to_full(result.reference[:1], None, result.symmetry)[0]) * n
    per_point = 3 * 8 * len(_VECTORS) + 8  # float64 vectors and damage
    copies = 0 if plate_n == n else 1      # a full model's plate is links
    return (n + copies * plate_n) * per_point * k + (plate_n + n) * 48 + 2**20


def write_result(result: Result, path: str | os.PathLike, xdmf: bool = True) -> Path:
    """Write atomically (temporary file, then rename) so a reader never sees half a file. Raises
    OSError(ENOSPC) before writing when the folder has less room than raw_bytes: HDF5 running
    out of space mid-file can crash the process instead of raising."""
    path = Path(path)
    if xdmf and xdmf_path(path) == path:  # the sidecar would replace the fields it points at
        raise ValueError(f"{path.name}: an .xdmf name for the HDF5 file; use .h5 (the .xdmf goes beside it)")
    need, free = raw_bytes(result), shutil.disk_usage(path.parent).free
    if free < need:
        raise OSError(errno.ENOSPC, f"No space left on device: {path.name} needs up to {need:,} bytes, "
                                    f"{free:,} are free in {path.parent}")
    tmp = path.with_name(path.name + ".part")
    with h5py.File(tmp, "w", libver=_LIBVER) as f:
        f.attrs["summary"] = json.dumps(result.summary())
        f.attrs["scene"] = result.scene.canonical_json()
        f.attrs["symmetry"] = result.symmetry
        f.attrs["outcome"] = result.outcome
        f.attrs["decided"] = result.decided
        f.attrs["dt_stable"] = result.dt_stable
        f.attrs["mechanical_balance_error"] = result.mechanical_balance_error
        h = f.create_group("history")
        for k, v in result.history.columns.items():
            h.create_dataset(k, data=v, **_GZ)
        p = f.create_group("points")
        p.create_dataset("reference", data=result.reference, **_GZ)
        p.create_dataset("fixed", data=result.fixed, **_GZ)
        s = f.create_group("snapshots")
        for k, snap in enumerate(result.snapshots):
            g = s.create_group(str(k))
            g.attrs["time"] = snap.time
            for name in _VECTORS:
                g.create_dataset(name, data=getattr(snap, name), **_GZ)
            g.create_dataset("damage", data=snap.damage, **_GZ)
        _write_plate(f, result)
        _describe(f, result)
    os.replace(tmp, path)
    if xdmf:
        write_xdmf(path)
    return path


def _write_plate(f: h5py.File, result: Result) -> None:
    """/plate: the model's points and snapshots mirrored to the whole plate. A full model's plate
    datasets are links to the model's (no second copy)."""
    sym, n = result.symmetry, len(result.reference)
    plate = f.create_group("plate")
    plate.attrs["mirrored_from"] = sym
    reference, _ = mirror_to_full(result.reference, None, sym)
    copies = len(reference) // n
    full = copies == 1
    _put(plate, "reference", reference, "/points/reference" if full else None)
    _put(plate, "clamped", np.tile(result.fixed, copies), "/points/fixed" if full else None)
    plate.create_dataset("model_index", data=np.tile(np.arange(n, dtype=np.int64), copies), **_GZ)
    # the XDMF topology: one vertex cell per point
    plate.create_dataset("vertices", data=np.arange(len(reference), dtype=np.int64).reshape(-1, 1), **_GZ)
    plate.create_dataset("time", data=np.array([s.time for s in result.snapshots], dtype=np.float64), **_CHECKED)
    snaps = plate.create_group("snapshots")
    for k, snap in enumerate(result.snapshots):
        g = snaps.create_group(str(k))
        g.attrs["time"] = snap.time
        for name in _VECTORS:
            _put(g, name, mirror_to_full(getattr(snap, name), None, sym)[0], f"/snapshots/{k}/{name}" if full else None)
        _put(g, "damage", np.tile(snap.damage, copies), f"/snapshots/{k}/damage" if full else None)


def _describe(f: h5py.File, result: Result) -> None:
    """Provenance and units, added once every dataset is written: the file's creation date and
    engine version, and a `units` attribute on each dataset (a soft link shares its target's)."""
    f.attrs["created"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    f.attrs["engine_version"] = result.engine_version

    def label(name: str, obj) -> None:
        if isinstance(obj, h5py.Dataset):
            obj.attrs["units"] = UNITS.get(name.rsplit("/", 1)[-1], "-")
    f.visititems(label)  # visits each object once, links to it not again


def _put(group: h5py.Group, name: str, data: np.ndarray, link: str | None) -> None:
    if link is not None:
        group[name] = h5py.SoftLink(link)
    else:
        group.create_dataset(name, data=data, **_GZ)


@dataclass(frozen=True)
class StoredSnapshot:
    time: float
    position: np.ndarray | None      # None: read without the fields (read_result(snapshots=False))
    displacement: np.ndarray | None
    damage: np.ndarray | None
    velocity: np.ndarray | None = None  # m/s; None in files written before velocities were stored


@dataclass(frozen=True)
class StoredResult:
    summary: dict
    scene: dict
    symmetry: str
    history: dict
    reference: np.ndarray
    fixed: np.ndarray
    snapshots: list

    @property
    def snapshot_times(self) -> list:
        return [s.time for s in self.snapshots]


def read_result(path: str | os.PathLike, snapshots: bool = True) -> StoredResult:
    with h5py.File(path, "r") as f:
        snaps = []
        if snapshots:
            for k in sorted(f["snapshots"], key=int):
                g = f["snapshots"][k]
                snaps.append(_stored(g))
        else:
            for k in sorted(f["snapshots"], key=int):
                snaps.append(StoredSnapshot(float(f["snapshots"][k].attrs["time"]), None, None, None))
        return StoredResult(
            summary=json.loads(f.attrs["summary"]), scene=json.loads(f.attrs["scene"]),
            symmetry=str(f.attrs["symmetry"]),
            history={k: f["history"][k][()] for k in f["history"]},
            reference=f["points/reference"][()], fixed=f["points/fixed"][()], snapshots=snaps)


def read_history(path: str | os.PathLike) -> tuple[dict, dict]:
    """(summary, history columns) without touching the point fields."""
    with h5py.File(path, "r") as f:
        return json.loads(f.attrs["summary"]), {k: f["history"][k][()] for k in f["history"]}


def snapshot_times(path: str | os.PathLike) -> list:
    """Times of the stored snapshots, s, in order."""
    with h5py.File(path, "r") as f:
        return [float(f["snapshots"][k].attrs["time"]) for k in sorted(f["snapshots"], key=int)]


def read_snapshot(path: str | os.PathLike, k: int) -> StoredSnapshot:
    """One snapshot without loading the others."""
    with h5py.File(path, "r") as f:
        if str(k) not in f["snapshots"]:
            raise KeyError(k)
        return _stored(f["snapshots"][str(k)])


def _stored(g: h5py.Group) -> StoredSnapshot:
    velocity = g["velocity"][()] if "velocity" in g else None
    return StoredSnapshot(float(g.attrs["time"]), g["position"][()], g["displacement"][()], g["damage"][()], velocity)


def mirror_to_full(points: np.ndarray, values: np.ndarray | None, symmetry: str):
    """Expand a quarter model's points (x > 0, y > 0), or a half model's (y > 0), and values to the
    whole plate, for display. points may be any (n, 3) vectors (displacements, velocities): they
    mirror the same way. The copies come in order: the model, then its mirror images."""
    if symmetry not in ("half", "quarter"):
        return points, values
    sx = np.array([[1, 1, 1], [1, -1, 1]] + ([[-1, 1, 1], [-1, -1, 1]] if symmetry == "quarter" else []),
                  dtype=points.dtype)
    full = np.concatenate([points * s for s in sx])
    return full, (None if values is None else np.concatenate([values] * len(sx)))
