"""Quarter against full model on one scene: residual velocity and wall time (issue: model only what
a scene needs). Usage: .venv/bin/python bench/symmetry.py [preset] [nose] [velocity]"""
import json
import sys

from engine import preset, simulate
from engine.model import build_model


def main() -> None:
    name = sys.argv[1] if len(sys.argv) > 1 else "standard"
    nose = sys.argv[2] if len(sys.argv) > 2 else "hemispherical"
    v = float(sys.argv[3]) if len(sys.argv) > 3 else 100.0
    scene = preset(name, nose=nose, impact_velocity=v, numerics={"registration": (0.0, 0.0)})  # mirror-symmetric
    out = {}
    for sym in ("quarter", "full"):
        model = build_model(scene, sym)
        r = simulate(scene, model=model)
        out[sym] = {"residual_velocity": r.residual_velocity, "outcome": r.outcome, "wall_time_s": r.wall_time_s,
                    "n_points": r.n_points, "n_bonds": r.n_bonds, "n_steps": r.n_steps,
                    "energy_balance_error": r.energy_balance_error}
        print(sym, json.dumps(out[sym]), file=sys.stderr)
    q, f = out["quarter"], out["full"]
    out["relative_difference"] = abs(q["residual_velocity"] - f["residual_velocity"]) / f["residual_velocity"]
    out["speedup"] = f["wall_time_s"] / q["wall_time_s"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
