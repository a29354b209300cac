"""docs/accuracy.md, its figures and engine/calibration.json, from the stored study runs.

Every figure here is read from docs/accuracy/runs.jsonl (pdimpact.accuracy): nothing is typed in.
Errors are stated against the velocity drop v0 - v_r, the quantity a lab compares.
"""
from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from engine.uncertainty import m_key

from .accuracy import DELTA_REF, PAPER_CASES, STORE, load

CASE_LABEL = {"hemispherical": "hemi", "conical": "cone", "blunt": "blunt"}


def _case(r) -> tuple:
    return (r["nose"], float(r["impact_velocity"]))


def _disc(r) -> tuple:
    """(layers, horizon mm, m, family, precision, s_u scaled from 0.03 (G fixed)?, s_u, registration)
    of a record (registration: the lattice's, in lattice spacings; an ensemble member's is its own)."""
    d = r["discretisation"]
    s_u = round(d["ultimate_stretch"], 5)
    reg = tuple(round(x, 4) for x in d.get("registration", (0.0, 0.0)))
    return (d["layers"], round(d["horizon"] * 1e3, 5), m_key(d["horizon_factor"]), d["family"], d["precision"],
            abs(s_u - 0.03) > 1e-9, s_u, reg)


def _disc_label(k: tuple) -> str:
    layers, h, m, fam, prec, g, s_u, reg = k
    return (f"{layers} layers (dx {1.0 / layers:.3f} mm), delta {h:.3f} mm (m {m:.2f}), {fam}"
            + ("" if prec == "mixed" else f", {prec}") + (f", G fixed (s_u {s_u:.4f})" if g else "")
            + (f", registration ({reg[0]:.2f}, {reg[1]:.2f}) dx" if any(reg) else ""))


def _ok(r) -> bool:
    return "error" not in r and r.get("decided")


def _member(r) -> bool:
    """A registration-study member: the symmetric lattice with the impact point moved, standing for
    a shifted lattice (not a discretisation's canonical run)."""
    return r["study"] in ("registration", "registration-column")


def _paper_projectile(r) -> bool:
    """The run's projectile is the paper's (no projectile overrides: a held-out case, a 45 degree
    cone or an off-centre axis, is keyed by nose and speed like a paper case)."""
    return not (r.get("overrides") or {}).get("projectile")


def centred(records) -> list:
    """The canonical runs: decided, not registration-study members, and of the paper's projectile
    (a held-out case, a 45 degree cone or an off-centre axis, is keyed by nose and speed like a
    paper case and must not stand in for one)."""
    return [r for r in records if _ok(r) and not _member(r) and _paper_projectile(r)]


@dataclass(frozen=True)
class Reference:
    """What a paper case's drops are compared with: the converged drop (m/s), its standard
    uncertainty u_ref (m/s), what it is, and the single run it is where it is one."""
    drop: float
    u: float
    what: str
    record: dict | None = None  # the single run it is
    layers: int | None = None   # the reference-ladder level whose mean it is


def single_reference(records) -> dict:
    """case -> the finest single run: the centre-family run at DELTA_REF and s_u = 0.03 with the
    most layers, on a shifted lattice (a mirror-symmetric one is biased at every m measured:
    docs/convergence.md)."""
    out: dict = {}
    for r in centred(records):
        k = _disc(r)
        if abs(k[1] - DELTA_REF * 1e3) < 1e-4 and k[3] == "centre" and k[4] == "mixed" and not k[5] and any(k[7]) \
                and r["study"] != "reference-ladder":
            c = _case(r)
            if c not in out or k[0] > out[c]["discretisation"]["layers"]:
                out[c] = r
    return out


def reference(records) -> dict:
    """case -> Reference: the reference ladder's converged drop (finest registration-ensemble mean,
    u_ref from the last step between levels: `converged`) where two levels are stored, else the
    finest single shifted run with u_ref half its step from the next coarser grid."""
    levels = ladder_levels(records)
    single = single_reference(records)
    u_single = _reference_uncertainty(records, single)
    out: dict = {}
    for c in PAPER_CASES:
        conv = converged(levels.get((c[0], c[1], ()), {}))
        if conv is not None:
            n = len(levels[(c[0], c[1], ())][conv[2]])
            out[c] = Reference(conv[0], conv[1], f"converged: {conv[2]}-layer ensemble mean (N {n})", layers=conv[2])
        elif c in single:
            r = single[c]
            out[c] = Reference(r["velocity_drop"], u_single,
                               f"single shifted {r['discretisation']['layers']}-layer run", r)
    return out


def by_disc(records, cases=PAPER_CASES, study_prefix=None) -> dict:
    """discretisation key -> {case: record} over centred, decided runs."""
    out: defaultdict = defaultdict(dict)
    for r in centred(records):
        if study_prefix is not None and not r["study"].startswith(study_prefix):
            continue
        if _case(r) in cases:
            out[_disc(r)][_case(r)] = r
    return out


