"""The failure block of a run's final state: the Stepper's arrays handed to engine.failure."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..discretization.lattice import CLAMP, FREE
from ..failure import failure_of
from .state import P_AXIS_X, P_AXIS_Y

if TYPE_CHECKING:
    from .stepper import Stepper


def failure_block(run: Stepper, outcome: str) -> dict[str, Any]:
    """The failure block of the state `run` holds now (the end of a run that ended in `outcome`)."""
    m = run.model
    scene = m.scene
    attached, label = run.pieces()
    s = run.body.state
    return failure_of(
        free=m.points.kind == FREE, solid=m.points.kind <= CLAMP, x=m.points.x, y=run.positions(), v=run.field.v,
        attached=attached, label=label,
        slots=m.bonds.slots, lin_off=m.bonds.lin_off, w=run.bonds.w, ghost_dst=m.points.ghost_dst,
        ghost_src=m.points.ghost_src, ghost_flip=m.points.ghost_flip, dx=m.points.dx,
        axis=(float(s[P_AXIS_X]), float(s[P_AXIS_Y])), radius=0.5 * scene.projectile.diameter,
        projectile_speed=run.speed, share=m.share, symmetry=m.symmetry, density=scene.material.density,
        thickness=scene.plate.thickness, layers=scene.layers, outcome=outcome,
        span=scene.plate.span_diameter)
