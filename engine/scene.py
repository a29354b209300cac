"""Scene: the frozen, validated description of one impact simulation (SI units throughout).

A Scene is what the engine runs, what the service stores and what `scene_hash` identifies.
Field names are a contract with outside tools (docs/scene.md lists them).
"""
from __future__ import annotations

import hashlib
import json
import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Nose = Literal["hemispherical", "conical", "blunt"]
BondLaw = Literal["ductile", "brittle"]
SpanShape = Literal["disc", "square"]
Symmetry = Literal["auto", "full", "half", "quarter"]
SHARE = {"full": 1.0, "half": 0.5, "quarter": 0.25}  # of the plate a model holds
# Partners of a point: "centre" takes lattice nodes with |xi| <= delta; "overlap" every node whose
# cell overlaps the horizon sphere (|xi| < delta + dx/2). Both weigh a partner by the linear
# partial-volume rule (Madenci & Oterkus 2014).
Family = Literal["centre", "overlap"]

# Guards against runs too big for one machine (a 24 GiB, 2-core box); the service may lower them.
MAX_POINTS = 2_000_000
MAX_BONDS = 200_000_000  # directed bonds of the model that runs: ~18 GB to set up at SETUP_BYTES_PER_BOND
SETUP_BYTES_PER_BOND = 90  # peak memory growth of build_model per directed bond (docs/model.md)
MAX_END_TIME = 5e-3  # s
MAX_HORIZON_FACTOR = 8.0
# Obliquity bound, deg. The projectile is a rigid body that translates without rotating (no yaw) and
# the contact is friction-free: past ~60 deg a real projectile yaws strongly and ricochets
# (Backman & Goldsmith 1978, the ricochet regime of thin plates), which this model cannot show,
# and its lateral drift over the sheet (tan 60 = 1.7 mm per mm of depth) reaches the clamp of the
# paper's 40 mm span before a perforation settles (footprint_reach).
MAX_OBLIQUITY_DEG = 60.0


# The smallest time step accepted, as a fraction of the stable bound (numerics.dt, or dt_safety x
# the bound). Velocity Verlet's time error goes as dt^2: at 0.05 x the bound (1/16 of the default
# 0.8) it is ~250 times smaller than the default run's, which is itself well below the lattice's
# error (docs/convergence.md), so a smaller step buys nothing but run time and round-off, while the
# steps grow as 1/dt (dt = 1e-15 s on tiny would be ~1e12 steps, a run that never ends). It
# admits a 20x finer step than the bound for time-step studies.
MIN_DT_FRACTION = 0.05
DEFAULT_MAX_ENERGY_ERROR = 0.01  # of E0: numerics.max_energy_error's default (why: at the field)


def layer_count(thickness: float, dx: float) -> int:
    """Whole lattice layers nearest to thickness / dx (at least one)."""
    return max(1, round(thickness / dx))


class _Frozen(BaseModel):
    # NaN and inf are refused as such (a range check would name a bound NaN never crossed)
    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True, allow_inf_nan=False)


class Plate(_Frozen):
    """The sheet: clamped on the rim of its free span; a ring of width delta outside is held fixed."""

    thickness: float = Field(1e-3, gt=1e-4, le=2e-2, description="sheet thickness, m")
    span_shape: SpanShape = Field("disc", description="free span: disc (diameter) or square (side)")
    span_diameter: float = Field(0.04, ge=2e-3, le=0.5, description="free span diameter or side, m")