def registration(records, case=("hemispherical", 100.0)) -> dict:
    """lattice key (registration 0) -> (drop on the symmetric lattice, [drops on shifted lattices])
    for one case: the registration study's members and every canonical run on a shifted lattice."""
    members = defaultdict(list)
    for r in records:
        k = _disc(r)
        # the registration study shifts the axis by projectile overrides (its registrations); any
        # other run with projectile overrides is a held-out case, not a registration of this one
        if _ok(r) and _case(r) == case and (r["study"] == "registration"
                                            or (not _member(r) and any(k[7]) and _paper_projectile(r))):
            members[k[:7] + ((0.0, 0.0),)].append(r["velocity_drop"])
    cen = by_disc(records)
    return {k: (cen.get(k, {}).get(case, {}).get("velocity_drop"), v) for k, v in members.items()}


def registration_spread(records) -> dict:
    """lattice key without registration -> pooled standard deviation of the drop over shifts of the
    lattice (sqrt of the mean sample variance over the cases with two or more shifts), m/s."""
    var = defaultdict(list)
    for c in PAPER_CASES:
        for k, (_, v) in registration(records, c).items():
            if len(v) > 1:
                var[k[:7]].append(_std(v) ** 2)
    return {k: math.sqrt(sum(x) / len(x)) for k, x in var.items()}


def _std(xs) -> float:
    if len(xs) < 2:
        return 0.0
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def calibrate(records) -> dict:
    """Calibrations per lattice (every registration measured on it pooled), keyed as
    engine.uncertainty.lattice_key. A single run's u is sqrt(e^2 + u_ref^2 + s_reg^2): e = max(rms
    error, max |error| / 2) against the reference over every registration with all six cases (so
    the reference lies within two uncertainties of every case on every registration measured),
    u_ref the largest of the cases' reference uncertainties (`reference`), s_reg the registration spread
    where it was measured. `bias` (ensembles): the largest |error| of the mean over the shifted
    registrations, with u_ref; the speeds and drop fractions of the runs bound the domain."""
    ref = reference(records)
    if len(ref) < len(PAPER_CASES):
        return {}
    u_ref = max(x.u for x in ref.values())  # the least certain case's: one u covers all six
    reg = registration_spread(records)
    lattices: defaultdict = defaultdict(dict)  # lattice (registration dropped) -> {registration: {case: record}}
    for k, runs in by_disc(records).items():
        # a registration whose runs are members of their case's reference would be measured against itself
        if len(runs) == len(PAPER_CASES) and not any(_in_reference(r, ref[c]) for c, r in runs.items()):
            lattices[k[:7]][k[7]] = runs
    out = {}
    for lk, by_reg in lattices.items():
        every = [runs[c] for runs in by_reg.values() for c in PAPER_CASES]
        errs = [r["velocity_drop"] - ref[_case(r)].drop for r in every]
        is_ref = len(by_reg) == 1 and all(ref[_case(r)].record is not None
                                          and r["scene_hash"] == ref[_case(r)].record["scene_hash"] for r in every)
        e = 0.0 if is_ref else max(math.sqrt(sum(x * x for x in errs) / len(errs)), max(abs(x) for x in errs) / 2)
        u = math.sqrt(e**2 + u_ref**2 + reg.get(lk, 0.0) ** 2)
        shifted = [runs for r, runs in by_reg.items() if any(r)]
        bias = None
        if shifted:
            mean_err = [sum(runs[c]["velocity_drop"] for runs in shifted) / len(shifted) - ref[c].drop
                        for c in PAPER_CASES]
            bias = round(math.sqrt(max(abs(x) for x in mean_err) ** 2 + u_ref**2), 3)
        d = every[0]["discretisation"]
        fractions = [r["velocity_drop"] / r["impact_velocity"] for r in every]
        versions = sorted({r["engine_version"] for r in every})
        out[lk] = {"layers": lk[0], "dx": d["dx"], "horizon": d["horizon"], "horizon_factor": lk[2], "family": lk[3],
                   "precision": lk[4], "bond_law": d.get("bond_law", "ductile"), "ultimate_stretch": lk[6],
                   "u_abs": round(u, 3), "u_rel": 0.0, "bias": bias,
                   "max_error": round(max(abs(x) for x in errs), 3),
                   "registrations": sorted(list(r) for r in by_reg),
                   "registration_std": None if reg.get(lk) is None else round(reg[lk], 4),
                   "reference_uncertainty": round(u_ref, 3),
                   "speeds": [min(r["impact_velocity"] for r in every), max(r["impact_velocity"] for r in every)],
                   "drop_fraction": [round(min(fractions), 4), round(max(fractions), 4)],
                   "engine_version": versions[0], "engine_versions": versions,
                   "reference": sorted({x.what for x in ref.values()}),
                   "source": ("m-converged reference itself" if is_ref else
                              f"max |drop error| {max(abs(x) for x in errs):.2f} m/s over the six paper cases on "
                              f"{len(by_reg)} registration(s)") + " (docs/accuracy.md)"}
    return out


def _in_reference(r: dict, ref: Reference) -> bool:
    """The run is a member of the ensemble whose mean is this reference."""
    return ref.layers is not None and r["study"] == "reference-ladder" and r["discretisation"]["layers"] == ref.layers


