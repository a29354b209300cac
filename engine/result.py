"""Result of a simulation: History, Snapshots, the outcome and run figures (SI units)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .columns import HISTORY_FIELDS as HISTORY_FIELDS  # the history's column names (re-exported)
from .physics.constants import bulk_modulus, ductile_fracture_energy
from .scene import DEFAULT_MAX_ENERGY_ERROR, Scene
from .solver.stop_rule import QUIET_WINDOW
from .uncertainty import (
    RUN_ONE,
    UNCHECKED,
    closeness_unchecked,
    domain_warning,
    near_ballistic_limit,
    nose_angle_warnings,
    uncertainty,
)

# A run that stopped came close when its footprint damage (Stepper.footprint_damage) reached this:
# the outcome may then flip with the lattice's registration. Chosen from tiny-plate runs of the three
# noses on two registrations (docs/results.md, "Near the ballistic limit"): rebounds within ~25 % of
# the limit speed measured 0.21-0.61, a rebound at about half of it 0.11-0.12. A false alarm costs an
# ensemble; a missed one, a wrong outcome stated as certain.
CLOSE_FOOTPRINT_DAMAGE = 0.2
# Signs that hold on any lattice: the sheet tore into petals or shed a plug around a nose it stopped
# (the standard lattice 1 m/s under the limit: embedded in petals, footprint damage 0.10). Where the
# damage threshold was not measured (uncertainty.closeness_unchecked) an open sheet is one too: there
# the rebounds 1-2 m/s under the limit had holes of 1-5 mm (a false alarm costs an ensemble).
TORN_MODES = ("plug", "petals", "plug+petals")


@dataclass(frozen=True)
class History:
    columns: dict  # name -> 1-D float64 array, names and units: engine.columns.HISTORY

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.columns["time"])


@dataclass(frozen=True)
class Snapshot:
    """The model's points at one time. Holds 7 float64 per point (what the service's memory check
    counts): the reference positions are one array shared by every snapshot of a run."""
    time: float               # s
    displacement: np.ndarray  # (n, 3) m
    velocity: np.ndarray      # (n, 3) m/s
    damage: np.ndarray        # (n,) 1 - intact/initial bonds, -
    reference: np.ndarray     # (n, 3) reference positions, m (shared, not a copy)

    @property
    def position(self) -> np.ndarray:
        """(n, 3) current positions, m."""
        return self.reference + self.displacement


@dataclass(frozen=True)
class Result:
    scene: Scene
    symmetry: str                 # 'full', 'half' or 'quarter' (model actually run)
    outcome: str                  # perforated, embedded, rebounded, undecided (engine.solver.stop_rule)
    decided: bool                 # False when the cap came before the outcome was settled
    decided_time: float | None  # s, when the stop rule settled the outcome (None: undecided)
    residual_velocity: float      # m/s: perforated: final speed |V| (oblique: with the lateral part); undecided:
                                  # speed at the cap (an upper bound, provisional); otherwise 0
    first_contact_time: float | None  # s, first step with an axial contact impulse (None: never)
    last_contact_time: float | None   # s, last such step
    history: History
    snapshots: list
    fixed: np.ndarray             # (n,) uint8 clamp mask of the points
    reference: np.ndarray         # (n, 3) reference positions, m
    n_points: int
    n_bonds: int                  # directed bonds of the model at the start
    n_steps: int
    dt: float                     # s
    dt_stable: float              # Silling-Askari bound, s
    simulated_time: float         # s
    wall_time_s: float
    setup_time_s: float
    energy_balance_error: float   # relative, end of run (ledger with contact dissipation)
    energy_balance_error_max: float  # relative, worst over the run
    mechanical_balance_error: float  # relative, without the contact term
    max_damage: float
    ultimate_stretch: float | None  # s_u the ductile bonds broke at (scaled when G is held fixed)
    detached_mass: float          # kg of the sheet no longer joined to the clamp at the end (plug, fragments)
    largest_piece_mass: float     # kg, the largest of those pieces (a plug: about the projectile's footprint)
    engine_version: str
    footprint_damage: float = 0.0  # mean damage of the sheet under the projectile's section at the end, -
    failure: dict | None = None   # how the sheet failed, from the final state (engine.failure; None: not read)
    # the projectile's velocity (x, y, z) at the end, m/s (an oblique impact's lateral part along x);
    # residual_velocity is its speed |V| for a perforation (None: not read)
    final_velocity: tuple | None = None
    # the momentum balance at the end, N s per component x, y, z (solver.ledger.momentum; None: not read)
    momentum: dict | None = None

    @property
    def perforated(self) -> bool:
        return self.outcome == "perforated"

    @property
    def velocity_drop(self) -> float:
        """v0 - v_r, m/s: what the sheet took from the projectile's speed."""
        return self.scene.projectile.impact_velocity - self.residual_velocity

    @property
    def rebound_velocity(self) -> float | None:
        """Signed speed along the flight direction at the end of a run that stopped (rebounded or
        embedded), m/s: negative = moving back. None for a perforation or an undecided run."""
        if self.outcome not in ("rebounded", "embedded"):
            return None
        return float(self.history["velocity"][-1])

    @property
    def stopped(self) -> bool:
        return self.decided and self.outcome in ("rebounded", "embedded")

    def closeness_signs(self) -> list:
        """How the sheet under a stopped projectile shows it was nearly through, in words (empty: no sign)."""
        if not self.stopped:
            return []
        out = []
        if self.footprint_damage >= CLOSE_FOOTPRINT_DAMAGE:
            out.append(f"lost {self.footprint_damage:.0%} of its bonds")
        f = self.failure or {}
        if f.get("mode") in TORN_MODES:
            out.append({"plug": "shed a plug", "petals": "tore into petals"}.get(f["mode"], "shed a plug and tore into petals"))
        hole = f.get("hole_diameter") or 0.0
        if hole > 0.0 and closeness_unchecked(self.scene):
            out.append(f"is open (a hole {hole * 1e3:.1f} mm across)")
        return out

    @property
    def came_close(self) -> bool:
        """A run that stopped with a sign that the sheet under the nose was nearly through (closeness_signs)."""
        return bool(self.closeness_signs())

    @property
    def outcome_confidence(self) -> str:
        """'high'; 'low' where the outcome or v_r could flip with the lattice (a stopped run that came
        close, a perforation near the ballistic limit); 'unchecked' for a stopped run with no sign on a
        scene where the closeness check was not measured (uncertainty.closeness_unchecked); 'none'
        when undecided."""
        if not self.decided:
            return "none"
        if self.came_close or near_ballistic_limit(self):
            return "low"
        return "unchecked" if self.stopped and closeness_unchecked(self.scene) else "high"

    @property
    def bond_updates_per_s(self) -> float:
        return self.n_bonds * self.n_steps / max(self.wall_time_s, 1e-12)

    @property
    def warnings(self) -> list:
        """Plain sentences about what limits this result (empty when nothing does)."""
        out = []
        if self.first_contact_time is None:
            out.append("the projectile never touched the sheet: no outcome")
        if not self.decided:
            out.append(f"undecided at the cap of {self.simulated_time * 1e6:.0f} us: the residual velocity is the "
                       f"speed at the cap, an upper bound; raise numerics.max_time")
        if self.decided and near_ballistic_limit(self):
            frac = self.velocity_drop / self.scene.projectile.impact_velocity
            out.append(f"{RUN_ONE}Near the ballistic limit (the sheet took {frac:.0%} of "
                       f"the impact speed) the residual velocity depends strongly on the lattice and its "
                       f"uncertainty is not calibrated here")
        signs = self.closeness_signs()
        unchecked = closeness_unchecked(self.scene) if self.stopped and not signs else []
        if signs:
            out.append(f"{RUN_ONE}The projectile {self.outcome} but the "
                       f"sheet under it {' and '.join(signs)}: near the ballistic limit a shifted lattice may perforate")
        elif unchecked:
            out.append(UNCHECKED + "; ".join(unchecked)
                       + ". Here a stopped run 1-2 m/s under the limit can show no sign of it; if the speed may be "
                       "near the limit, run an ensemble (--ensemble 4)")
        if (self.outcome == "rebounded" and self.last_contact_time is not None
                and self.decided_time is not None and self.decided_time - self.last_contact_time < QUIET_WINDOW):
            out.append("the rebound speed was taken while the sheet still touched the projectile: it may still change")
        if self.energy_balance_error_max > DEFAULT_MAX_ENERGY_ERROR:  # only where the guard was raised
            out.append(f"the energy balance error reached {self.energy_balance_error_max:.2g} of the impact energy, "
                       f"over the default guard {DEFAULT_MAX_ENERGY_ERROR:g} (numerics.max_energy_error is "
                       f"{self.scene.numerics.max_energy_error:g}): the sheet's share of the energy, and with it the "
                       f"residual velocity, is not trustworthy at that level")
        f = self.failure or {}
        span, delta = self.scene.plate.span_diameter, self.scene.horizon
        if (f.get("plug_diameter") or 0.0) > span - 2.0 * delta:  # the plug reaches the clamp's horizon
            out.append(f"the plug spans {f['plug_diameter'] * 1e3:.1f} mm of the {span * 1e3:.0f} mm free span: the sheet "
                       f"sheared at the clamped rim, not around the nose, so the failure data and the absorbed energy "
                       f"are this clamp's (docs/results.md, 'Failure at the clamp'); use a larger plate.span_diameter")
        out += nose_angle_warnings(self.scene)
        if self.scene.layers == 1:
            out.append("one layer of points through the thickness: the sheet has almost no bending stiffness and comes "
                       "out weaker than on two or more (docs/results.md, 'One layer'); use numerics.dx <= "
                       "plate.thickness / 2")
        beyond = domain_warning(self)
        if beyond is not None:
            out.append(beyond)
        return out

    def summary(self) -> dict:
        """The CLI/HTTP JSON contract (docs/results.md), exactly these keys."""
        p = self.scene.projectile
        u, method = uncertainty(self)
        return {
            "nose": p.nose,
            "impact_velocity": p.impact_velocity,
            "residual_velocity": self.residual_velocity,
            "residual_velocity_uncertainty": u,
            "uncertainty_method": method,
            "velocity_drop": self.velocity_drop,
            "rebound_velocity": self.rebound_velocity,
            "perforated": self.perforated,
            "outcome": self.outcome,
            "outcome_confidence": self.outcome_confidence,
            "footprint_damage": self.footprint_damage,
            "failure": self.failure if self.failure is not None else failure_not_read(),
            "decided": self.decided,
            "decided_time": self.decided_time,
            "first_contact_time": self.first_contact_time,
            "last_contact_time": self.last_contact_time,
            "n_points": self.n_points,
            "n_bonds": self.n_bonds,
            "n_steps": self.n_steps,
            "dt": self.dt,
            "simulated_time": self.simulated_time,
            "wall_time_s": self.wall_time_s,
            "bond_updates_per_s": self.bond_updates_per_s,
            "energy_balance_error": self.energy_balance_error,
            "energy_balance_error_max": self.energy_balance_error_max,
            "max_damage": self.max_damage,
            "preset": self.scene.preset,
            "dx": self.scene.effective_dx,
            "discretisation": discretisation(self.scene, self.symmetry, self.ultimate_stretch),
            "warnings": self.warnings,
            "engine_version": self.engine_version,
            "scene_hash": self.scene.scene_hash(),
        }


def failure_not_read() -> dict:
    """The failure block of a Result built without its final state (engine.failure reads it)."""
    from .failure import unknown_block

    return unknown_block()


def discretisation(scene: Scene, symmetry: str, ultimate_stretch: float | None) -> dict:
    """What ran: lattice, horizon, family, precision, model share, and the bond law's break point."""
    n = scene.numerics
    out = {
        "dx": scene.effective_dx, "layers": scene.layers, "horizon": scene.horizon,
        "horizon_factor": scene.horizon_factor_used, "family": n.family, "precision": n.precision,
        "registration": list(n.registration), "symmetry": symmetry, "bond_law": scene.material.bond_law,
    }
    if ultimate_stretch is not None:
        out["ultimate_stretch"] = ultimate_stretch
        m = scene.material
        out["fracture_energy"] = ductile_fracture_energy(  # J/m^2
            bulk_modulus(m.youngs_modulus, m.poisson_ratio), scene.horizon, m.yield_stretch, ultimate_stretch)
    return out
