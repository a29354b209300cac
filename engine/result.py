"""Result of a simulation: History, Snapshots, the outcome and run figures (SI units)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene

# History columns, units in the name where not obvious; energies are of the whole plate, J.
HISTORY_FIELDS = (
    "time",              # s
    "tip_z",             # projectile tip height, m (plate back face at 0, top face at thickness)
    "velocity",          # projectile speed along the flight direction (-z), m/s
    "contact_force",     # axial force of the sheet on the projectile, mean over the interval, N
    "contact_points",    # points relocated in the last step of the interval
    "ke_projectile",     # J
    "ke_plate",          # J
    "elastic",           # elastic bond energy, J
    "plastic",           # plastic dissipation, J
    "broken",            # energy lost with broken bonds, J
    "contact_loss",      # energy the relocation contact dissipated, J
    "balance_error",     # |E0 - sum| / E0, -
)


@dataclass(frozen=True)
class History:
    columns: dict  # name -> 1-D float64 array, names from HISTORY_FIELDS

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.columns["time"])


@dataclass(frozen=True)
class Snapshot:
    time: float              # s
    position: np.ndarray     # (n, 3) current positions, m
    displacement: np.ndarray  # (n, 3) m
    damage: np.ndarray       # (n,) 1 - intact/initial bonds, -


@dataclass(frozen=True)
class Result:
    scene: Scene
    symmetry: str                 # 'full' or 'quarter' (model actually run)
    outcome: str                  # perforated, embedded, rebounded
    decided: bool                 # False when end_time came before the outcome was settled
    residual_velocity: float      # m/s, 0 unless perforated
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
    mechanical_balance_error: float  # relative, without the contact term
    max_damage: float
    engine_version: str

    @property
    def perforated(self) -> bool:
        return self.outcome == "perforated"

    @property
    def bond_updates_per_s(self) -> float:
        return self.n_bonds * self.n_steps / max(self.wall_time_s, 1e-12)

    def summary(self) -> dict:
        """The CLI/HTTP JSON contract of DESIGN.md §3, exactly these keys."""
        p = self.scene.projectile
        return {
            "nose": p.nose,
            "impact_velocity": p.impact_velocity,
            "residual_velocity": self.residual_velocity,
            "perforated": self.perforated,
            "outcome": self.outcome,
            "n_points": self.n_points,
            "n_bonds": self.n_bonds,
            "n_steps": self.n_steps,
            "dt": self.dt,
            "simulated_time": self.simulated_time,
            "wall_time_s": self.wall_time_s,
            "bond_updates_per_s": self.bond_updates_per_s,
            "energy_balance_error": self.energy_balance_error,
            "max_damage": self.max_damage,
            "preset": self.scene.preset,
            "dx": self.scene.effective_dx,
            "engine_version": self.engine_version,
            "scene_hash": self.scene.scene_hash(),
        }