def held_out_reference(levels: dict) -> tuple | None:
    """(drop, u of the drop, what it is) a held-out run is compared with: the converged drop where
    two ladder levels are stored, else the 4-layer registration-ensemble mean (u 0: interim, a lower
    bound on a coarser lattice's error, the 4 -> converged step not in it)."""
    conv = converged(levels)
    if conv is not None:
        return conv[0], conv[1], f"converged drop ({conv[2]} layers)"
    v = levels.get(4, [])
    return (sum(v) / len(v), 0.0, "4-layer ensemble mean (interim)") if len(v) >= 2 else None


def widen_out_of_sample(records, cal: dict) -> dict:
    """A calibration whose lattice's held-out preset runs do not all lie within 2u of their reference
    (held_out_reference) gets u = the smallest that covers them (with 12 held-out cases, 2u is meant
    to hold on all of them), and says so: `widened` holds the old u, the reference and the worst case."""
    from .accuracy import VALIDATION_CASES

    held = {(n, v, tuple(sorted(p.items()))) for n, v, p in VALIDATION_CASES}
    levels = ladder_levels(records)
    worst: dict = {}
    for r in records:
        if not (r["study"].startswith("preset ") and _ok(r) and _case3(r) in held):
            continue
        ref = held_out_reference(levels.get(_case3(r), {}))
        lk = _disc(r)[:7]
        if ref is None or lk not in cal:
            continue
        need = math.sqrt(max(abs(r["velocity_drop"] - ref[0]) / 2, 0.0) ** 2 + ref[1] ** 2)
        if need > worst.get(lk, (0.0,))[0]:
            worst[lk] = (need, _case_label(_case3(r)), ref[2])
    for lk, (need, case, what) in worst.items():
        c = cal[lk]
        if need > c["u_abs"]:
            c["widened"] = {"from": c["u_abs"], "reference": what, "worst_case": case}
            c["u_abs"] = round(need + 5e-4, 3)  # rounded up: the worst case stays inside 2u
            c["source"] += (f"; widened from {c['widened']['from']:.2f} to {c['u_abs']:.2f} m/s so that 2u covers "
                            f"every held-out case against the {what} (worst: {case})")
    return cal


def _reference_uncertainty(records, ref) -> float:
    """(ref: case -> single run) Half the largest step of the single run's drop from the next coarser grid at DELTA_REF, that
    grid's drop taken as the mean over its shifted lattices (one shift alone carries the grid's
    registration scatter, which is not the reference's error)."""
    steps = []
    for c, r in ref.items():
        lay = r["discretisation"]["layers"]
        shifted = {k: v for k, (_, v) in registration(records, c).items()
                   if k[0] < lay and abs(k[1] - DELTA_REF * 1e3) < 1e-4 and k[3] == "centre" and k[4] == "mixed"
                   and not k[5]}
        if shifted:
            k = max(shifted, key=lambda key: key[0])
            steps.append(abs(r["velocity_drop"] - sum(shifted[k]) / len(shifted[k])))
    return 0.5 * max(steps) if steps else 0.0


# -- the report -------------------------------------------------------------------------------------
def _fmt(x, d=2) -> str:
    return "-" if x is None else f"{x:.{d}f}"


def _table(header: list, rows: list) -> list:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def write_report(folder: str = "docs", store: Path = STORE, calibration_path: Path | None = None) -> list:
    """Write docs/accuracy.md, docs/accuracy/*.png and (given a path) the engine's calibration file."""
    records = list(load(store).values())
    ref = reference(records)
    cal = widen_out_of_sample(records, calibrate(records))
    out = Path(folder)
    figs = out / "accuracy"
    figs.mkdir(parents=True, exist_ok=True)
    lines = ["# Accuracy: the velocity drop against the discretisation", "",
             "Made by `pdimpact bench --accuracy` from the stored study runs (`docs/accuracy/runs.jsonl`, one JSON line "
             "per run: scene hash, engine version, date, figures). Errors are stated against the **velocity drop** "
             "v0 - v_r (m/s), the quantity the paper and a lab compare. The reference of each paper case is its "
             "converged drop from the reference ladder (validation section: the finest registration-ensemble mean at "
             f"the presets' horizon delta = {DELTA_REF * 1e3:.3f} mm with s_y and s_u fixed, u_ref from the last step "
             "between levels) where two levels are stored, else the single run of the centre-family lattice with the "
             "most layers at that horizon, shifted under the impact axis (a mirror-symmetric lattice is biased at every "
             "grid measured, docs/convergence.md). Wall times are of the time loop on the machine and date the run "
             "names, which was shared with other runs: they compare only roughly.", ""]
    lines += _digits_section(records, cal)
    lines += _findings_section(records, cal, ref)
    lines += _ladder_section(records, ref, figs)
    lines += _dx_ladder_section(records, figs)
    lines += _validation_section(records, cal)
    lines += _registration_section(records)
    lines += _scan_section(records)
    lines += _precision_section(records)
    lines += _energy_section(records)
    lines += _speed_error_figure(records, ref, figs)
    md = out / "accuracy.md"
    md.write_text("\n".join(lines) + "\n")
    written = [md] + sorted(figs.glob("*.png"))
    if calibration_path is not None:
        calibration_path.write_text(json.dumps({"calibrations": list(cal.values()),
                                                "note": "written by pdimpact bench --accuracy"}, indent=1) + "\n")
        written.append(calibration_path)
    return written