class Material(_Frozen):
    """Bond-based PD material. `yield_stretch` s_y is the bond stretch where the bond force stops
    growing (perfect plasticity); `ultimate_stretch` s_u is the total bond stretch at which a
    ductile bond breaks. Brittle (PMB) bonds break at s0 = sqrt(5 G0 / (9 K delta)) from
    `fracture_toughness`."""

    bond_law: BondLaw = "ductile"
    youngs_modulus: float = Field(200e9, ge=1e8, le=2e12, description="E, Pa")
    poisson_ratio: float = Field(0.25, description="fixed at 1/4 by 3-D bond-based PD")
    density: float = Field(7850.0, ge=100.0, le=30000.0, description="rho, kg/m^3 (paper gives none)")
    yield_stretch: float = Field(0.006, gt=0.0, le=0.5, description="s_y, bond stretch at yield, -")
    ultimate_stretch: float = Field(0.03, gt=0.0, le=1.0, description="s_u, bond stretch at break, -")
    fracture_toughness: float = Field(50e6, ge=1e5, le=1e9, description="K_Ic, Pa m^0.5 (brittle law)")
    ultimate_stretch_horizon: float | None = Field(
        None, gt=0.0, le=0.05,
        description="horizon at which ultimate_stretch holds, m: at another horizon s_u is scaled so that the "
                    "bond fracture energy G = (18 K delta / 5) s_y (s_u - s_y / 2) stays fixed (delta-convergence "
                    "at fixed G); None = s_u as given at every horizon (G then grows with delta)")

    @model_validator(mode="after")
    def _check(self) -> Material:
        if abs(self.poisson_ratio - 0.25) > 1e-12:
            raise ValueError("material.poisson_ratio: bond-based PD in 3-D fixes it at 0.25")
        if self.ultimate_stretch <= self.yield_stretch:
            raise ValueError(
                f"material.ultimate_stretch ({self.ultimate_stretch}) must exceed "
                f"material.yield_stretch ({self.yield_stretch})")
        return self


class Projectile(_Frozen):
    """Rigid projectile, tip starting at the top face, flying in along -z tilted by obliquity_deg
    towards +x (velocity (V sin theta, 0, -V cos theta), V = impact_velocity). Its axis stays
    along z: it translates, it does not rotate (no yaw; docs/model.md, oblique impact)."""

    nose: Nose = "hemispherical"
    impact_velocity: float = Field(100.0, gt=0.0, le=1500.0, description="impact speed, m/s")
    mass: float = Field(0.030, gt=1e-4, le=10.0, description="kg")
    diameter: float = Field(0.013, ge=1e-3, le=0.1, description="shank diameter, m")
    cone_angle_deg: float = Field(90.0, ge=20.0, le=170.0, description="conical nose: included apex angle, deg")
    edge_radius: float = Field(0.0, ge=0.0, description="blunt nose: radius of the rounded edge, m (0 = sharp)")
    axis_x: float = Field(0.0, ge=-5e-3, le=5e-3, description="impact point: x offset of the axis from the plate "
                                                              "centre, m (non-zero: full model)")
    axis_y: float = Field(0.0, ge=-5e-3, le=5e-3, description="impact point: y offset of the axis from the plate "
                                                              "centre, m (non-zero: full model)")
    obliquity_deg: float = Field(0.0, ge=0.0, le=MAX_OBLIQUITY_DEG,
                                 description="angle between the impact velocity and the plate normal, deg; the "
                                             "lateral component along +x, impact_velocity stays the speed "
                                             "(non-zero: half model at most; the nose does not rotate)")

    @model_validator(mode="after")
    def _check(self) -> Projectile:
        if self.edge_radius > 0.5 * self.diameter:
            raise ValueError(
                f"projectile.edge_radius ({self.edge_radius}) must be in [0, diameter/2 = {0.5 * self.diameter}]")
        return self


