"""Scene: the frozen, validated description of one impact simulation (SI units throughout).

A Scene is what the engine runs, what the service stores and what `scene_hash` identifies.
Field names are the contract of DESIGN.md §3.
"""
from __future__ import annotations

import hashlib
import json
import math
from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, model_validator

Nose = Literal["hemispherical", "conical", "blunt"]
BondLaw = Literal["ductile", "brittle"]
SpanShape = Literal["disc", "square"]
Symmetry = Literal["auto", "full", "quarter"]

# Guards against runs too big for one machine (a 24 GiB, 2-core box); the service may lower them.
MAX_POINTS = 2_000_000
MAX_END_TIME = 5e-3  # s


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)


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

    @model_validator(mode="after")
    def _check(self) -> "Material":
        if abs(self.poisson_ratio - 0.25) > 1e-12:
            raise ValueError("material.poisson_ratio: bond-based PD in 3-D fixes it at 0.25")
        if self.ultimate_stretch <= self.yield_stretch:
            raise ValueError(
                f"material.ultimate_stretch ({self.ultimate_stretch}) must exceed "
                f"material.yield_stretch ({self.yield_stretch})")
        return self


class Projectile(_Frozen):
    """Rigid projectile flying along -z, normal to the sheet, tip starting at the top face."""

    nose: Nose = "hemispherical"
    impact_velocity: float = Field(100.0, gt=0.0, le=1500.0, description="impact speed, m/s")
    mass: float = Field(0.030, gt=1e-4, le=10.0, description="kg")
    diameter: float = Field(0.013, ge=1e-3, le=0.1, description="shank diameter, m")
    cone_angle_deg: float = Field(90.0, ge=20.0, le=170.0, description="conical nose: included apex angle, deg")
    edge_radius: float = Field(0.0, ge=0.0, description="blunt nose: radius of the rounded edge, m (0 = sharp)")

    @model_validator(mode="after")
    def _check(self) -> "Projectile":
        if self.edge_radius > 0.5 * self.diameter:
            raise ValueError(
                f"projectile.edge_radius ({self.edge_radius}) must be in [0, diameter/2 = {0.5 * self.diameter}]")
        return self


class Numerics(_Frozen):
    dx: float = Field(0.25e-3, ge=5e-5, le=5e-3, description="lattice spacing, m")
    horizon_factor: float = Field(3.015, ge=1.5, le=5.0, description="m = delta/dx, -")
    dt_safety: float = Field(0.8, gt=0.0, le=1.0, description="dt = dt_safety * stable bound, -")
    dt: Optional[float] = Field(None, gt=0.0, description="explicit time step, s (None = from dt_safety)")
    end_time: float = Field(400e-6, gt=0.0, le=MAX_END_TIME, description="simulated time limit, s")
    symmetry: Symmetry = Field("auto", description="auto: quarter model where the scene allows it")
    snapshots: int = Field(6, ge=0, le=200, description="number of damage snapshots")
    history_points: int = Field(400, ge=10, le=20000, description="rows in the history")
    threads: Optional[int] = Field(None, ge=1, le=256, description="Numba threads (None = all cores)")
    # mixed: float64 arithmetic and plastic stretch, bond weights stored in float32 (12 instead of
    # 16 bytes per pair streamed, 4 instead of 8 where no pair of a run has yielded): 0.92x the
    # time of float64 on the standard full plate; residual velocity within 2.1e-4 of float64 on
    # the twelve budget runs (docs/performance.md; the budget is 0.5 %). float32 (all
    # single) is slower and fails that budget at dx = 0.2 mm (-2.4 %).
    precision: Literal["float64", "mixed", "float32"] = Field(
        "mixed", description="bond arithmetic and state: mixed = float64 with the bond weights stored in "
                             "float32; float64 = all double; float32 = bond arithmetic and state single. "
                             "Positions, velocities and the ledger stay float64")
    volume_correction: bool = True
    surface_correction: bool = True
    max_energy_error: float = Field(0.25, gt=0.0, le=10.0,
                                    description="stop with an error when the ledger error exceeds this, -")


class Scene(_Frozen):
    plate: Plate = Plate()
    material: Material = Material()
    projectile: Projectile = Projectile()
    numerics: Numerics = Numerics()
    preset: Optional[str] = Field(None, description="label of the preset this scene came from (not hashed)")

    @model_validator(mode="after")
    def _check(self) -> "Scene":
        dx, t = self.numerics.dx, self.plate.thickness
        layers = max(1, round(t / dx))
        if abs(layers * dx - t) > 0.05 * dx:
            raise ValueError(
                f"numerics.dx ({dx} m) must divide plate.thickness ({t} m) into whole layers "
                f"(nearest: dx = {t / layers:.6g} m for {layers} layers)")
        if self.projectile.diameter >= self.plate.span_diameter:
            raise ValueError(
                f"projectile.diameter ({self.projectile.diameter} m) must be smaller than "
                f"plate.span_diameter ({self.plate.span_diameter} m)")
        n = estimated_points(self)
        if n > MAX_POINTS:
            raise ValueError(
                f"numerics.dx ({dx} m) gives about {n:,} points, over the limit of {MAX_POINTS:,}: "
                f"use a larger dx or a smaller plate.span_diameter")
        if n < 50:
            raise ValueError(f"numerics.dx ({dx} m) gives only {n} points: use a smaller dx")
        return self

    def canonical_json(self) -> str:
        """Fully resolved scene as sorted JSON, without the preset label."""
        return json.dumps(self.model_dump(mode="json", exclude={"preset"}), sort_keys=True,
                          separators=(",", ":"))

    def scene_hash(self) -> str:
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()[:16]

    @property
    def effective_dx(self) -> float:
        """Lattice spacing actually used: thickness / whole number of layers, m."""
        t = self.plate.thickness
        return t / max(1, round(t / self.numerics.dx))

    @property
    def horizon(self) -> float:
        return self.numerics.horizon_factor * self.effective_dx


def estimated_points(scene: Scene) -> int:
    dx = scene.effective_dx
    side = scene.plate.span_diameter + 2 * scene.numerics.horizon_factor * dx
    area = side * side * (math.pi / 4 if scene.plate.span_shape == "disc" else 1.0)
    return int(area / dx**2) * max(1, round(scene.plate.thickness / dx))


def quarter_allowed(scene: Scene) -> bool:
    """A normal impact of an axisymmetric nose on a centred disc or square span is mirror-symmetric
    about the x=0 and y=0 planes (every scene this engine describes today)."""
    return True


def resolve_symmetry(scene: Scene) -> str:
    sym = scene.numerics.symmetry
    if sym == "auto":
        return "quarter" if quarter_allowed(scene) else "full"
    if sym == "quarter" and not quarter_allowed(scene):
        raise ValueError("numerics.symmetry: this scene is not mirror-symmetric; use 'full' or 'auto'")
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
