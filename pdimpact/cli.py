"""`pdimpact` command line: simulate, sweep, validate, scene, serve, bench (contracts: docs/results.md,
docs/ballistics.md, docs/service.md)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import get_args


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line and exit code 2, no usage dump
        sys.stderr.write(f"pdimpact: error: {message}\n")
        raise SystemExit(2)


class _Help(argparse.RawDescriptionHelpFormatter):
    """Each option's help ends with its default where it has one; the examples keep their lines."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("%(default)" not in text and action.option_strings
                and action.default not in (None, False, argparse.SUPPRESS)):
            text += " (default: %(default)s)"
        return text


EXAMPLES = {
    "pdimpact": """\
examples:
  pdimpact simulate --nose conical --velocity 150 --preset tiny --json
  pdimpact sweep --nose blunt --velocities 30:200:10 --preset coarse   # ballistic curve, V50, Recht-Ipson fit
  pdimpact serve                      # http://127.0.0.1:8000/ (lab page and API)
  pdimpact scene --preset coarse > scene.json
  pdimpact SUBCOMMAND --help          # options, defaults and examples of one subcommand

SI units throughout: m, s, kg, m/s. Bad input exits with code 2 and one line naming it.""",
    "simulate": """\
examples:
  pdimpact simulate --nose hemispherical --velocity 150 --preset tiny
  pdimpact simulate --nose conical --velocity 150 --preset standard --json     # one JSON object on stdout
  pdimpact simulate --nose blunt --velocity 120 --preset coarse \\
      --set projectile.edge_radius=0.0005 --out run.h5                         # + run.xdmf for ParaView
  pdimpact simulate --nose conical --velocity 180 --preset coarse --ensemble 4
  pdimpact simulate --scene scene.json --set numerics.max_time=0.001

Exit codes: 0 done, 1 a guard stopped the simulation (or --out could not be written: the summary is
printed), 2 bad input, 130 interrupted.""",
    "sweep": """\
examples:
  pdimpact sweep --nose hemispherical --velocities 30:200:10 --preset coarse
  pdimpact sweep --nose blunt --nose conical --velocities 30:60:5 --velocities 33,37 --ensemble 4 --json
  pdimpact sweep --nose hemispherical --velocities 30:80:10 --refine-limit --tolerance 2 --budget 24 --out sweep/

Every run (each ensemble member at each speed) is one shot of the V50 fit. --out DIR writes curve.csv and
curve.png. Exit codes: 0 done, 1 a guard stopped a run, 2 bad input, 130 interrupted.""",
    "validate": """\
examples:
  pdimpact validate                                  # docs/validation.md on the coarse preset (reuses stored runs)
  pdimpact validate --preset tiny --velocities 60 --near-limit-ensemble 0 --out /tmp/report
  pdimpact validate --velocities 30:200:20 --refine-budget 6 --workers 2

Writes OUT/validation.md, its figures in OUT/validation/ and the run store OUT/validation/runs.jsonl
(a second call runs only what the store lacks; --refresh runs everything again). Exit codes: 0 done,
1 a guard stopped a run, 2 bad input, 130 interrupted.""",
    "scene": """\
examples:
  pdimpact scene --preset standard > scene.json     # edit it, then: pdimpact simulate --scene scene.json
  pdimpact scene --preset tiny --nose blunt --set plate.thickness=0.002""",
    "serve": """\
examples:
  pdimpact serve                                     # 127.0.0.1:8000, data in ./data
  pdimpact serve --port 8080 --data /var/lib/pdimpact --workers 2
  PDIMPACT_HOST=0.0.0.0 PDIMPACT_ALLOWED_HOSTS=lab.example PDIMPACT_TOKEN=... pdimpact serve

Every PDIMPACT_* variable: docs/service.md. Flags win over variables.""",
    "bench": """\
examples:
  pdimpact bench --json                              # step throughput on the standard plate
  pdimpact bench --preset coarse --steps 100 --no-lammps
  pdimpact bench --accuracy --report-only            # rebuild docs/accuracy.md from the stored runs
  pdimpact bench --stability --stability-grid coarse
  pdimpact bench --throughput --baseline ../main      # ms/step, whole runs, groups: A/B against another tree""",
}


def _fail(message: str) -> None:
    sys.stderr.write(f"pdimpact: error: {message}\n")
    raise SystemExit(2)