class Numerics(_Frozen):
    dx: float = Field(0.25e-3, ge=5e-5, le=5e-3, description="lattice spacing, m")
    horizon_factor: float = Field(3.015, ge=1.5, le=MAX_HORIZON_FACTOR,
                                  description="m = delta/dx, - (ignored when horizon is given)")
    horizon: float | None = Field(None, gt=0.0, le=0.05,
                                     description="horizon delta, m (absolute; None = horizon_factor * dx): "
                                                 "keeps the model fixed while dx shrinks")
    family: Family = Field("centre", description="neighbour family: centre = partners with |xi| <= delta; "
                                                 "overlap = partners whose cell overlaps the horizon, "
                                                 "|xi| < delta + dx/2 (both with linear partial volumes)")
    dt_safety: float = Field(0.8, gt=0.0, le=1.0, description="dt = dt_safety * stable bound, -")
    dt: float | None = Field(None, gt=0.0, description="explicit time step, s (None = from dt_safety)")
    max_time: float = Field(2e-3, gt=0.0, le=MAX_END_TIME,
                            description="cap of the simulated time, s: a run goes on until its outcome is decided "
                                        "and stops as undecided at the cap")
    end_time: float | None = Field(None, gt=0.0, le=MAX_END_TIME,
                                      description="older name of the cap, s: when given it replaces max_time")
    symmetry: Symmetry = Field("auto", description="auto: the smallest mirror model the scene allows: quarter "
                                                   "(axis on the mirror planes x = 0 and y = 0), half (on y = 0), "
                                                   "else full")
    snapshots: int = Field(6, ge=0, le=200, description="damage snapshots held during a run: t = 0, first contact, "
                                                         "then evenly until the outcome is decided; the last state is "
                                                         "stored on top (docs/results.md, Snapshots)")
    history_points: int = Field(400, ge=10, le=20000, description="rows in the history")
    threads: int | None = Field(None, ge=1, le=256, description="Numba threads (None = all cores)")
    # mixed: float64 arithmetic and plastic stretch, bond weights stored in float32 (fewer bytes
    # streamed per pair); its speed and its error against float64: docs/performance.md.
    precision: Literal["float64", "mixed", "float32"] = Field(
        "mixed", description="bond arithmetic and state: mixed = float64 with the bond weights stored in "
                             "float32; float64 = all double; float32 = bond arithmetic and state single. "
                             "Positions, velocities and the ledger stay float64")
    registration: tuple[float, float] = Field(
        (0.0, 0.0), description="where the lattice sits under the impact axis: its offset from the symmetric "
                                "position (the axis between four point columns), in lattice spacings, each in "
                                "[0, 0.5]; a non-zero y needs the full model, a non-zero x the half model at least "
                                "(each breaks a mirror plane of the lattice under the axis)")
    volume_correction: bool = True
    surface_correction: bool = True
    # 1 % of the impact energy is ~4 % of what the sheet absorbs at 100 m/s (~0.5 m/s of the drop);
    # the errors the studies reach: docs/accuracy.md
    max_energy_error: float = Field(DEFAULT_MAX_ENERGY_ERROR, gt=0.0, le=10.0,
                                    description="stop with an error when the ledger error |E0 - sum| / E0 "
                                                "exceeds this, -")


