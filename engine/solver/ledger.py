"""The energy ledger and the damage field of a run's state (outside the time loop, once per chunk).

Energies of the whole plate, J: a model's figures divided by its share of the plate. The terms and
why they close: docs/model.md (energy ledger).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..columns import LEDGER_TERMS as LEDGER_TERMS  # the terms, in the order they are summed
from .forces import elastic_energy, intact_bonds
from .state import P_LOSS, P_VZ, Body, BondLaw, BondState, Field, Stencil


class Whole(NamedTuple):
    """What turns a model's figures into the whole plate's and closes them."""
    share: float            # of the plate the model holds (1, 1/2 or 1/4)
    projectile_mass: float  # kg, the whole projectile (Body.mass is the model's share of it)
    e0: float               # J, the impact energy (impact_energy)


def ledger(whole: Whole, stencil: Stencil, field: Field, bonds: BondState, body: Body, law: BondLaw,
           scratch: np.ndarray, elastic: bool = True) -> dict:
    """The terms of LEDGER_TERMS, J, and the balance errors against the impact energy E0 =
    1/2 M v0^2: balance_error |E0 - sum| / E0, mechanical_error the same without the contact loss.
    scratch: (n,) float64. elastic=False skips the one full bond pass (elastic_energy) and returns
    the other terms only, without the errors: the time loop books the elastic energy at its own
    cadence (timeloop.LEDGER_STEPS) and closes such rows with close()."""
    volume, density = law.volume, law.density
    scale = 1.0 / whole.share
    m_pt = density * volume
    e = {
        "ke_projectile": 0.5 * whole.projectile_mass * body.state[P_VZ] ** 2,
        "ke_plate": scale * 0.5 * m_pt * float(np.sum(field.v * field.v)),
        "plastic": scale * float(np.sum(bonds.e_plastic)),
        "broken": scale * float(np.sum(bonds.e_broken)),
        "contact_loss": scale * body.state[P_LOSS],
    }
    if not elastic:
        return e
    # ghosts are current: the loop fills them after the last change of the displacement
    elastic_energy(stencil, bonds, field.uc, volume, scratch)
    e["elastic"] = scale * float(np.sum(scratch))
    return close(e, whole.e0)


def impact_energy(mass: float, impact_velocity: float) -> float:
    """E0 = 1/2 M v0^2 of the whole projectile, J."""
    return 0.5 * mass * impact_velocity ** 2


def close(e: dict, e0: float) -> dict:
    """Adds the balance errors of the terms in e (all of LEDGER_TERMS) against E0 = e0, J:
    balance_error |E0 - sum| / E0, mechanical_error the same without the contact loss."""
    total = sum(e[k] for k in LEDGER_TERMS)
    e["balance_error"] = abs(e0 - total) / e0
    e["mechanical_error"] = abs(e0 - (total - e["contact_loss"])) / e0
    return e


def damage(stencil: Stencil, w: np.ndarray, n_initial: np.ndarray, scratch: np.ndarray) -> np.ndarray:
    """(n,) 1 - intact / initial bonds per node (0 off material); scratch: (n,) int32."""
    intact_bonds(stencil, w, scratch)
    return np.where(n_initial > 0, 1.0 - scratch / np.maximum(n_initial, 1), 0.0)
