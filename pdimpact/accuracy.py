"""Accuracy studies: the velocity drop over discretisation ladders, stored run by run.

Every run is one JSON line in a store (docs/accuracy/runs.jsonl), keyed by the hash of its scene's
physics (physics_hash), so a study that is stopped goes on where it was and the report
(pdimpact.accuracy_report) is rebuilt from what is stored. A stored run is reused only for the
same physics and engine version.
"""
from __future__ import annotations

import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from engine import __version__
from engine.columns import LEDGER_TERMS

STORE = Path("docs/accuracy/runs.jsonl")
DELTA_REF = 3.015 * 0.25e-3  # m: the standard preset's horizon, the model the ladders hold fixed
PAPER_CASES = tuple((nose, v) for v in (100.0, 180.0) for nose in ("hemispherical", "conical", "blunt"))


@dataclass(frozen=True)
class Run:
    """One study point: a label (the ladder it belongs to) and scene overrides on a preset, or on
    the scene defaults (preset None: ladders, which must not move when a preset changes)."""
    study: str
    nose: str
    velocity: float
    numerics: dict = field(default_factory=dict)
    material: dict = field(default_factory=dict)
    projectile: dict = field(default_factory=dict)
    preset: str | None = None

    def scene(self):
        from engine import preset
        from engine.scene import Scene, with_overrides

        proj = {**self.projectile, "nose": self.nose, "impact_velocity": self.velocity}
        over = {k: dict(v) for k, v in (("numerics", self.numerics), ("material", self.material)) if v}
        if self.preset is None:
            return with_overrides(Scene(), {**over, "projectile": proj})
        return preset(self.preset, None, None, projectile=proj, **over)  # nose and speed are in proj


def _fixed_delta(layers: int, family: str = "centre", **numerics) -> dict:
    return {"dx": 1e-3 / layers, "horizon": DELTA_REF, "family": family, **numerics}


def _fixed_m(dx: float, family: str, fixed_g: bool) -> tuple[dict, dict]:
    mat = {"ultimate_stretch_horizon": DELTA_REF} if fixed_g else {"ultimate_stretch_horizon": None}
    return {"dx": dx, "horizon": None, "horizon_factor": 3.015, "family": family}, mat


def m_ladder(cases=PAPER_CASES, layers=(4, 5, 6), families=("centre", "overlap")) -> list:
    """Fixed horizon delta = DELTA_REF and s_u: dx = 1 mm / layers."""
    return [Run("m-ladder", n, v, _fixed_delta(k, fam)) for n, v in cases for fam in families for k in layers]


def dx_ladder(families=("centre", "overlap"), fixed_g=(False, True), cases=(("hemispherical", 100.0),)) -> list:
    """Fixed m = 3.015 (the old accuracy ladder): delta shrinks with dx; with fixed_g the ultimate
    stretch is scaled so that the fracture energy stays that of DELTA_REF (the delta-ladder at fixed G)."""
    out = []
    for n, v in cases:
        for fam in families:
            for g in fixed_g:
                for dx in (1.0e-3, 0.5e-3, 1.0e-3 / 3, 0.25e-3, 0.2e-3):
                    num, mat = _fixed_m(dx, fam, g)
                    out.append(Run("delta-ladder, fixed G" if g else "dx-ladder, fixed m and s_u", n, v, num, mat))
    return out


# Held out of every calibration: other speeds, a slender cone, an off-centre impact. A discretisation's
# u is fitted on PAPER_CASES and its coverage reported on these (docs/accuracy.md, validation).
VALIDATION_CASES = tuple([(nose, v, {}) for nose in ("hemispherical", "conical", "blunt") for v in (80.0, 130.0, 150.0)]
                         + [("conical", 100.0, {"cone_angle_deg": 45.0}), ("conical", 180.0, {"cone_angle_deg": 45.0}),
                            ("hemispherical", 100.0, {"axis_x": 2e-3})])


HELD_OUT_PRESETS = ("coarse", "standard", "fine")  # whose single runs on the held-out cases test their u


def reference_ladder(members: int = 4, layers=(4, 5, 6), validation: bool = True) -> list:
    """Registration ensembles at the presets' horizon (delta and s_u fixed) at each layer count, for
    the paper's cases and (validation) the held-out ones: members at the R2 registrations of
    engine.ensemble, full plate. The converged estimate of a case is the finest level's ensemble
    mean, its u_ref the last step between ensemble means (Richardson where the means move one way
    by shrinking steps) with the finest level's std/sqrt(N). Cheapest first (4 layers, paper cases), so a stopped study has the
    most decisive runs; every run is stored as it ends and the study resumes."""
    from engine.ensemble import member_registrations

    regs = [list(r) for r in member_registrations(members)]
    cases: list[tuple[str, float, dict]] = [(n, v, {}) for n, v in PAPER_CASES]
    cases += list(VALIDATION_CASES) if validation else []
    # the presets' own single runs on the held-out cases: what the coverage of their u is measured on
    held_out = [Run(f"preset {p}", n, v, projectile=proj, preset=p)
                for p in HELD_OUT_PRESETS for n, v, proj in (VALIDATION_CASES if validation else ())]
    ladder = [Run("reference-ladder", n, v, {**_fixed_delta(k), "registration": reg}, projectile=proj)
              for k in layers for n, v, proj in cases for reg in regs]
    return ladder[:len(cases) * len(regs)] + held_out + ladder[len(cases) * len(regs):]