class Scene(_Frozen):
    plate: Plate = Plate()
    material: Material = Material()
    projectile: Projectile = Projectile()
    numerics: Numerics = Numerics()
    preset: str | None = Field(None, description="label of the preset this scene came from (not hashed)")

    @model_validator(mode="after")
    def _check(self) -> Scene:
        if not all(0.0 <= r <= 0.5 for r in self.numerics.registration):
            raise ValueError(f"numerics.registration {list(self.numerics.registration)}: each in [0, 0.5] lattice "
                             f"spacings (the lattice is mirror-symmetric about its cell edges and columns)")
        dx, t = self.numerics.dx, self.plate.thickness
        layers = layer_count(t, dx)
        if abs(layers * dx - t) > 0.05 * dx:
            raise ValueError(
                f"numerics.dx ({dx} m) must divide plate.thickness ({t} m) into whole layers "
                f"(nearest: dx = {t / layers:.6g} m for {layers} layers)")
        if self.projectile.diameter >= self.plate.span_diameter:
            raise ValueError(
                f"projectile.diameter ({self.projectile.diameter} m) must be smaller than "
                f"plate.span_diameter ({self.plate.span_diameter} m)")
        reach, limit = footprint_reach(self)
        p = self.projectile
        if reach > limit and p.obliquity_deg > 0.0 and initial_reach(self) <= limit:
            drift = lateral_drift(self)
            raise ValueError(
                f"projectile.obliquity_deg ({p.obliquity_deg:g} deg) with projectile.axis_x/axis_y ({p.axis_x:g}, "
                f"{p.axis_y:g} m): the projectile drifts about {drift * 1e3:.3g} mm along +x before a perforation "
                f"settles, so its section reaches {reach * 1e3:.3g} mm from the plate centre, past {limit * 1e3:.3g} "
                f"mm = plate.span_diameter/2 less one horizon: contact with the clamped rim is not modelled; use a "
                f"smaller obliquity, move the axis towards -x or use a larger plate.span_diameter")
        if reach > limit:
            raise ValueError(
                f"projectile.axis_x/axis_y ({p.axis_x:g}, {p.axis_y:g} m) with projectile.diameter ({p.diameter:g} m): "
                f"the projectile's section reaches {reach * 1e3:.3g} mm from the plate centre, past "
                f"{limit * 1e3:.3g} mm = plate.span_diameter/2 ({0.5 * self.plate.span_diameter * 1e3:.3g} mm) less one "
                f"horizon: contact with the clamped rim is not modelled (the projectile would pass through it); "
                f"move the axis inwards or use a larger plate.span_diameter")
        m = self.horizon_factor_used
        if not 1.5 <= m <= MAX_HORIZON_FACTOR:
            raise ValueError(
                f"numerics.horizon ({self.horizon:.4g} m) is {m:.3g} lattice spacings of dx = {self.effective_dx:.4g} m: "
                f"allowed 1.5 to {MAX_HORIZON_FACTOR:g} (change numerics.horizon or numerics.dx)")
        if self.material.bond_law == "ductile" and self.ultimate_stretch <= self.material.yield_stretch:
            raise ValueError(
                f"material.ultimate_stretch_horizon: at the horizon {self.horizon:.4g} m the fixed fracture energy "
                f"needs s_u = {self.ultimate_stretch:.4g}, not above material.yield_stretch "
                f"({self.material.yield_stretch}): use a smaller numerics.horizon")
        sym = self.numerics.symmetry
        if sym == "quarter" and p.obliquity_deg > 0.0:
            raise ValueError(f"numerics.symmetry 'quarter' with projectile.obliquity_deg = {p.obliquity_deg:g}: an "
                             f"oblique impact (lateral velocity along +x) is not mirror-symmetric about x = 0; use "
                             f"'half', 'full' or 'auto'")
        if sym in ("half", "quarter") and not mirror_allowed(self, sym):
            raise ValueError(f"numerics.symmetry: the impact axis (projectile.axis_x/axis_y plus the lattice's "
                             f"numerics.registration) is off the mirror plane(s) of a {sym} model; use 'full' or "
                             f"'auto'")
        n = estimated_points(self)
        if n > MAX_POINTS:
            raise ValueError(
                f"numerics.dx ({dx} m) gives about {n:,} points, over the limit of {MAX_POINTS:,}: "
                f"use a larger dx or a smaller plate.span_diameter")
        if n < 50:
            raise ValueError(f"numerics.dx ({dx} m) gives only {n} points: use a smaller dx")
        nb = estimated_bonds(self)
        if nb > MAX_BONDS:
            raise ValueError(
                f"numerics.dx ({dx} m) with a horizon of {m:.3g} dx gives about {nb:,} directed bonds, over the "
                f"limit of {MAX_BONDS:,}: use a larger dx, a smaller horizon or a smaller plate.span_diameter")
        return self

    def canonical_json(self) -> str:
        """Fully resolved scene as sorted JSON, without the preset label. projectile.obliquity_deg is
        left out at its default 0, so a normal-impact scene keeps the hash it had before the field
        existed (stored results and runs are found by it)."""
        data = self.model_dump(mode="json", exclude={"preset"})
        if self.projectile.obliquity_deg == 0.0:
            del data["projectile"]["obliquity_deg"]
        return json.dumps(data, sort_keys=True, separators=(",", ":"))

    def scene_hash(self) -> str:
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()[:16]

    @property
    def effective_dx(self) -> float:
        """Lattice spacing actually used: thickness / whole number of layers, m."""
        t = self.plate.thickness
        return t / self.layers

    @property
    def layers(self) -> int:
        """Lattice layers through the thickness."""
        return layer_count(self.plate.thickness, self.numerics.dx)

    @property
    def horizon(self) -> float:
        """delta, m: numerics.horizon, or horizon_factor lattice spacings."""
        h = self.numerics.horizon
        return h if h is not None else self.numerics.horizon_factor * self.effective_dx

    @property
    def horizon_factor_used(self) -> float:
        """m = delta / dx of the lattice that runs, -."""
        return self.horizon / self.effective_dx

    @property
    def family_reach(self) -> float:
        """Farthest partner of the neighbour family, m (the clamp ring is this wide)."""
        return self.horizon + (0.5 * self.effective_dx if self.numerics.family == "overlap" else 0.0)

    @property
    def ultimate_stretch(self) -> float:
        """s_u used at this scene's horizon: material.ultimate_stretch, or scaled to keep the bond fracture
        energy fixed when material.ultimate_stretch_horizon is given."""
        mat = self.material
        ref = mat.ultimate_stretch_horizon
        if ref is None:
            return mat.ultimate_stretch
        # G ~ delta s_y (s_u - s_y/2) (Silling & Askari 2005 bond energy, integrated over the horizon)
        return 0.5 * mat.yield_stretch + (mat.ultimate_stretch - 0.5 * mat.yield_stretch) * ref / self.horizon

    @property
    def cap_time(self) -> float:
        """Simulated time after which a run stops as undecided, s."""
        n = self.numerics
        return n.end_time if n.end_time is not None else n.max_time

    @property
    def model_axis(self) -> tuple[float, float]:
        """The impact axis in the lattice's frame, m: the impact point plus the lattice registration."""
        rx, ry = self.numerics.registration
        return self.projectile.axis_x + rx * self.effective_dx, self.projectile.axis_y + ry * self.effective_dx

    @property
    def centred(self) -> bool:
        """The axis sits on both of the lattice's mirror planes (quarter model allowed)."""
        return self.model_axis == (0.0, 0.0)