class Progress:
    """Progress on stderr (simulated time, time left) once a run passes `after` s. The fraction is
    against the run's expected end, which the engine refines as the projectile slows; at the end
    the engine says when and why the run stopped (finished), and the line says it too."""

    def __init__(self, stream=sys.stderr, after: float = 2.0, every: float = 0.5):
        self.stream, self.after, self.every = stream, after, every
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.shown = False
        self.width = 0  # of the line on show (a tty's next line overwrites it all)
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def _write(self, line: str) -> None:
        if self.tty:
            self.stream.write("\r" + line.ljust(self.width))
            self.width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.shown = True

    def __call__(self, fraction: float, sim_time: float) -> None:
        now = time.perf_counter() - self.t0
        if now < self.after or (now - self.last < (self.every if self.tty else 5.0) and fraction < 1.0):
            return
        self.last = now
        bar = "#" * int(30 * fraction)
        head = f"[{bar:<30}] {100 * fraction:5.1f}%  t = {sim_time * 1e6:7.1f} µs"
        if fraction < 1.0:
            self._write(f"{head}  ~{now * (1.0 - fraction) / max(fraction, 1e-9):5.0f} s left")
        else:
            self._write(f"{head}  done in {now:.0f} s")

    def finished(self, outcome: str, decided_time: float | None, sim_time: float) -> None:
        """The engine's last call (engine.solver.timeloop): why the run stopped, on the bar's line
        if a bar is on show (a run too short for one says it on stdout only)."""
        if not self.shown:
            return
        if decided_time is None:
            why = f"undecided: reached the cap at {sim_time * 1e6:.1f} µs"
        else:
            why = f"decided at {decided_time * 1e6:.1f} µs: {outcome}"
        self._write(f"[{'#' * 30}] 100.0%  {why}")

    def close(self) -> None:
        """Ends the bar's line (once)."""
        if self.shown and self.tty:
            self.stream.write("\n")
        self.shown = False


def _scene_from_args(args):
    from engine.presets import preset
    from engine.scene import Scene, describe_error, parse_assignments, with_overrides

    try:
        if args.scene:
            with open(args.scene) as f:
                scene = Scene.model_validate(json.load(f))
        else:
            scene = preset(args.preset)
        over = parse_assignments(args.set or [])
        proj = over.setdefault("projectile", {})
        if getattr(args, "nose", None):
            proj["nose"] = args.nose
        if getattr(args, "velocity", None) is not None:
            proj["impact_velocity"] = args.velocity
        num = over.setdefault("numerics", {})
        if getattr(args, "dx", None) is not None:
            num["dx"] = args.dx
        if getattr(args, "threads", None) is not None:
            num["threads"] = args.threads
        return with_overrides(scene, {k: v for k, v in over.items() if v})
    except FileNotFoundError as e:
        _fail(f"--scene: no such file {e.filename}")
    except (IsADirectoryError, PermissionError) as e:
        _fail(f"--scene: cannot read {args.scene} as a JSON file ({e.strerror})")
    except json.JSONDecodeError as e:
        _fail(f"--scene: not valid JSON ({e})")
    except RecursionError:
        _fail("--scene: nested too deeply to be a scene")
    except UnicodeDecodeError as e:
        _fail(f"--scene: not a UTF-8 text file ({e.reason} at byte {e.start})")
    except ValueError as e:
        _fail(describe_error(e))