def _preset_of(k: tuple) -> str:
    """The preset on the paper's plate whose lattice is k's; with k's registration (8 items) also that
    registration: the preset's own runs (a calibration, keyed without it, covers them all)."""
    from engine import PRESET_NAMES, Plate, preset

    for name in PRESET_NAMES:
        s = preset(name)
        if s.plate != Plate():  # the studies run on the paper's plate (tiny is a smaller one)
            continue
        reg = tuple(round(x, 4) for x in s.numerics.registration)
        if (s.layers, m_key(s.horizon_factor_used), s.numerics.family, s.numerics.precision,
                round(s.ultimate_stretch, 5)) == (k[0], k[2], k[3], k[4], k[6]) and abs(s.horizon * 1e3 - k[1]) < 1e-4 \
                and (len(k) < 8 or k[7] == reg):
            return name
    return ""


def _digits_section(records, cal) -> list:
    lines = ["## Which digits of a quoted residual velocity mean something", "",
             "One standard uncertainty u of the drop (and so of v_r) per calibrated lattice, as the engine states it "
             "(`residual_velocity_uncertainty`). It covers every registration of the lattice under the axis that was "
             "measured (the mirror-symmetric one included: a user can run it), so the reference lies within 2u of "
             "every case on every one of them, by construction: that is a fit, not a validation (see the "
             "validation section for what lies outside it). The references are listed below the table. An "
             "ensemble mean states sqrt(bias^2 + std^2/N) with the bias of the shifted registrations' mean. A v_r "
             "is worth quoting to the decimal place of u.", ""]
    rows = []
    for k, c in sorted(cal.items()):
        u = c["u_abs"]
        place = 10 ** math.floor(math.log10(u)) if u > 0 else 0.01
        quote = f"{place:g} m/s" if place >= 1 else f"{place:.{max(0, -int(math.floor(math.log10(place))))}f} m/s"
        rows.append([_preset_of(k) or "-", _disc_label(k + ((0.0, 0.0),)), str(len(c["registrations"])),
                     _fmt(c["max_error"]), _fmt(c["registration_std"]), _fmt(u), _fmt(c["bias"]), quote,
                     ", ".join(c["engine_versions"])])
    if not rows:
        return lines + ["(no discretisation has all six cases and a reference yet)", ""]
    refs = [[f"{CASE_LABEL[c[0]]} {c[1]:g}", f"{x.drop:.2f}", f"{x.u:.2f}", x.what]
            for c, x in reference(records).items()]
    return lines + _table(["preset", "lattice", "registrations", "max drop error (m/s)", "registration std (m/s)",
                           "u (m/s)", "ensemble bias (m/s)", "quote v_r to", "engine of the runs"], rows) + [""] \
        + _table(["paper case", "reference drop (m/s)", "u_ref (m/s)", "what it is"], refs) + [""]


FOOTPRINT_MASS = math.pi * 0.0065**2 * 1e-3 * 7850.0  # kg: the sheet under the projectile's section


