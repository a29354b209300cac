"""The energy ledger and the damage field of a run's state (outside the time loop, once per chunk).

Energies of the whole plate, J: a model's figures divided by its share of the plate. The terms and
why they close: docs/model.md (energy ledger).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .forces import elastic_energy, intact_bonds
from .state import P_LOSS, P_VZ, Body, BondState, Field, Stencil

if TYPE_CHECKING:
    from ..model import Model

LEDGER_TERMS = ("ke_projectile", "ke_plate", "elastic", "plastic", "broken", "contact_loss")


def ledger(model: Model, stencil: Stencil, field: Field, bonds: BondState, body: Body,
           scratch: np.ndarray, elastic: bool = True) -> dict:
    """The terms of LEDGER_TERMS, J, and the balance errors against the impact energy E0 =
    1/2 M v0^2: balance_error |E0 - sum| / E0, mechanical_error the same without the contact loss.
    scratch: (n,) float64. elastic=False skips the one full bond pass (elastic_energy) and returns
    the other terms only, without the errors: the time loop books the elastic energy at its own
    cadence (timeloop.LEDGER_STEPS) and closes such rows with close()."""
    volume, density = model.points.volume, model.scene.material.density
    projectile_mass = model.scene.projectile.mass
    scale = 1.0 / model.share
    m_pt = density * volume
    e = {
        "ke_projectile": 0.5 * projectile_mass * body.state[P_VZ] ** 2,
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
    return close(e, impact_energy(model))


def impact_energy(model: Model) -> float:
    """E0 = 1/2 M v0^2 of the whole projectile, J."""
    p = model.scene.projectile
    return 0.5 * p.mass * p.impact_velocity ** 2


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