def presets(names=("coarse", "standard", "fine"), cases=PAPER_CASES) -> list:
    return [Run(f"preset {p}", n, v, preset=p) for p in names for n, v in cases]


def precision(cases=PAPER_CASES, preset_name="standard") -> list:
    return [Run("precision", n, v, {"precision": prec}, preset=preset_name)
            for n, v in cases for prec in ("float64", "mixed")]


def offsets(members: int, dx: float) -> list:
    """Impact-point offsets (x, y) of ensemble members, m: an R2 low-discrepancy sequence over the
    quarter cell [0, dx/2)^2 (the lattice is mirror-symmetric about column centres and the cell
    edges, so that square holds every registration of the axis)."""
    from engine.ensemble import member_offsets

    return member_offsets(members, dx)


# -- the store -------------------------------------------------------------------------------------
# fields that cannot change a result: the thread count (results are identical for a given count,
# and the studies run on all cores), how many snapshots are kept, the guard's tolerance (a stored
# run passed it), and a zero registration (the field's default, added after the first runs)
_NOT_PHYSICS = ("threads", "snapshots", "max_energy_error")


def physics_hash(scene) -> str:
    """Hash of the canonical scene without the fields that cannot change its answer."""
    import hashlib

    data = json.loads(scene.canonical_json())
    for k in _NOT_PHYSICS:
        data["numerics"].pop(k, None)
    # what the bonds see, however it was given: the horizon in metres, the ultimate stretch used
    data["numerics"]["horizon"] = scene.horizon
    data["numerics"].pop("horizon_factor", None)
    data["material"]["ultimate_stretch"] = scene.ultimate_stretch
    data["material"].pop("ultimate_stretch_horizon", None)
    if tuple(data["numerics"].get("registration", (0.0, 0.0))) == (0.0, 0.0):
        data["numerics"].pop("registration", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def _run_of(rec: dict) -> Run:
    o = rec.get("overrides") or {}
    return Run(rec["study"], rec["nose"], float(rec["impact_velocity"]), o.get("numerics") or {},
               o.get("material") or {}, o.get("projectile") or {}, rec.get("preset"))


def load(store: Path = STORE) -> dict:
    """physics hash -> record (the last one stored for it), the hash taken from the record's run as
    the code builds its scene now (so a record matches the runs of today's study lists)."""
    out = {}
    if store.exists():
        for line in store.read_text().splitlines():
            if line.strip():
                rec = json.loads(line)
                try:
                    rec["physics_hash"] = physics_hash(_run_of(rec).scene())
                except Exception:  # a run the current code no longer accepts: keep it apart
                    rec["physics_hash"] = "old-" + rec["scene_hash"]
                out[rec["physics_hash"]] = rec
    return out


def record_of(run: Run, result) -> dict:
    s = result.summary()
    h = result.history
    rec: dict = {"study": run.study, "preset": run.preset, "nose": run.nose, "impact_velocity": run.velocity,
           "physics_hash": physics_hash(result.scene),
           "overrides": {"numerics": run.numerics, "material": run.material, "projectile": run.projectile},
           "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.node()} {platform.machine()}"}
    for k in ("scene_hash", "engine_version", "outcome", "decided", "residual_velocity", "velocity_drop",
              "decided_time", "first_contact_time", "last_contact_time", "n_points", "n_bonds", "n_steps", "dt",
              "simulated_time", "wall_time_s", "energy_balance_error", "energy_balance_error_max", "max_damage",
              "discretisation"):
        rec[k] = s[k]
    rec["setup_time_s"] = result.setup_time_s
    rec["detached_mass"] = result.detached_mass
    rec["largest_piece_mass"] = result.largest_piece_mass
    rec["energies_end"] = {k: float(h[k][-1]) for k in LEDGER_TERMS}
    return rec


def run_all(runs: list, store: Path = STORE, log=sys.stderr) -> list:
    """Run what the store lacks (same scene hash and engine version); returns the records of runs."""
    from engine import simulate

    store.parent.mkdir(parents=True, exist_ok=True)
    have = load(store)
    out = []
    for k, run in enumerate(runs):
        scene = run.scene()
        h = physics_hash(scene)
        rec = have.get(h)
        if rec is None or rec["engine_version"] != __version__:
            t0 = time.perf_counter()
            try:
                result = simulate(scene)
            except Exception as e:  # a failed point is a finding: store it and go on
                rec = {"study": run.study, "nose": run.nose, "impact_velocity": run.velocity, "preset": run.preset,
                       "scene_hash": scene.scene_hash(), "physics_hash": h, "engine_version": __version__,
                       "error": f"{type(e).__name__}: {e}",
                       "overrides": {"numerics": run.numerics, "material": run.material, "projectile": run.projectile}}
            else:
                rec = record_of(run, result)
            with store.open("a") as f:
                f.write(json.dumps(rec) + "\n")
            have[h] = rec
            log.write(f"[{k + 1}/{len(runs)}] {run.study}: {run.nose} {run.velocity:g} m/s {run.numerics} "
                      f"-> {rec.get('velocity_drop', rec.get('error'))} ({time.perf_counter() - t0:.0f} s)\n")
            log.flush()
        out.append(rec)
    return out