def _findings_section(records, cal, ref) -> list:
    """The paper's findings on each preset that has all six cases, and on the reference."""
    sets = []
    for k, runs in sorted(by_disc(records).items()):
        name = _preset_of(k)
        if name and len(runs) == len(PAPER_CASES):
            sets.append((f"`{name}`", runs, (cal.get(k[:7]) or {}).get("u_abs")))
    if len(ref) == len(PAPER_CASES):
        runs = {c: ref[c].record or _ensemble_run(records, c, ref[c].layers) for c in PAPER_CASES}
        if not any(all(x[c] is runs[c] for c in PAPER_CASES) for _, x, _ in sets):
            sets.append(("reference (converged where measured)", runs, max(x.u for x in ref.values()) or None))
    if not sets:
        return []
    lines = ["## The paper's findings", "",
             "Kazemi & Shakouri (2023) report, after the tests of Kpenyigba et al. (2013): (1) the slowdown is "
             "fastest for the blunt nose and slowest for the conical one; (2) at 100 m/s the drop is clearly "
             "largest for the hemispherical nose; (3) at 180 m/s the drops of the three noses are nearly equal; "
             "(4) petals form for pointed noses, a plug for the blunt one. Measured here: (1) as the mean "
             "deceleration, drop / contact time (first to last axial contact); (2) and (3) against the stated "
             "uncertainty u of each drop (a difference counts when it exceeds 2 u sqrt(2)); (4) as the largest "
             "piece of the sheet no longer joined to the clamp at the end (of all that is detached), a plug being "
             f"one piece of about the footprint mass pi r^2 t rho = {FOOTPRINT_MASS * 1e3:.2f} g.", ""]
    rows = []
    for label, runs, u in sets:
        d = {c: runs[c]["velocity_drop"] for c in PAPER_CASES}
        rate = {c: d[c] / max(runs[c]["last_contact_time"] - runs[c]["first_contact_time"], 1e-12) * 1e-6
                for c in PAPER_CASES}
        f1 = []
        for v in (100.0, 180.0):
            r = {n: rate[(n, v)] for n in ("hemispherical", "conical", "blunt")}
            f1.append(f"{v:g} m/s: blunt fastest {'yes' if r['blunt'] == max(r.values()) else 'no'}, cone slowest "
                      f"{'yes' if r['conical'] == min(r.values()) else 'no'} ("
                      + ", ".join(f"{CASE_LABEL[n]} {x:.3f}" for n, x in r.items()) + ")")
        sig = 2 * (u or 0.0) * math.sqrt(2)
        hemi = d[("hemispherical", 100.0)]
        others = max(d[("conical", 100.0)], d[("blunt", 100.0)])
        f2 = "holds" if hemi - others > sig else ("no: within the uncertainty" if abs(hemi - others) <= sig
                                                  else "no: smaller")
        at180 = [d[(n, 180.0)] for n in ("hemispherical", "conical", "blunt")]
        spread = max(at180) - min(at180)
        f3 = "holds" if spread <= sig else f"no: spread {spread:.2f} m/s > {sig:.2f}"
        masses = {c: (runs[c].get("largest_piece_mass"), runs[c].get("detached_mass")) for c in PAPER_CASES}
        if all(m[0] is not None for m in masses.values()):
            f4_parts = []
            for v in (100.0, 180.0):
                plug = masses[("blunt", v)][0] > 0.5 * FOOTPRINT_MASS
                petals = all(masses[(n, v)][0] < 0.5 * FOOTPRINT_MASS for n in ("hemispherical", "conical"))
                f4_parts.append(f"{v:g} m/s: {'holds' if plug and petals else 'no'} ("
                          + ", ".join(f"{CASE_LABEL[n]} {masses[(n, v)][0] * 1e3:.2f} of {masses[(n, v)][1] * 1e3:.2f} g"
                                      for n in ("hemispherical", "conical", "blunt")) + ")")
            f4 = "; ".join(f4_parts)
        else:
            f4 = "not measured (runs from before the pieces were recorded)"
        rows.append([label, _fmt(u), "; ".join(f1) + " (m/s per us)", f"{f2} (hemi {hemi:.2f}, next {others:.2f})",
                     f"{f3} ({', '.join(f'{x:.2f}' for x in at180)})", f4])
    return lines + _table(["runs", "u (m/s)", "(1) slowdown: blunt fastest, cone slowest", "(2) hemi largest at 100",
                           "(3) equal at 180", "(4) plug for blunt, not for pointed noses"], rows) + [""]


def _ensemble_run(records, case, layers) -> dict:
    """A paper case's reference-ladder level (the reference's) as one run: the members' means of the
    figures the findings read (a piece mass None where a member lacks it)."""
    members = [r for r in records if r["study"] == "reference-ladder" and _ok(r) and _case3(r) == case + ((),)
               and r["discretisation"]["layers"] == layers]
    out: dict = {}
    for k in ("velocity_drop", "first_contact_time", "last_contact_time", "largest_piece_mass", "detached_mass"):
        xs = [r.get(k) for r in members]
        out[k] = None if any(x is None for x in xs) else sum(xs) / len(xs)
    return out


