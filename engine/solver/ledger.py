"""The energy ledger and the damage field of a run's state (outside the time loop, once per chunk).

Energies of the whole plate, J: a model's figures divided by its share of the plate. The terms and
why they close: docs/model.md (energy ledger).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..columns import LEDGER_TERMS as LEDGER_TERMS  # the terms, in the order they are summed
from .forces import elastic_energy, intact_bonds
from .state import P_CLAMP_X, P_CLAMP_Y, P_CLAMP_Z, P_LOSS, P_VX, P_VY, P_VZ, Body, BondLaw, BondState, Field, Stencil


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
    s = body.state
    e = {
        # 1/2 M |V|^2; the lateral terms are exactly 0 in a normal impact, which leaves its sum unchanged
        "ke_projectile": 0.5 * whole.projectile_mass * (s[P_VZ] ** 2 + (s[P_VX] ** 2 + s[P_VY] ** 2)),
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


def momentum(whole: Whole, field: Field, body: Body, law: BondLaw, clamp: np.ndarray, dt: float,
             v0: tuple[float, float, float]) -> dict:
    """The momentum balance of the whole plate and projectile, N s, per component (x, y, z): the
    projectile's M V, the sheet's P = sum m v, and the impulse R the clamp gave the sheet, which close
    M V + P = M V0 + R (Newton's third law: bond forces come in equal and opposite pairs, the contact
    gives the projectile minus what it gives the points). R is the trapezoid of the velocity Verlet
    kicks, R = -m dt (sum_{k=1..N} A^k - A^N / 2), A^k the clamped nodes' summed acceleration after
    step k (A^0 = 0: the sheet starts at rest): the kernel books the sum (P_CLAMP_*), the half step
    is taken here from the last step's acceleration (between chunks field.a still holds it). A
    model's figures are the plate's times 1/share in the components it resolves; a mirror plane's
    component is 0 for the whole plate by symmetry (y in a half model, x and y in a quarter).
    `error` is |M V0 + R - M V - P| / (M |V0|) per component, -. A normal impact's projectile is
    guided in x and y (Body.lateral = 0): the guide's impulse is not booked, so there only z closes
    in general. clamp: (k,) the clamped nodes (Scratch.clamp); dt: s; v0: initial velocity, m/s."""
    m_pt = law.density * law.volume
    scale = 1.0 / whole.share
    st = body.state
    M = whole.projectile_mass
    resolved = (whole.share >= 0.5, whole.share >= 1.0, True)  # x: full, half; y: full; z: all
    a_last = field.a[:, clamp].sum(axis=1) if len(clamp) else np.zeros(3)
    moving = field.movable.astype(bool)  # (n,) uint8 mask: as an index it would pick nodes 0 and 1
    out: dict = {"projectile": [], "plate": [], "clamp": [], "initial": [], "error": []}
    speed0 = float(np.sqrt(sum(c * c for c in v0)))
    for k, (pv, pc) in enumerate(((P_VX, P_CLAMP_X), (P_VY, P_CLAMP_Y), (P_VZ, P_CLAMP_Z))):
        if resolved[k]:
            proj = M * float(st[pv])
            plate = scale * m_pt * float(np.sum(field.v[k, moving]))
            react = scale * (float(st[pc]) + 0.5 * m_pt * dt * float(a_last[k]))
        else:
            proj = plate = react = 0.0
        init = M * v0[k]
        out["projectile"].append(proj)
        out["plate"].append(plate)
        out["clamp"].append(react)
        out["initial"].append(init)
        out["error"].append(abs(init + react - proj - plate) / (M * speed0))
    return out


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
