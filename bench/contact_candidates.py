"""Cost of the contact search per step: all movable points against only those near the projectile.
Usage: .venv/bin/python bench/contact_candidates.py [preset]"""
import sys
import time

import numpy as np

from engine import preset
from engine.model import build_model
from engine.simulation import _candidates, _State
from engine.solver import kernels as K


def per_call_ms(model, st, cand, reps=200):
    p = model.points
    args = (p.x, st.u, st.uc, st.v, st.a_cand, cand, 7850.0 * p.volume, st.proj.copy(), model.model_mass, model.nose_code,
            0.0065, model.tan_half_angle, 0.0, model.dt, st.c_index, st.c_impulse)
    K.contact(*args)
    t = time.perf_counter()
    for _ in range(reps):
        K.contact(*args)
    return 1e3 * (time.perf_counter() - t) / reps


def main() -> None:
    scene = preset(sys.argv[1] if len(sys.argv) > 1 else "standard", nose="hemispherical", impact_velocity=100.0,
                   numerics={"symmetry": "full"})
    model = build_model(scene)
    st = _State(model)
    st.proj[0] -= 0.5e-3  # tip half-way into the sheet: a realistic search
    everyone = np.flatnonzero(model.points.movable).astype(np.int64)
    chunk = model.n_steps // scene.numerics.history_points
    near = _candidates(model, st, chunk * model.dt, 0.0)
    a, b = per_call_ms(model, st, everyone), per_call_ms(model, st, near)
    print(f"all movable points: {len(everyone)} checked, {a:.3f} ms/step; near the projectile: {len(near)} checked, "
          f"{b:.3f} ms/step (list rebuilt once per {chunk}-step chunk); ratio {a / b:.1f}x")


if __name__ == "__main__":
    main()