# The stop rule's travel margin beyond the nose and the sheet, m, and its quiet window, s
# (solver.stop_rule._TRAVEL_MARGIN and QUIET_WINDOW: the description layer does not import the
# solver; test_oblique keeps them equal).
TRAVEL_MARGIN = 2e-3
QUIET_WINDOW = 10e-6


def lateral_drift(scene: Scene) -> float:
    """About how far along +x an oblique projectile moves before a perforation is settled, m: tan(theta)
    x the depth it travels meanwhile (the nose, the sheet and the stop rule's travel margin), plus
    the lateral speed V sin(theta) held over two quiet windows (the window without axial contact
    the stop rule waits for, and its clear-ahead test asked every half window). An estimate that
    fails fast on a scene that cannot fit (the lateral speed is held, the sheet only slows it): a
    run that drifts farther is stopped by Stepper.check's drift guard rather than letting the
    section pass silently through the clamp."""
    p = scene.projectile
    if p.obliquity_deg == 0.0:
        return 0.0
    r = 0.5 * p.diameter
    # axial nose length, tip to full diameter (physics.nose.nose_length, which imports Numba: the web
    # process validates scenes without it; a test keeps the two equal)
    nose = r if p.nose == "hemispherical" else r / math.tan(math.radians(p.cone_angle_deg) / 2) \
        if p.nose == "conical" else 0.0
    theta = math.radians(p.obliquity_deg)
    depth = nose + scene.plate.thickness + TRAVEL_MARGIN
    return math.tan(theta) * depth + 2.0 * QUIET_WINDOW * p.impact_velocity * math.sin(theta)


def section_reach(scene: Scene, ax: float, ay: float) -> float:
    """How far the projectile's section with its axis at (ax, ay) m reaches from the plate centre, m
    (a disc: the distance of the axis plus the radius; a square: the larger offset plus the radius)."""
    off = math.hypot(ax, ay) if scene.plate.span_shape == "disc" else max(abs(ax), abs(ay))
    return off + 0.5 * scene.projectile.diameter


def reach_limit(scene: Scene) -> float:
    """How far from the plate centre the section may reach, m: one horizon inside the free span's rim,
    where the clamp begins (half the diameter or side, less the horizon)."""
    return 0.5 * scene.plate.span_diameter - scene.horizon


def initial_reach(scene: Scene) -> float:
    """section_reach at the impact point, m."""
    return section_reach(scene, scene.projectile.axis_x, scene.projectile.axis_y)


def footprint_reach(scene: Scene) -> tuple[float, float]:
    """(how far the projectile's section reaches from the plate centre, how far it may), m: it must
    stay one horizon inside the free span's rim, where the clamp begins (reach_limit); an oblique
    impact is judged over its whole path, from the impact point to it moved by its lateral drift
    along +x (lateral_drift): the reach is convex in the axis position, so the larger of the two
    ends bounds the path."""
    p = scene.projectile
    drifted = section_reach(scene, p.axis_x + lateral_drift(scene), p.axis_y)
    return max(initial_reach(scene), drifted), reach_limit(scene)


