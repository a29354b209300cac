"""The uncertainty of a residual velocity: how far the discretisation that ran may be from the
converged answer of the same model, from calibrations measured by `pdimpact bench --accuracy`
(docs/accuracy.md), and where that figure stops holding.

A calibration belongs to a lattice (layers through the sheet, dx and the horizon delta in metres,
neighbour family, precision, bond law and the ultimate stretch used), not to a preset name, and not
to a registration: its u covers every registration of the lattice under the impact axis that was
measured, the mirror-symmetric one included, because a user can run any of them. A scene with
another dx or delta has no calibration. Outside the calibration runs' domain (their speeds and
drops, the paper's plate, material and projectile, a centred impact) the number is kept with a
warning naming what differs.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from .scene import Material, Plate, Projectile, Scene
from .version import __version__


class Answer(Protocol):
    """What this module reads of a run's answer: engine.result.Result has it (and reads this module's
    figures in its summary), so the dependency runs one way, result -> uncertainty."""

    @property
    def scene(self) -> Scene: ...

    @property
    def decided(self) -> bool: ...

    @property
    def perforated(self) -> bool: ...

    @property
    def velocity_drop(self) -> float: ...


@dataclass(frozen=True)
class Calibration:
    """Discretisation error of the velocity drop, measured on the paper's six cases (three noses at
    100 and 180 m/s) against the m-converged reference at the same horizon."""
    u_abs: float                 # m/s, one standard uncertainty of a single run (any registration)
    u_rel: float                 # of the velocity drop, -
    source: str                  # what it was measured against
    bias: float | None = None    # m/s, systematic error of a registration mean (ensembles); None: not measured
    speeds: tuple = (100.0, 180.0)          # m/s, impact speeds of the calibration runs
    drop_fraction: tuple = (0.0, 1.0)       # drop / impact speed over the calibration runs, -
    engine_version: str = __version__       # of the runs it was built from
    equivalent: str = ""         # how it was carried over to this key, when it was (precision shown equal)

    def of(self, drop: float) -> float:
        return max(self.u_abs, self.u_rel * abs(drop))

    def ensemble_bias(self) -> float:
        """The systematic term of an ensemble mean, m/s: the measured registration-mean error, or the
        single-run u where that was not measured (an upper bound: the mean cannot be worse)."""
        return self.u_abs if self.bias is None else self.bias


def m_key(m: float) -> float:
    """delta/dx to 2 decimals; the nudge rounds 3.015 up whichever way its last bit fell (0.75375 mm
    / 0.25 mm gives 3.0149999999999997)."""
    return round(m + 1e-9, 2)


def _um(x: float) -> float:
    """A length in micrometres to 0.01 um, as calibrations are keyed (nudged like m_key)."""
    return round(x * 1e6 + 1e-9, 2)


CALIBRATION_FILE = Path(__file__).with_name("calibration.json")  # written by `pdimpact bench --accuracy`

# Precisions whose drops were measured equal to another's, so they share its calibration:
# float64 against mixed (float32 bond weights) on the coarse lattice, docs/accuracy.md (precision).
EQUIVALENT_PRECISION = {"float64": "mixed"}


def lattice_key(layers: int, dx: float, horizon: float, family: str, precision: str, bond_law: str,
                ultimate_stretch: float | None) -> tuple:
    """What a calibration is keyed on: the lattice and the bond law, not the registration."""
    return (layers, _um(dx), _um(horizon), family, precision, bond_law,
            None if ultimate_stretch is None else round(ultimate_stretch, 5))


def _load(path: Path = CALIBRATION_FILE) -> dict:
    if not path.exists():
        return {}
    out = {}
    for c in json.loads(path.read_text())["calibrations"]:
        if "dx" not in c:  # an entry of the older registration-keyed format: not this engine's
            continue
        key = lattice_key(c["layers"], c["dx"], c["horizon"], c["family"], c["precision"], c["bond_law"],
                          c["ultimate_stretch"])
        out[key] = Calibration(float(c["u_abs"]), float(c.get("u_rel", 0.0)), c["source"], c.get("bias"),
                               tuple(c["speeds"]), tuple(c["drop_fraction"]), c["engine_version"])
    return out


CALIBRATIONS: dict = _load()


def calibration_key(scene: Scene) -> tuple:
    m = scene.material
    return lattice_key(scene.layers, scene.effective_dx, scene.horizon, scene.numerics.family,
                       scene.numerics.precision, m.bond_law,
                       scene.ultimate_stretch if m.bond_law == "ductile" else None)


def calibration(scene: Scene) -> Calibration | None:
    """The scene's calibration: measured on its lattice, or carried over from an equivalent precision."""
    key = calibration_key(scene)
    cal = CALIBRATIONS.get(key)
    if cal is not None:
        return cal
    same = EQUIVALENT_PRECISION.get(scene.numerics.precision)
    if same is None:
        return None
    other = CALIBRATIONS.get(key[:4] + (same,) + key[5:])
    if other is None:
        return None
    return Calibration(other.u_abs, other.u_rel, other.source, other.bias, other.speeds, other.drop_fraction,
                       other.engine_version, f"{scene.numerics.precision} shares the {same} calibration "
                                             f"(drops measured equal, docs/accuracy.md)")


