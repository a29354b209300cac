"""The columns of a run's history, once: name, SI unit, a label for people, and which are terms of
the energy ledger. The history (engine.result), the ledger (engine.solver.ledger), the HDF5 file's
`units` attributes (engine.io.hdf5) and the studies (pdimpact.accuracy) take their names from here;
outside tools (a CSV header, JSON units, an integrity check, figure legends, a page) read
`column_table()`.

No Numba and no NumPy here: the web process reads it.

Units are SI; "-" is dimensionless, "1" a count. Energies are of the whole plate (a quarter or half
model's figures times 1/share) and the ledger's terms sum to the impact energy E0 = 1/2 M v0^2 up to
the balance error (docs/model.md, energy ledger).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

# What a ledger term is: kinetic energy, energy stored in the bonds, or energy dissipated for good.
Ledger = Literal["kinetic", "stored", "dissipated"]


@dataclass(frozen=True)
class Column:
    name: str                    # the history column (HDF5 /history/<name>, Result.history[name])
    unit: str                    # SI; "-" dimensionless, "1" a count
    label: str                   # short words for a legend or a table head
    description: str             # one line: what it holds
    ledger: Ledger | None = None  # a term of the energy ledger (None: not one)
    of: Literal["projectile", "sheet", "run"] = "run"  # whose quantity it is


HISTORY: tuple[Column, ...] = (
    Column("time", "s", "time", "simulated time"),
    Column("tip_z", "m", "tip height", "projectile tip height (plate back face at 0, top face at the thickness)",
           of="projectile"),
    Column("velocity", "m/s", "projectile velocity", "projectile speed along the flight direction (-z); negative: moving back",
           of="projectile"),
    Column("contact_force", "N", "contact force",
           "axial force of the sheet on the projectile, mean over the interval since the row before", of="projectile"),
    Column("contact_points", "1", "contact points", "points relocated by the contact in the last step of the interval",
           of="sheet"),
    Column("ke_projectile", "J", "projectile kinetic", "kinetic energy of the projectile", "kinetic", "projectile"),
    Column("ke_plate", "J", "plate kinetic", "kinetic energy of the plate", "kinetic", "sheet"),
    Column("elastic", "J", "elastic (bonds)", "elastic energy stored in the bonds", "stored", "sheet"),
    Column("plastic", "J", "plastic work", "energy dissipated in plastic flow of the bonds", "dissipated", "sheet"),
    Column("broken", "J", "broken bonds", "energy lost with broken bonds", "dissipated", "sheet"),
    Column("contact_loss", "J", "contact loss", "energy the relocation contact dissipated", "dissipated", "sheet"),
    Column("balance_error", "-", "balance error", "|E0 - sum of the ledger terms| / E0"),
)

_BY_NAME = {c.name: c for c in HISTORY}

HISTORY_FIELDS: tuple[str, ...] = tuple(c.name for c in HISTORY)  # the history's columns, in order
LEDGER_TERMS: tuple[str, ...] = tuple(c.name for c in HISTORY if c.ledger is not None)  # sum to E0
HISTORY_UNITS: dict[str, str] = {c.name: c.unit for c in HISTORY}
LEDGER_UNIT: str = HISTORY_UNITS[LEDGER_TERMS[0]]  # every ledger term's (J): they add up to E0
assert all(HISTORY_UNITS[k] == LEDGER_UNIT for k in LEDGER_TERMS), "the ledger's terms need one unit"


def column(name: str) -> Column:
    """The column called name; KeyError for a name not in the history."""
    return _BY_NAME[name]


def column_table() -> list[dict]:
    """The history's columns in order as JSON-able dicts (the Column fields), for readers outside
    the engine: what to name, label and unit each column a file, a CSV or a figure holds."""
    return [asdict(c) for c in HISTORY]