def _writable_file(flag: str, path: str) -> None:
    """Refuse, before anything runs, an output file the run could not write at its end (its answer
    would be lost): a folder, or one whose folder is missing or read-only."""
    import os

    target = Path(path)
    folder = target.parent
    if target.is_dir():
        _fail(f"{flag} {path}: is a folder; name a file in it (e.g. {target / 'run.h5'})")
    if not folder.is_dir():
        _fail(f"{flag} {path}: {folder} is a file, not a folder" if folder.exists()
              else f"{flag} {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):  # the file is written beside itself, then renamed over it
        _fail(f"{flag} {path}: the folder {folder} is not writable")


def _usable_folder(flag: str, path: str) -> None:
    """Refuse a folder that could not be made or written (a file, or under a read-only folder),
    without making it: the options are checked first."""
    import os

    target = Path(path)
    if target.exists() and not target.is_dir():
        _fail(f"{flag} {path}: is a file, not a folder")
    above = target
    while not above.exists():
        above = above.parent
    if not above.is_dir():
        _fail(f"{flag} {path}: {above} is a file, not a folder")
    if not os.access(above, os.W_OK | os.X_OK):
        _fail(f"{flag} {path}: {above} is not writable")


def _write_fields(write, path: str) -> str | None:
    """write(path); the OS's message where it failed (the summary is still printed: nothing is lost)."""
    try:
        write()
    except OSError as e:
        return f"pdimpact: could not write --out {path}: {e.strerror or e}"
    return None


def _guarded(run):
    """run(progress bar) -> (its value, None), or (None, exit code) when a guard stopped the
    simulation (1) or the user interrupted it (130)."""
    from engine import SimulationError

    bar = Progress()
    try:
        return run(bar), None
    except SimulationError as e:
        bar.close()
        sys.stderr.write(f"pdimpact: simulation stopped: {e}\n")
        return None, 1
    except KeyboardInterrupt:
        bar.close()
        sys.stderr.write("pdimpact: interrupted\n")
        return None, 130
    finally:
        bar.close()


def cmd_simulate(args) -> int:
    from engine import SceneError, run_model
    from engine.io.hdf5 import write_result
    from engine.model import build_model, check_impact

    if args.out and Path(args.out).suffix.lower() == ".xdmf":  # the sidecar would overwrite the fields
        _fail(f"--out {args.out}: name the HDF5 file (e.g. run.h5); its .xdmf sidecar is written beside it")
    scene = _scene_from_args(args)
    if args.ensemble is not None:
        return _simulate_ensemble(scene, args)
    if args.out:
        _writable_file("--out", args.out)
    try:
        check_impact(scene)
        model = build_model(scene)
    except SceneError as e:
        _fail(str(e))
    result, rc = _guarded(lambda bar: run_model(model, progress=bar))
    if rc is not None:
        return rc
    failed = _write_fields(lambda: write_result(result, args.out), args.out) if args.out else None
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(describe(summary))
        print(f"{summary['n_points']:,} points ({result.symmetry} model), {summary['n_bonds']:,} bonds, "
              f"{summary['n_steps']:,} steps of {summary['dt'] * 1e9:.2f} ns, {summary['wall_time_s']:.1f} s wall, "
              f"{summary['bond_updates_per_s'] / 1e9:.3f} G bond updates/s")
        print(f"energy balance error {summary['energy_balance_error']:.2e} (worst {summary['energy_balance_error_max']:.2e}; "
              f"mechanical only {result.mechanical_balance_error:.2e}), max damage {summary['max_damage']:.2f}")
        for w in summary["warnings"]:
            print(f"warning: {w}")
        if args.out and not failed:
            print(f"fields written to {args.out}")
    if failed:
        sys.stderr.write(failed + "\n")
        return 1
    return 0


def _simulate_ensemble(scene, args) -> int:
    from engine import SceneError
    from engine.ensemble import member_scenes
    from engine.ensemble_pool import simulate_ensemble_parallel
    from engine.io.hdf5 import write_result
    from engine.model import check_impact, check_time_step, stable_dt_bound

    try:
        member_scenes(scene, args.ensemble)
    except ValueError as e:
        _fail(f"--{e}")
    try:  # before a pool starts: a member's SceneError would come back as a traceback
        check_impact(scene)
        check_time_step(scene, stable_dt_bound(scene))
    except SceneError as e:
        _fail(str(e))
    if args.workers is not None and args.workers < 1:
        _fail("--workers: at least 1")
    stem = (args.out[:-3] if args.out.endswith(".h5") else args.out) if args.out else None
    if stem is not None:
        _writable_file("--out", f"{stem}-0.h5")
    out, rc = _guarded(lambda bar: simulate_ensemble_parallel(scene, args.ensemble, args.workers, progress=bar))
    if rc is not None:
        return rc
    summary, results = out

    def write_members() -> None:  # member k goes to FILE-k.h5
        for k, r in enumerate(results):
            write_result(r, f"{stem}-{k}.h5")

    failed = _write_fields(write_members, args.out) if stem is not None else None
    if args.json:
        print(json.dumps(summary))
    else:
        ens = summary["ensemble"]
        print(describe(summary))
        lo, hi = ens["perforation_interval"]
        prob = ens["perforation_probability"]
        odds = (f"probability {prob:.2f}, {ens['perforation_interval_level']:.0%} interval {lo:.2f} to {hi:.2f}"
                if prob is not None else "no member decided: no probability")
        undecided = ens["members"] - ens["decided_members"]
        print(f"ensemble of {ens['members']} lattice registrations: {ens['perforated_members']} perforated ({odds})"
              + (f", {undecided} undecided at the cap" if undecided else ""))
        if ens["perforated_members"]:
            spread = f"std {ens['std']:.2f}, " if ens["std"] is not None else "one member: no spread, "
            print(f"residual velocity of the perforated members: mean {ens['mean']:.2f} m/s, {spread}"
                  f"range {ens['min']:.2f} to {ens['max']:.2f} m/s; {summary['wall_time_s']:.1f} s wall")
        for w in summary["warnings"]:
            print(f"warning: {w}")
    if failed:
        sys.stderr.write(failed + "\n")
        return 1
    return 0


class SweepProgress:
    """One line on stderr per finished run of a sweep (at most every few seconds, and the last)."""

    def __init__(self, stream=sys.stderr, every: float = 2.0):
        self.stream, self.every = stream, every
        self.t0 = time.perf_counter()
        self.last = -1e9

    def __call__(self, done: int, planned: int, what: str) -> None:
        now = time.perf_counter() - self.t0
        if now - self.last < self.every and done < planned:
            return
        self.last = now
        left = f", ~{now * (planned - done) / done:.0f} s left" if 0 < done < planned else ""
        said = f" ({what})" if what else ""
        self.stream.write(f"sweep: {done}/{planned} runs done{said}, {now:.0f} s{left}\n")
        self.stream.flush()


def cmd_sweep(args) -> int:
    from engine import SimulationError
    from engine.sweep import (
        DEFAULT_BUDGET,
        DEFAULT_TOLERANCE,
        Plan,
        SweepError,
        parse_velocities,
        run_sweep,
        write_csv,
        write_png,
    )

    try:
        speeds = parse_velocities(args.velocities or [])
    except SweepError as e:
        _fail(str(e))
    if not args.nose:
        _fail("--nose: give at least one nose (hemispherical, conical, blunt; repeatable)")
    if not args.refine_limit:  # as the HTTP API's 422: a refinement's knobs without the refinement
        for flag, value in (("--tolerance", args.tolerance), ("--budget", args.budget)):
            if value is not None:
                _fail(f"{flag}: only with --refine-limit (it sets the refinement, which was not asked)")
    scene = _scene_from_args(argparse.Namespace(**{**vars(args), "nose": None}))  # the noses come per point
    plan = Plan(base=scene, noses=list(dict.fromkeys(args.nose)), speeds=speeds, members=args.ensemble,
                refine=args.refine_limit, tolerance=args.tolerance if args.tolerance is not None else DEFAULT_TOLERANCE,
                budget=args.budget if args.budget is not None else DEFAULT_BUDGET, link=args.link,
                workers=args.workers)
    try:
        plan.check()
    except SweepError as e:
        _fail(str(e))
    out = Path(args.out) if args.out else None
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            _fail(f"--out {args.out}: cannot make the folder ({e.strerror})")
    sys.stderr.write(f"sweep: {len(plan.noses)} nose(s) x {len(speeds)} speed(s) x {plan.members} run(s) "
                     f"= {len(plan.noses) * len(speeds) * plan.members} runs"
                     f"{f' (+ up to {plan.budget} to refine)' if plan.refine else ''}, preset {scene.preset}\n")
    try:
        doc = run_sweep(plan, progress=SweepProgress())
    except SimulationError as e:
        sys.stderr.write(f"pdimpact: simulation stopped: {e}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("pdimpact: interrupted\n")
        return 130
    if out is not None:
        write_csv(doc, str(out / "curve.csv"))
        write_png(doc, str(out / "curve.png"))
    if args.json:
        print(json.dumps(doc, allow_nan=False))
    else:
        print(describe_sweep(doc))
        if out is not None:
            print(f"curve written to {out / 'curve.csv'} and {out / 'curve.png'}")
    if doc["failed_runs"] and len(doc["failed_runs"]) == doc["runs"]:  # no run ended: nothing was measured
        first = doc["failed_runs"][0]
        sys.stderr.write(f"pdimpact: every run of the sweep was stopped by a guard, e.g. {first['nose']} "
                         f"{first['impact_velocity']:g} m/s: {first['error']}\n")
        return 1
    return 0


def _f(x, fmt: str = ".2f", none: str = "-") -> str:
    return none if x is None else format(x, fmt)


def describe_sweep(doc: dict) -> str:
    """The sweep in words and tables: per nose the curve, the bracket, V50, the fit, the energy."""
    lines = [f"sweep on preset {doc['preset']}: {doc['runs']} runs, {doc['members_per_point']} per point, "
             f"{doc['wall_time_s']:.0f} s wall"]
    for nose, nd in doc["noses"].items():
        lines.append(f"\n{nose}")
        lines.append("  v_i m/s   perforated  P (95 % interval)    v_r m/s (u)        E_abs J (u)     failure   decided")
        for p in nd["curve"]:
            lo, hi = p["perforation_interval"]
            vr = f"{p['residual_velocity']:.2f} ({_f(p['residual_velocity_uncertainty'])})" if p["perforated_members"] else "-"
            e = f"{p['energy_absorbed']:.2f} ({_f(p['energy_absorbed_uncertainty'])})"
            lines.append(f"  {p['impact_velocity']:7.2f}   {p['perforated_members']:>3}/{p['members']:<3}   "
                         f"{_f(p['perforation_probability']):>4} ({lo:.2f}-{hi:.2f})   {vr:<18} {e:<15} "
                         f"{p['failure_mode'] or '-':<9} {'yes' if p['decided'] else 'NO'}")
        lim, br = nd["ballistic_limit"], nd["ballistic_limit"]["bracket"]
        lines.append(f"  bracket: highest speed without perforation {_f(br['highest_without_perforation'])} m/s, lowest "
                     f"with all perforated {_f(br['lowest_all_perforated'])} m/s")
        lo, hi = lim["interval"]
        lines.append(f"  V50 = {_f(lim['v50'])} m/s, 95 % interval {_f(lo)} to {_f(hi)} m/s ({lim['method']}; "
                     f"{lim['shots']} shots)")
        ri = nd["recht_ipson"]
        if ri.get("fitted"):
            pu = f" +- {ri['p_u']:.3f}" if ri["p_u"] is not None else " (fixed)"
            lines.append(f"  Recht-Ipson/Lambert-Jonas: a = {ri['a']:.4f} +- {ri['a_u']:.4f}, p = {ri['p']:.3f}{pu}, "
                         f"v_bl = {ri['v_bl']:.2f} +- {ri['v_bl_u']:.2f} m/s ({ri['method']}; chi2 {ri['chi2']:.2f} on "
                         f"{ri['dof']} dof)")
            lines.append(f"  {nd['limit_agreement']['note']}")
        else:
            lines.append(f"  Recht-Ipson fit: none ({ri['reason']})")
        ref = nd["refinement"]
        if ref["asked"]:
            lines.append(f"  refinement: {len(ref['added'])} speed(s) added, interval width {_f(ref['interval_width'])} "
                         f"m/s against {ref['tolerance']:g} ({'met' if ref['met'] else 'NOT met'})")
    if doc["refinement_stopped"] != "not asked":
        lines.append(f"\nrefinement stopped: {doc['refinement_stopped']}")
    for w in doc["warnings"]:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def cmd_validate(args) -> int:
    from engine import SimulationError
    from pdimpact.validation import DEFAULT_SPEEDS, Options, ValidationError, validate

    _usable_folder("--out", args.out)  # the report and its run store go there: refused before any run
    opts = Options(preset=args.preset, out=Path(args.out), velocities=args.velocities or list(DEFAULT_SPEEDS),
                   workers=args.workers, refresh=args.refresh, refine_budget=args.refine_budget,
                   tolerance=args.tolerance, near_limit_members=args.near_limit_ensemble)
    try:
        study = validate(opts)
    except ValidationError as e:
        _fail(str(e))
    except SimulationError as e:
        sys.stderr.write(f"pdimpact: simulation stopped: {e}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("pdimpact: interrupted (finished runs are stored)\n")
        return 130
    for d in study["verdicts"]:
        print(f"({d['finding']}) {d['claim']}: {d['verdict']}")
    for nose, nd in study["noses"].items():
        lim, ri = nd["ballistic_limit"], nd["recht_ipson"]
        lo, hi = lim["interval"]
        bl = f"v_bl {ri['v_bl']:.1f} +- {ri['v_bl_u']:.1f} m/s" if ri.get("fitted") else "no v_bl fit"
        print(f"{nose}: V50 {_f(lim['v50'], '.1f')} m/s (95 % {_f(lo, '.1f')} to {_f(hi, '.1f')}), {bl}")
    print(f"{study['report']} written in {study['wall_s']:.0f} s ({study['new_runs']} runs made, "
          f"{study['reused_runs']} reused)")
    return 0


def _us(t) -> str:
    return "never" if t is None else f"{t * 1e6:.1f} µs"


def describe(summary: dict) -> str:
    """The outcome in words: residual velocity with its uncertainty, the drop, and when it was decided."""
    head = f"{summary['nose']} nose at {summary['impact_velocity']:g} m/s: "
    u = summary["residual_velocity_uncertainty"]
    pm = f" ± {u:.2f}" if u else ""
    contact = f"contact {_us(summary['first_contact_time'])} to {_us(summary['last_contact_time'])}"
    if not summary["decided"]:
        return (head + f"UNDECIDED at {_us(summary['simulated_time'])} (the cap), speed then "
                f"{summary['residual_velocity']:.2f} m/s, provisional; {contact}")
    back = summary.get("rebound_velocity")
    moving = f" (speed at the end {back:.2f} m/s, negative: moving back)" if back is not None else ""
    # an ensemble is that advice taken: more members narrow its probability
    doubt = {"low": " OUTCOME UNCERTAIN: more members narrow it." if "ensemble" in summary else
             " OUTCOME UNCERTAIN: run an ensemble.",
             "unchecked": " Outcome not checked against the ballistic limit for this scene (see warnings)."
             }.get(str(summary.get("outcome_confidence")), "")
    return (head + f"{summary['outcome']}{moving}, residual velocity {summary['residual_velocity']:.2f}{pm} m/s "
            f"(drop {summary['velocity_drop']:.2f} m/s; {summary['uncertainty_method']}); decided at "
            f"{_us(summary['decided_time'])}, {contact}.{doubt}")


def cmd_scene(args) -> int:
    scene = _scene_from_args(args)
    print(json.dumps(scene.model_dump(mode="json"), indent=2))
    return 0


def _ip_list(raw: str) -> tuple:
    from service.config import ip_list

    return ip_list(raw)


def cmd_serve(args) -> int:
    from service.http.server import serve

    ips = None if args.forwarded_allow_ips is None else _ip_list(args.forwarded_allow_ips)
    return serve(host=args.host, port=args.port, data=args.data, workers=args.workers, executor=args.executor,
                 forwarded_allow_ips=ips)


def cmd_bench(args) -> int:
    from pdimpact.bench import main as bench_main

    return bench_main(args)


def _add_scene_args(p, with_projectile: bool = True):
    from engine.presets import PRESET_NAMES
    from engine.scene import Nose

    if with_projectile:
        p.add_argument("--nose", choices=get_args(Nose),
                       help="projectile nose (default: the preset's, hemispherical)")
        p.add_argument("--velocity", type=float, metavar="M/S", help="impact velocity, m/s (default: the preset's, 100)")
    p.add_argument("--preset", choices=PRESET_NAMES, default="standard",
                   help="plate, lattice and numerics to start from (docs/convergence.md)")
    p.add_argument("--dx", type=float, metavar="M", help="lattice spacing, m (default: the preset's)")
    p.add_argument("--threads", type=int, help="Numba threads (default: all cores)")
    p.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                   help="override any scene field (repeatable)")
    p.add_argument("--scene", metavar="FILE.json", help="read the whole scene from a JSON file")


def build_parser() -> argparse.ArgumentParser:
    from engine import __version__
    from engine.scene import Numerics, Symmetry
    from pdimpact.stability import GRIDS as STABILITY_GRIDS

    ap = _Parser(prog="pdimpact", description="Peridynamic perforation of thin sheets by rigid projectiles",
                 epilog=EXAMPLES["pdimpact"], formatter_class=_Help)
    ap.add_argument("--version", action="version", version=f"pdimpact {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("simulate", help="run one impact", description="Run one impact and print its outcome.",
                       epilog=EXAMPLES["simulate"], formatter_class=_Help)
    _add_scene_args(s)
    s.add_argument("--out", metavar="FILE.h5", help="write history and snapshots to HDF5 (+ .xdmf)")
    s.add_argument("--json", action="store_true", help="print the result summary as one JSON object")
    s.add_argument("--ensemble", type=int, metavar="N",
                   help="run N members with the lattice shifted under the impact axis (full plate) and report "
                        "their mean, spread and the uncertainty with it (2 to 64)")
    s.add_argument("--workers", type=int, metavar="P",
                   help="with --ensemble: members run side by side in P processes of one thread each (default: "
                        "one per core; 1: one after the other, each with the engine's thread choice)")
    s.set_defaults(func=cmd_simulate)
    sw = sub.add_parser("sweep", help="a ballistic curve: noses x speeds, V50, the Recht-Ipson fit",
                        description="Run every nose at every speed (each point one run or an ensemble), side by side, "
                                    "and report per nose the curve, the bracket, V50 with its 95 % interval, the "
                                    "Recht-Ipson / Lambert-Jonas fit and the absorbed energy (docs/ballistics.md).",
                        epilog=EXAMPLES["sweep"], formatter_class=_Help)
    from engine.scene import Nose
    sw.add_argument("--nose", action="append", choices=get_args(Nose), help="projectile nose (repeatable)")
    sw.add_argument("--velocities", action="append", metavar="A:B:STEP|V1,V2,...",
                    help="impact speeds, m/s: a range A to B inclusive in steps of STEP, or a list (repeatable)")
    _add_scene_args(sw, with_projectile=False)
    sw.set_defaults(preset="coarse")
    sw.add_argument("--ensemble", type=int, default=1, metavar="N",
                    help="runs per point: 1 = the scene itself; 2 to 64 = lattice registrations (full plate)")
    sw.add_argument("--refine-limit", action="store_true",
                    help="add speeds inside the bracket until V50's 95 %% interval is at most --tolerance wide or "
                         "--budget runs are spent")
    sw.add_argument("--tolerance", type=float, default=None, metavar="M/S",
                    help="with --refine-limit: interval width, m/s (default: 2)")
    sw.add_argument("--budget", type=int, default=None, metavar="RUNS",
                    help="with --refine-limit: runs it may add, every nose together (default: 48)")
    sw.add_argument("--link", choices=["probit", "logistic"], default="probit", help="the V50 fit's link function")
    sw.add_argument("--workers", type=int, metavar="P",
                    help="runs side by side in P processes of one thread each (default: one per usable core)")
    sw.add_argument("--json", action="store_true", help="print the sweep as one JSON document")
    sw.add_argument("--out", metavar="DIR", help="write curve.csv and curve.png into DIR")
    sw.set_defaults(func=cmd_sweep)
    va = sub.add_parser("validate", help="regenerate docs/validation.md: the paper's findings, with verdicts",
                        description="Run (or reuse from the store) the paper's cases and a ballistic sweep per nose and "
                                    "write the validation report: velocity histories, damage maps, ballistic curves with "
                                    "V50 and v_bl, absorbed energy, failure modes and a verdict per finding of Kazemi & "
                                    "Shakouri (2023).", epilog=EXAMPLES["validate"], formatter_class=_Help)
    from engine.presets import PRESET_NAMES
    from pdimpact import validation as V
    va.add_argument("--preset", choices=PRESET_NAMES, default="coarse", help="plate, lattice and numerics of every run")
    va.add_argument("--out", default="docs", metavar="DIR", help="folder of validation.md (figures and store in DIR/validation)")
    va.add_argument("--velocities", action="append", metavar="A:B:STEP|V1,V2,...",
                    help="the sweep's impact speeds, m/s (repeatable; 100 and 180 are always run; default: 30:200:10)")
    va.add_argument("--workers", type=int, metavar="P", help="runs side by side (default: one per usable core)")
    va.add_argument("--refresh", action="store_true", help="run everything again instead of reusing the store")
    va.add_argument("--refine-budget", type=int, default=V.REFINE_BUDGET, metavar="RUNS",
                    help="runs the bisection of the bracket may add, every nose together (0: none)")
    va.add_argument("--tolerance", type=float, default=V.REFINE_TOLERANCE, metavar="M/S",
                    help="bisect until V50's interval is this wide")
    va.add_argument("--near-limit-ensemble", type=int, default=V.NEAR_LIMIT_MEMBERS, metavar="N",
                    help="lattice registrations (full plate) run at each nose's V50 estimate (0: none)")
    va.set_defaults(func=cmd_validate)
    sc = sub.add_parser("scene", help="print the fully resolved scene as JSON",
                        description="Print the fully resolved scene (every field, SI units) as JSON.",
                        epilog=EXAMPLES["scene"], formatter_class=_Help)
    _add_scene_args(sc)
    sc.set_defaults(func=cmd_scene)
    sv = sub.add_parser("serve", help="run the HTTP job service", epilog=EXAMPLES["serve"], formatter_class=_Help,
                        description="Run the HTTP job service: the lab page at /, the API, worker processes.")
    sv.add_argument("--host", default=None, help="interface (default: $PDIMPACT_HOST or 127.0.0.1)")
    sv.add_argument("--port", type=int, default=None, help="TCP port (default: $PDIMPACT_PORT or 8000)")
    sv.add_argument("--data", default=None, help="data folder (default: $PDIMPACT_DATA or ./data)")
    sv.add_argument("--workers", type=int, default=None, help="worker processes (default: $PDIMPACT_WORKERS or 1)")
    sv.add_argument("--executor", default=None, metavar="local|dask://HOST:PORT",
                    help="who runs the jobs (default: $PDIMPACT_EXECUTOR or local; docs/dask.md)")
    sv.add_argument("--forwarded-allow-ips", default=None, metavar="IP,CIDR,...",
                    help="proxies whose X-Forwarded-For/-Proto are trusted (default: $PDIMPACT_FORWARDED_ALLOW_IPS "
                         "or none)")
    sv.set_defaults(func=cmd_serve)
    b = sub.add_parser("bench", help="kernel speed and speed-against-error benchmarks", epilog=EXAMPLES["bench"],
                       formatter_class=_Help, description="Kernel speed and speed-against-error benchmarks.")
    b.add_argument("--json", action="store_true", help="print the speed benchmark as one JSON object")
    b.add_argument("--accuracy", action="store_true",
                   help="run the accuracy studies the store (docs/accuracy/runs.jsonl) lacks (hours on 2 cores; "
                        "each run is stored as it ends), then write docs/accuracy.md, its figures and "
                        "engine/calibration.json")
    b.add_argument("--study", action="append", metavar="NAME",
                   help="with --accuracy: only these studies (m-ladder, registered, registration, velocity-scan, "
                        "dx-ladder, coarse, presets, precision; reference-ladder, the long one, only when named)")
    b.add_argument("--stability", action="store_true",
                   help="run the numerical hard cases the store (docs/stability/runs.jsonl) lacks on coarse, with "
                        "the time-step sensitivity, and on the standard grid, then write docs/stability.md")
    b.add_argument("--stability-grid", action="append", choices=STABILITY_GRIDS,
                   help="with --stability: only these grids (coarse rows take seconds, standard minutes)")
    b.add_argument("--report-only", action="store_true",
                   help="rebuild the accuracy report (with --stability: docs/stability.md) from the store, run nothing")
    b.add_argument("--costs", action="store_true",
                   help="time the models of an 8-member standard ensemble and of the dx = 0.125 mm run and "
                        "project what they take here")
    b.add_argument("--throughput", action="store_true",
                   help="per preset ms/step at 1 and 2 threads, whole runs, an 8-member ensemble and a coarse V50 "
                        "study, as loaded and with two CPU-bound processes beside (minutes; pdimpact/throughput.py)")
    b.add_argument("--baseline", metavar="DIR",
                   help="with --throughput: also run every item on the tree in DIR, alternating, and give the ratios")
    b.add_argument("--standard", action="store_true", help="with --throughput: add the standard preset's items")
    b.add_argument("--no-burners", action="store_true", help="with --throughput: skip the runs beside two CPU-bound processes")
    b.add_argument("--burners-only", action="store_true",
                   help="with --throughput: only the runs beside two CPU-bound processes")
    b.add_argument("--no-v50", action="store_true", help="with --throughput: skip the V50 study")
    b.add_argument("--only", action="append", metavar="ITEM",
                   help="with --throughput: only items matching kind[:preset[:nose[:velocity]]] "
                        "(kinds: step, run, ensemble, v50)")
    b.add_argument("--threads", type=int, help="Numba threads (default: all cores)")
    b.add_argument("--steps", type=int, default=200, help="time steps to time (speed benchmark)")
    b.add_argument("--repeats", type=int, default=3,
                   help="timed blocks of --steps, alternating with LAMMPS; the fastest of each counts")
    b.add_argument("--preset", default="standard", help="the plate to time")
    b.add_argument("--symmetry", choices=[s for s in get_args(Symmetry) if s != "auto"], default="full",
                   help="the model to time")
    b.add_argument("--precision", choices=get_args(Numerics.model_fields["precision"].annotation),
                   help="bond precision (default: the scene's)")
    b.add_argument("--no-lammps", action="store_true", help="skip the LAMMPS side-by-side run")
    b.add_argument("--out", default="docs", help="folder for the accuracy table and PNG")
    b.set_defaults(func=cmd_bench)
    return ap


def main(argv: list | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args) or 0


if __name__ == "__main__":
    raise SystemExit(main())