def _differs(section: str, value, default, fields) -> list:
    return [f"{section}.{f}" for f in fields if getattr(value, f) != getattr(default, f)]


# material fields each bond law leaves unread (engine.physics.constants: ductile from s_y and s_u,
# brittle from E and K_Ic)
UNREAD_BY_LAW = {"ductile": ("fracture_toughness",), "brittle": ("yield_stretch", "ultimate_stretch")}


def differing_fields(scene: Scene) -> list:
    """The scene fields (section.field) that differ from the paper's set-up the studies ran: the
    plate, material, projectile and the model's corrections (numerics.volume_correction and
    surface_correction change the drop by up to 3 m/s and are not in the calibration key)."""
    p, base = scene.projectile, Projectile()
    fields = _differs("plate", scene.plate, Plate(), Plate.model_fields)
    # a field the scene's bond law never reads changes nothing (ductile: no fracture_toughness)
    unread = UNREAD_BY_LAW[scene.material.bond_law]
    fields += _differs("material", scene.material, Material(), [f for f in Material.model_fields
                                                                if f != "ultimate_stretch_horizon" and f not in unread])
    fields += _differs("projectile", p, base, ("mass", "diameter", "edge_radius"))
    if p.nose == "conical" and p.cone_angle_deg != base.cone_angle_deg:
        fields.append("projectile.cone_angle_deg")
    fields += [f"numerics.{f}" for f in ("volume_correction", "surface_correction") if not getattr(scene.numerics, f)]
    return fields


def _placement(p: Projectile) -> list:
    out = []
    if (p.axis_x, p.axis_y) != (0.0, 0.0):
        out.append("an off-centre impact (projectile.axis_x/axis_y)")
    if p.obliquity_deg != 0.0:
        out.append(f"an oblique impact (projectile.obliquity_deg = {p.obliquity_deg:g} deg; the calibration runs are "
                   f"normal impacts)")
    return out


def domain_differences(scene: Scene, drop: float | None = None, cal: Calibration | None = None) -> list:
    """What sets this scene apart from the calibration runs, in words naming the fields (empty: inside)."""
    p = scene.projectile
    out = []
    fields = differing_fields(scene)
    if fields:
        out.append("another " + ", ".join(fields) + " than the calibration runs'")
    out += _placement(p)
    if cal is not None:
        lo, hi = cal.speeds
        if not lo <= p.impact_velocity <= hi:
            out.append(f"an impact speed of {p.impact_velocity:g} m/s, outside the calibration runs' {lo:g}-{hi:g} m/s")
        if drop is not None:
            f, (flo, fhi) = drop / p.impact_velocity, cal.drop_fraction
            if not flo <= f <= fhi:
                # one decimal: at whole percent a 4.5 % drop read "5%, outside 5%-14%"
                out.append(f"a drop of {f:.1%} of the impact speed, outside the calibration runs' {flo:.1%}-{fhi:.1%}")
    return out


# Nose angles: the converged ladder has the 90 and 45 degree cones (docs/accuracy.md), 45 degrees the
# sharper one (drop 8.87 against 10.46 m/s at 100 m/s). The standard preset's horizon keeps that order
# (8.94 against 11.56); coarse's twice-as-long horizon reverses it (14.92 against 12.39).
SHARPEST_VALIDATED_CONE = 45.0              # deg
ANGLE_RESOLVED_HORIZON = 3.015 * 0.25e-3    # m: the standard preset's horizon (checked with a 1 % margin)


def nose_angle_warnings(scene: Scene) -> list:
    """Warnings for a cone whose angle this lattice, or any measured one, does not resolve."""
    p = scene.projectile
    if p.nose != "conical" or p.cone_angle_deg == Projectile().cone_angle_deg:  # the paper's, in the ladder
        return []
    out = []
    if scene.horizon > 1.01 * ANGLE_RESOLVED_HORIZON:
        out.append(f"a {p.cone_angle_deg:g} degree cone on a horizon of {scene.horizon * 1e3:.2f} mm: this lattice does "
                   f"not resolve the nose angle's effect (coarse makes the 45 degree cone harder to perforate than the "
                   f"90 degree one, the reverse of the converged order; docs/results.md, 'Nose angles'): compare nose "
                   f"angles on the standard preset or finer")
    if p.cone_angle_deg < SHARPEST_VALIDATED_CONE:
        out.append(f"a {p.cone_angle_deg:g} degree cone is sharper than any validated ({SHARPEST_VALIDATED_CONE:g} "
                   f"degrees is the sharpest in the reference ladder): its drop and limit are unmeasured on every lattice")
    return out