def _ladder_section(records, ref, figs) -> list:
    lines = [f"## m-ladder at fixed horizon (delta = {DELTA_REF * 1e3:.3f} mm, s_u = 0.03)", "",
             "Drop in m/s (its error against the reference in brackets); wall time of the hemispherical 100 m/s run.", ""]
    cen = by_disc(records)
    keys = sorted(k for k in cen if abs(k[1] - DELTA_REF * 1e3) < 1e-4 and not k[5] and k[4] == "mixed")  # any registration
    rows = []
    for k in keys:
        runs = cen[k]
        cells = []
        for c in PAPER_CASES:
            r = runs.get(c)
            if r is None:
                cells.append("-")
            else:
                e = r["velocity_drop"] - ref[c].drop if c in ref else None
                cells.append(f"{r['velocity_drop']:.2f}" + ("" if e is None or r is ref[c].record else f" ({e:+.2f})"))
        h = runs.get(("hemispherical", 100.0))
        rows.append([_disc_label(k)] + cells + [_fmt(h["wall_time_s"], 0) if h else "-"])
    lines += _table(["discretisation"] + [f"{CASE_LABEL[n]} {v:g}" for n, v in PAPER_CASES] + ["wall (s)"], rows)
    lines.append("")
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return lines
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=150)
    for fam, style in (("centre", "-o"), ("overlap", "--s")):
        for c in PAPER_CASES:
            pts = sorted((k[2], cen[k][c]["velocity_drop"]) for k in keys if k[3] == fam and c in cen[k])
            if len(pts) > 0:
                ax.plot(*zip(*pts), style, label=f"{CASE_LABEL[c[0]]} {c[1]:g} m/s, {fam}", ms=4)
    ax.set_xlabel("horizon / lattice spacing m = delta / dx (delta fixed)")
    ax.set_ylabel("velocity drop v0 - v_r (m/s)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(figs / "m_ladder.png")
    plt.close(fig)
    return lines + ["![m-ladder](accuracy/m_ladder.png)", ""]


def _dx_ladder_section(records, figs) -> list:
    rows: defaultdict = defaultdict(dict)
    for r in centred(records):
        if r["study"].startswith(("dx-ladder", "delta-ladder")) and _case(r) == ("hemispherical", 100.0):
            d = r["discretisation"]
            rows[d["layers"]][(d["family"], r["study"].startswith("delta"))] = r
    if not rows:
        return []
    cols = [("centre", False), ("centre", True), ("overlap", False), ("overlap", True)]
    lines = ["## dx-ladder at fixed m = 3.015: fixed s_u against fixed fracture energy G (hemispherical 100 m/s)", "",
             "At fixed m the horizon shrinks with dx. With s_u fixed, the bond fracture energy "
             "G = (18 K delta / 5) s_y (s_u - s_y / 2) shrinks with it; with `material.ultimate_stretch_horizon` "
             f"= {DELTA_REF * 1e3:.3f} mm, s_u is scaled so that G stays that of the standard horizon (the delta-ladder "
             "at fixed G). Drop in m/s.", ""]
    body = []
    for layers in sorted(rows):
        any_r = next(iter(rows[layers].values()))
        body.append([str(layers), f"{1.0 / layers:.3f}", f"{any_r['discretisation']['horizon'] * 1e3:.3f}"]
                    + [_fmt(rows[layers].get(c, {}).get("velocity_drop")) for c in cols])
    return lines + _table(["layers", "dx (mm)", "delta (mm)", "centre, s_u fixed", "centre, G fixed",
                           "overlap, s_u fixed", "overlap, G fixed"], body) + [""]


def _registration_section(records) -> list:
    rows = []
    for c in PAPER_CASES:
        for k, (cen, v) in sorted(registration(records, c).items()):
            rows.append([f"{CASE_LABEL[c[0]]} {c[1]:g}", _disc_label(k), _fmt(cen), ", ".join(f"{x:.2f}" for x in v),
                         _fmt(sum(v) / len(v)), _fmt(_std(v)) if len(v) > 1 else "-"])
    if not rows:
        return []
    spread = registration_spread(records)
    lines = ["## Registration: the lattice shifted under the impact axis", "",
             "The symmetric lattice puts the axis between four point columns, on both mirror planes; shifted "
             "lattices (`numerics.registration`, the members of `--ensemble`, the presets' shifts) move it by up to "
             "dx/sqrt(2). Drop in m/s. Pooled spread over the cases with two or more shifts: "
             + ", ".join(f"{_disc_label(k + ((0.0, 0.0),))}: {v:.2f} m/s" for k, v in sorted(spread.items())) + ".", ""]
    return lines + _table(["case", "discretisation", "symmetric", "shifted", "mean", "std"], rows) + [""]


def _case3(r) -> tuple:
    """(nose, speed, the projectile overrides of the case) of a record."""
    proj = (r.get("overrides") or {}).get("projectile") or {}
    return (r["nose"], float(r["impact_velocity"]), tuple(sorted(proj.items())))


def _case_label(c: tuple) -> str:
    extra = ", ".join(f"{k} {v:g}" for k, v in c[2])
    return f"{CASE_LABEL[c[0]]} {c[1]:g}" + (f" ({extra})" if extra else "")


def ladder_levels(records) -> dict:
    """case -> {layers: [drops of the registration members]} of the reference-ladder study."""
    out: defaultdict = defaultdict(lambda: defaultdict(list))
    for r in records:
        if r["study"] == "reference-ladder" and _ok(r):
            out[_case3(r)][r["discretisation"]["layers"]].append(r["velocity_drop"])
    return out


SHED_MASS = 5e-5  # kg: a detached piece this heavy or more is sheet shed, not a few lattice points (a 2.9 mm disc)


def _shedding(records, case, layers: int) -> str:
    """'k of N (masses g)': the members of a case's ladder level whose detached mass is SHED_MASS or more."""
    runs = [r for r in records if r["study"] == "reference-ladder" and _ok(r) and _case3(r) == case
            and r["discretisation"]["layers"] == layers]
    shed = [r["detached_mass"] for r in runs if (r.get("detached_mass") or 0.0) >= SHED_MASS]
    if not shed:
        return f"0 of {len(runs)}"
    return f"{len(shed)} of {len(runs)} ({', '.join(f'{m * 1e3:.2f}' for m in sorted(shed))})"


def converged(levels: dict) -> tuple | None:
    """(estimate, u_ref, finest layers) from one case's ensemble means per level, or None with fewer
    than two levels of two or more members: the finest mean; u_ref the last step between means, or
    with three levels whose steps keep their sign and shrink the rest of the geometric series of the
    steps (Richardson with the observed ratio), in quadrature with the finest level's std/sqrt(N)."""
    full = sorted(k for k, v in levels.items() if len(v) >= 2)
    if len(full) < 2:
        return None
    means = [sum(levels[k]) / len(levels[k]) for k in full]
    last = means[-1] - means[-2]
    tail = abs(last)
    if len(means) >= 3:
        prev = means[-2] - means[-3]
        # monotone (same sign) and shrinking: the remaining error is the geometric tail of the steps
        # (Richardson with the observed ratio r = last / prev: tail = last r / (1 - r)); an
        # oscillating or growing sequence keeps the whole last step
        if last * prev > 0 and abs(last) < abs(prev):
            tail = last * last / (abs(prev) - abs(last))
    fin = levels[full[-1]]
    return means[-1], math.sqrt(tail**2 + _std(fin) ** 2 / len(fin)), full[-1]


def _validation_section(records, cal) -> list:
    from .accuracy import HELD_OUT_PRESETS, VALIDATION_CASES, reference_ladder

    lines = ["## Validation: converged references and the presets' u out of sample", "",
             "The reference ladder (`pdimpact bench --accuracy --study reference-ladder`): registration ensembles "
             "of 4 members at 4, 5 and 6 layers at the presets' horizon, for the six paper cases and for held-out "
             "cases the calibration never sees (the three noses at 80, 130 and 150 m/s, a 45 degree cone at 100 "
             "and 180 m/s, a hemispherical nose 2 mm off centre). A case's converged drop is the finest level's "
             "ensemble mean; u_ref the last step between ensemble means (Richardson where the means move one way "
             "by shrinking steps, the whole last step where they oscillate) "
             "with that level's std/sqrt(N). A preset's u holds out of sample where |its drop - converged| <= "
             "2 sqrt(u^2 + u_ref^2) on the held-out cases. `fine` is the 5-layer lattice: against a converged "
             "drop from 4 and 5 layers its distance is its registration part only; only where a case has its "
             "6-layer level does it include fine's discretisation error.",
             ""]
    want = reference_ladder()
    have = {r["physics_hash"] for r in records if "error" not in r}
    from .accuracy import physics_hash

    missing = [r for r in want if physics_hash(r.scene()) not in have]
    lines += [f"Runs stored: {len(want) - len(missing)} of {len(want)}"
              + (f"; {len(missing)} still to run (resumes where it stopped)." if missing else "."), ""]
    levels = ladder_levels(records)
    rows = []
    for c in sorted(levels, key=lambda c: (c[2] != (), c)):
        cells = []
        for k in (4, 5, 6):
            v = levels[c].get(k, [])
            cells.append(f"{sum(v) / len(v):.2f} ± {_std(v):.2f} (N {len(v)})" if v else "-")
        conv = converged(levels[c])
        rows.append([_case_label(c)] + cells + ([f"{conv[0]:.2f}", f"{conv[1]:.2f}"] if conv else ["-", "-"])
                    + [_shedding(records, c, conv[2]) if conv else "-"])
    if rows:
        lines += ["The last column counts the finest level's members that shed sheet (a detached piece or pieces of "
                  f"{SHED_MASS * 1e3:g} g or more, their mass in g): where members differ, their failure differs, "
                  "and the spread of that level is mostly that split (at hemispherical 100 m/s, 6 layers, and conical "
                  "130 m/s, 5 layers, the members that shed lost 2-3 m/s less than the others).", ""]
        lines += _table(["case", "4 layers: mean ± std", "5 layers", "6 layers", "converged drop (m/s)", "u_ref (m/s)",
                         "members shedding sheet"], rows) + [""]
    held = {(n, v, tuple(sorted(p.items()))) for n, v, p in VALIDATION_CASES}
    cover = []
    for name in HELD_OUT_PRESETS:
        runs = {_case3(r): r for r in records if r["study"] == f"preset {name}" and _ok(r) and _case3(r) in held}
        c = next((x for k, x in cal.items() if _preset_of(k) == name), None)
        inside, total = 0, 0
        for case, r in runs.items():
            conv = converged(levels.get(case, {}))
            if conv is None or c is None:
                continue
            total += 1
            inside += abs(r["velocity_drop"] - conv[0]) <= 2 * math.sqrt(c["u_abs"] ** 2 + conv[1] ** 2)
        cover.append([name, _fmt(c["u_abs"]) if c else "-", f"{inside} of {total}" if total else "not measured yet"])
    lines += _table(["preset", "u (m/s)", "held-out cases within 2u of the converged drop"], cover) + [""]
    return lines + _interim_section(records, levels, held, cal)


def _interim_section(records, levels, held, cal) -> list:
    """Before the finer levels exist: each preset's single run on a held-out case against the 4-layer
    registration-ensemble mean of that case (standard's own lattice: for standard the registration
    and mirror part of its error, for coarse also its step from 2 to 4 layers), not the converged
    reference: the 4 -> 5 -> 6 layer steps still to come are not in it."""
    if all(converged(levels.get(case, {})) for case in held):
        return []  # every held-out case has its converged drop: the comparison above is the one to read
    rows: list = []
    worst: dict[str, float] = {}
    for name in ("coarse", "standard"):
        c = next((x for k, x in cal.items() if _preset_of(k) == name), None)
        for r in sorted((r for r in records if r["study"] == f"preset {name}" and _ok(r) and _case3(r) in held),
                        key=lambda r: _case3(r)):
            v = levels.get(_case3(r), {}).get(4, [])
            if len(v) < 2 or c is None:
                continue
            mean = sum(v) / len(v)
            d = r["velocity_drop"] - mean
            worst[name] = max(worst.get(name, 0.0), abs(d))
            rows.append([name, _case_label(_case3(r)), f"{r['velocity_drop']:.2f}", f"{mean:.2f} ± {_std(v):.2f}",
                         f"{d:+.2f}", "yes" if abs(d) <= 2 * c["u_abs"] else "**no**"])
    if not rows:
        return []
    summary = "; ".join(f"{n}: at most {w:.2f} m/s" for n, w in worst.items())
    return ["Interim, until the 5- and 6-layer levels are stored: each preset's single run on a held-out case "
            "against the 4-layer ensemble mean of that case (the standard preset's own lattice: for standard "
            "this is the registration and mirror part of its error only, for coarse also its step from 2 to 4 "
            f"layers), not against a converged drop. Largest distance: {summary}.", ""] + \
        _table(["preset", "held-out case", "preset drop (m/s)", "4-layer ensemble mean ± std", "difference",
                "within 2u"], rows) + [""]


def _scan_section(records) -> list:
    pts: dict = defaultdict(list)
    for r in centred(records):
        if r["study"] == "velocity scan" or (r["study"] == "m-ladder" and r["nose"] == "hemispherical"
                                             and r["impact_velocity"] == 100.0):
            pts[_disc(r)].append((r["impact_velocity"], r["velocity_drop"]))
    pts = {k: sorted(v) for k, v in pts.items() if len(v) > 2}
    if not pts:
        return []
    lines = ["## Velocity scan near 100 m/s (hemispherical)", "",
             "A failure-mode switch would show as a jump of the drop between neighbouring speeds.", ""]
    rows = [[_disc_label(k), ", ".join(f"{v:g}: {d:.2f}" for v, d in s)] for k, s in pts.items()]
    return lines + _table(["discretisation", "v0 (m/s): drop (m/s)"], rows) + [""]


def _precision_section(records) -> list:
    pairs: defaultdict = defaultdict(dict)
    for r in centred(records):
        if r["study"] == "precision":
            k = _disc(r)
            pairs[(k[:4] + k[5:], _case(r))][k[4]] = r["velocity_drop"]
    rows = [[_disc_label(k[:4] + ("mixed",) + k[4:]), f"{CASE_LABEL[c[0]]} {c[1]:g}", _fmt(p.get("float64"), 4),
             _fmt(p.get("mixed"), 4), f"{p['mixed'] - p['float64']:.1e}" if len(p) == 2 else "-"]
            for (k, c), p in sorted(pairs.items())]
    if not rows:
        return []
    return (["## Precision: bond weights in float32 (mixed, the default) against all float64", "",
             "Drops in m/s. Where the two agree to far below every u stated, float64 shares mixed's calibration "
             "(engine.uncertainty.EQUIVALENT_PRECISION); float32 bond arithmetic was not measured here and has none.", ""]
            + _table(["discretisation", "case", "drop float64", "drop mixed", "difference"], rows) + [""])


def _energy_section(records) -> list:
    ok = [r for r in records if "error" not in r]
    if not ok:
        return []
    worst = max(ok, key=lambda r: r["energy_balance_error_max"])
    failed = [r for r in records if "error" in r]
    undecided = [r for r in records if "error" not in r and not r["decided"]]
    lines = ["## Energy balance and stops", "",
             f"Worst energy balance error over every chunk of {len(ok)} stored runs: "
             f"{worst['energy_balance_error_max']:.2e} ({worst['nose']} {worst['impact_velocity']:g} m/s, "
             f"{_disc_label(_disc(worst))}). Runs stopped by a guard: {len(failed)}; undecided at the cap: "
             f"{len(undecided)}.", ""]
    return lines


def _speed_error_figure(records, ref, figs) -> list:
    cen = by_disc(records)
    pts = []
    for k, runs in cen.items():
        if len(runs) == len(PAPER_CASES) and all(c in ref for c in PAPER_CASES):
            errs = [abs(runs[c]["velocity_drop"] - ref[c].drop) for c in PAPER_CASES]
            if max(errs) == 0.0:
                continue
            wall = sum(runs[c]["wall_time_s"] for c in PAPER_CASES) / len(PAPER_CASES)
            pts.append((wall, max(errs), _disc_label(k)))
    if not pts:
        return []
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=150)
    for w, e, lab in pts:
        ax.loglog([w], [e], "o")
        ax.annotate(lab, (w, e), fontsize=6, textcoords="offset points", xytext=(4, 3))
    ax.set_xlabel("mean wall time of a paper case (s)")
    ax.set_ylabel("worst |drop error| over the six cases (m/s)")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(figs / "speed_error.png")
    plt.close(fig)
    rows = [[lab, _fmt(w, 0), _fmt(e)] for w, e, lab in sorted(pts)]
    return (["## Speed against error", ""] + _table(["discretisation", "mean wall (s)", "worst |drop error| (m/s)"], rows)
            + ["", "![speed against error](accuracy/speed_error.png)", ""])