def estimated_points(scene: Scene) -> int:
    """Material points of the whole plate (free span and clamp ring)."""
    dx = scene.effective_dx
    side = scene.plate.span_diameter + 2 * scene.family_reach
    area = side * side * (math.pi / 4 if scene.plate.span_shape == "disc" else 1.0)
    return int(area / dx**2) * scene.layers


def estimated_bonds(scene: Scene) -> int:
    """Directed bonds of the model that runs: points times the family's volume in lattice nodes, cut
    by the sheet's faces (within 10 % of the count; for the size limit)."""
    m = scene.family_reach / scene.effective_dx
    r = int(math.ceil(m))
    t = scene.layers
    per_point = 0.0
    for iz in range(t):  # nodes of the family inside the sheet, averaged over the layers
        for dz in range(-r, r + 1):
            if 0 <= iz + dz < t:
                per_point += math.pi * max(0.0, m * m - dz * dz)
    per_point /= t
    return int(estimated_points(scene) * per_point * SHARE[resolve_symmetry(scene)])


def mirror_allowed(scene: Scene, symmetry: str) -> bool:
    """A normal impact of an axisymmetric nose on a disc or square span centred at the lattice
    origin is mirror-symmetric about y = 0 when the axis lies on that plane (half model), and also
    about x = 0 when it lies on both (quarter). An oblique impact's velocity (V sin theta, 0,
    -V cos theta) lies in the plane y = 0, so the scene is still exactly mirror-symmetric about it
    and a half model holds (the projectile's y-impulse from the model's points is cancelled by their
    mirror images, its x- and z-impulses are twice the model's); the x -> -x mirror of a quarter
    model would reverse the lateral velocity, so it is refused."""
    ax, ay = scene.model_axis
    if symmetry == "quarter":
        return ax == 0.0 and ay == 0.0 and scene.projectile.obliquity_deg == 0.0
    if symmetry == "half":
        return ay == 0.0
    return True


def resolve_symmetry(scene: Scene) -> str:
    """The model that runs: full, half (mirror plane y = 0) or quarter (x = 0 and y = 0)."""
    sym = scene.numerics.symmetry
    if sym == "auto":
        return next(s for s in ("quarter", "half", "full") if mirror_allowed(scene, s))
    if not mirror_allowed(scene, sym):
        raise ValueError(f"numerics.symmetry: this scene is not mirror-symmetric as a {sym} model needs; "
                         f"use 'full' or 'auto'")
    return sym


def with_overrides(scene: Scene, overrides: dict) -> Scene:
    """A new Scene with {section: {field: value}} merged in, fully validated."""
    data = scene.model_dump(mode="python")
    for section, fields in overrides.items():
        if section == "preset":
            data["preset"] = fields
            continue
        if section not in ("plate", "material", "projectile", "numerics"):
            raise ValueError(f"unknown scene section '{section}' (plate, material, projectile, numerics)")
        if not isinstance(fields, dict):
            raise ValueError(f"scene section '{section}' must be an object of fields")
        data[section] = {**data[section], **fields}
    return Scene.model_validate(data)


def describe_error(err: Exception) -> str:
    """One line naming the field(s) and the allowed range, from a pydantic ValidationError."""
    errors = getattr(err, "errors", None)
    if not callable(errors):
        return str(err)
    parts = []
    for e in errors():
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "__root__")
        msg = e.get("msg", "")
        msg = msg.removeprefix("Value error, ")
        ctx = e.get("ctx") or {}
        limits = ", ".join(f"{k} {v}" for k, v in ctx.items() if k in ("gt", "ge", "lt", "le"))
        if limits:
            msg = f"{msg} (allowed: {limits})"
        parts.append(f"{loc}: {msg}" if loc and not msg.startswith(loc) else msg)
    return "; ".join(parts)


def parse_assignments(items: list) -> dict:
    """['numerics.dx=0.0005', ...] -> {'numerics': {'dx': 0.0005}}; values are JSON where they parse."""
    out: dict = {}
    for item in items:
        key, sep, raw = item.partition("=")
        section, dot, field = key.partition(".")
        if not sep or not dot or not field:
            raise ValueError(f"--set '{item}': expected SECTION.FIELD=VALUE, e.g. numerics.dx=0.0005")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.setdefault(section, {})[field] = value
    return out
