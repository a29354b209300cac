"""Cost of the contact search per step: all movable points against only those near the projectile.
Usage: .venv/bin/python bench/contact_candidates.py [preset]"""
import sys
import time

import numpy as np

from engine import preset
from engine.model import build_model
from engine.solver.contact import candidates, contact
from engine.solver.state import P_Z, Scratch
from engine.solver.stepper import Stepper


def per_call_ms(run, cand, reps=200):
    n = run.field.x.shape[1]
    scratch = Scratch(cand, np.zeros(n, np.int64), np.zeros((3, n)), np.zeros((3, n)))
    body = run.body._replace(state=run.body.state.copy())
    mass_point = run.law.density * run.law.volume
    contact(run.field, scratch, body, mass_point, run.model.dt)
    t = time.perf_counter()
    for _ in range(reps):
        contact(run.field, scratch, body, mass_point, run.model.dt)
    return 1e3 * (time.perf_counter() - t) / reps


def main() -> None:
    scene = preset(sys.argv[1] if len(sys.argv) > 1 else "standard", nose="hemispherical", impact_velocity=100.0,
                   numerics={"symmetry": "full"})
    model = build_model(scene)
    run = Stepper(model)
    run.body.state[P_Z] -= 0.5e-3  # tip half-way into the sheet: a realistic search
    everyone = np.flatnonzero(model.points.movable).astype(np.int64)
    chunk = model.n_steps // scene.numerics.history_points
    near = candidates(model.points.x, run.field.u, model.points.kind, model.points.dx, run.body.state, run.body.radius,
                      chunk * model.dt, 0.0)
    a, b = per_call_ms(run, everyone), per_call_ms(run, near)
    print(f"all movable points: {len(everyone)} checked, {a:.3f} ms/step; near the projectile: {len(near)} checked, "
          f"{b:.3f} ms/step (list rebuilt once per {chunk}-step chunk); ratio {a / b:.1f}x")


if __name__ == "__main__":
    main()