# The closeness check of a stopped run (engine.result.came_close) was measured on this lattice only
# (layers, horizon m: the tiny and coarse presets', docs/results.md) with the paper's sheet, material
# and projectile; on the standard preset's lattice a rebound 1 m/s under the limit read a footprint
# damage of 0.06-0.10, far under the threshold.
CLOSENESS_LATTICE = (2, 3.015 * 0.5e-3)  # the horizon as the presets compute it: 3.015 dx


UNCHECKED = "outcome not checked against the ballistic limit: "  # its warning's start (an ensemble drops it)
RUN_ONE = "outcome uncertain: run an ensemble. "  # a single run's came-close warnings start (an ensemble rewords it)


def closeness_unchecked(scene: Scene) -> list:
    """Why a stopped run's closeness to the ballistic limit is not checked on this scene, in words
    (empty: the check was measured here). The span is free: tiny (20 mm) and coarse (40 mm) share it."""
    out = []
    layers, horizon = CLOSENESS_LATTICE
    if scene.layers != layers or abs(scene.horizon - horizon) > 1e-3 * horizon:
        out.append(f"a {scene.layers}-layer lattice with delta {scene.horizon * 1e3:.3f} mm (the check was measured on "
                   f"{layers} layers, delta {horizon * 1e3:.3f} mm)")
    n = scene.numerics
    if n.family != "centre" or n.precision == "float32":  # measured on centre, mixed (float64: the same drops)
        out.append(f"the {n.family} family in {n.precision} (the check was measured on centre, mixed)")
    fields = [f for f in differing_fields(scene) if f != "plate.span_diameter"]
    if fields:
        out.append("another " + ", ".join(fields) + " than the runs it was measured on")
    return out + _placement(scene.projectile)


# The calibration runs lose 4-15 % of their impact speed. Near the ballistic limit, where a run
# loses most of it, lattices disagree by far more than the calibrated u (coarse 11.9 against
# standard 28.3 m/s at 42 m/s, docs/stability.md): there u is a floor, not a bound.
CALIBRATED_DROP_FRACTION = 0.25


def near_ballistic_limit(result: Answer) -> bool:
    """Perforated after losing more of its speed than any calibration run did."""
    return result.perforated and result.velocity_drop > CALIBRATED_DROP_FRACTION * result.scene.projectile.impact_velocity


def undecided_method(what: str = "run") -> str:
    return f"none: undecided {what} (the residual velocity is the speed at the cap, an upper bound)"


def _built_from(cal: Calibration) -> str:
    if cal.engine_version == __version__:
        return ""
    return f"; built from engine {cal.engine_version} runs (this is {__version__})"


def uncertainty(result: Answer) -> tuple[float | None, str]:
    """(one standard uncertainty of the residual velocity in m/s or None, how it was obtained)."""
    if not result.decided:
        return None, undecided_method()
    if not result.perforated:
        return 0.0, ("none needed: not perforated, the residual velocity is 0 by definition (whether it "
                     "perforates near here is the outcome's confidence, not this number)")
    cal = calibration(result.scene)
    if cal is None:
        return None, ("none: this discretisation is not calibrated (docs/accuracy.md lists those that are); "
                      "run an ensemble or compare with the fine preset")
    u = cal.of(result.velocity_drop)
    where = "; " + cal.equivalent if cal.equivalent else ""
    if domain_differences(result.scene, result.velocity_drop, cal):
        where += "; outside the calibration's domain (see warnings): extrapolated"
    if near_ballistic_limit(result):
        frac = result.velocity_drop / result.scene.projectile.impact_velocity
        where += (f"; extrapolated near the ballistic limit: the drop is {frac:.0%} of the impact speed, beyond "
                  f"the calibration runs', and there lattices disagree by several times this figure "
                  f"(docs/stability.md)")
    return u, f"calibrated: {cal.source}{where}{_built_from(cal)}"


def domain_warning(result: Answer) -> str | None:
    """The warning of a perforation whose uncertainty is not a calibrated figure: no calibration for
    its lattice, or outside the calibration's domain (naming what differs)."""
    if not (result.decided and result.perforated):
        return None
    cal = calibration(result.scene)
    if cal is None:
        return ("no calibration for this lattice (its dx, horizon, bond law or precision): the residual velocity "
                "has no stated uncertainty; use a calibrated preset, or compare with a finer lattice")
    diff = domain_differences(result.scene, result.velocity_drop, cal)
    if not diff:
        return None
    return ("outside the calibration's domain: " + "; ".join(diff)
            + ". The stated uncertainty is extrapolated; compare with a finer preset or run an ensemble")
