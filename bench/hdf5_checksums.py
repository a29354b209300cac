"""What the result file's checksums cost: write time and size of engine.io.hdf5.write_result with
fletcher32 on every dataset and HDF5 1.10 object headers (checksummed metadata), against the same
file without them (the options before issue 21), and the read time of the routes' readers.

    .venv/bin/python bench/hdf5_checksums.py --repeats 7
    .venv/bin/python bench/hdf5_checksums.py --dx 0.25e-3 --snapshots 20

One short simulation gives the Result (a tiny plate; --dx and --snapshots make it larger: the
arrays are what is written, the run is cut short by --max-time); each variant then writes it
--repeats times, alternating, into a temporary folder. Median times, bytes of the file.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--dx", type=float, default=None, help="lattice spacing, m (tiny: 0.5e-3)")
    ap.add_argument("--snapshots", type=int, default=10)
    ap.add_argument("--max-time", type=float, default=20e-6, help="simulated time, s (the run, not the file)")
    args = ap.parse_args()

    from engine import preset, simulate
    from engine.io import hdf5

    numerics = {"snapshots": args.snapshots, "max_time": args.max_time}
    if args.dx:
        numerics["dx"] = args.dx
    result = simulate(preset("tiny", nose="conical", impact_velocity=150.0, numerics=numerics))
    checked = (hdf5._GZ, hdf5._CHECKED, hdf5._LIBVER)
    plain = ({k: v for k, v in hdf5._GZ.items() if k != "fletcher32"}, {}, None)
    variants = {"checksums (now)": checked, "none (before)": plain}
    times: dict = {k: [] for k in variants}
    reads: dict = {k: [] for k in variants}
    sizes: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for name, (gz, chk, libver) in variants.items():
                hdf5._GZ, hdf5._CHECKED, hdf5._LIBVER = gz, chk, libver
                path = Path(tmp) / f"{i}-{len(sizes)}-{name[:4]}.h5"
                t0 = time.perf_counter()
                hdf5.write_result(result, path, xdmf=False)
                times[name].append(time.perf_counter() - t0)
                sizes[name] = path.stat().st_size
                t0 = time.perf_counter()
                hdf5.read_history(path)
                hdf5.snapshot_times(path)
                for k in range(len(result.snapshots)):
                    hdf5.read_snapshot(path, k)
                reads[name].append(time.perf_counter() - t0)
                path.unlink()
        hdf5._GZ, hdf5._CHECKED, hdf5._LIBVER = checked
    n = len(result.reference)
    print(f"model points {n}, snapshots {len(result.snapshots)}, history rows {len(result.history.columns['time'])}, "
          f"{args.repeats} writes each")
    print("| variant | write median (ms) | read all (ms) | file bytes |")
    print("|---|---|---|---|")
    for name in variants:
        print(f"| {name} | {statistics.median(times[name]) * 1e3:.1f} | {statistics.median(reads[name]) * 1e3:.1f} "
              f"| {sizes[name]:,} |")
    a, b = variants
    print(f"cost: write x{statistics.median(times[a]) / statistics.median(times[b]):.3f}, "
          f"size {100 * (sizes[a] / sizes[b] - 1):+.2f} %")


if __name__ == "__main__":
    main()
