"""simulate(scene) -> Result: the time loop in chunks, with ledger, guards, outcome and outputs."""
from __future__ import annotations

import time
from typing import Callable, Optional

import numba
import numpy as np

from . import __version__
from .errors import Cancelled, SimulationError
from .discretization.lattice import CLAMP, FREE, ghosts_before, run_states, slot_bonds
from .model import Model, build_model
from .outcome import Referee, Verdict
from .physics.constants import DUCTILE
from .physics.nose import nose_length
from .result import HISTORY_FIELDS, History, Result, Snapshot
from .scene import Scene
from .solver import kernels as K

ProgressFn = Callable[[float, float], None]  # (fraction 0..1, simulated time s)


class _State:
    """The arrays one run mutates, allocated once before the loop."""

    def __init__(self, model: Model):
        n = len(model.points.kind)
        T = model.dtype
        self.u = np.zeros((3, n))
        self.uc = self.u if T is np.float64 else np.zeros((3, n), T)  # displacement in the bond precision
        self.v = np.zeros((3, n))
        self.a = np.zeros((3, n), T)
        self.w = model.bonds.stencil_weight.astype(model.weight_dtype)
        self.sp = np.zeros(self.w.shape, model.plastic_dtype)
        self.runs = run_states(model.bonds)  # elastic, yielded or dead, per run of pairs
        self.xi = model.bonds.offsets.xi.astype(T)
        self.length = model.bonds.offsets.length.astype(T)
        self.inv_length = (1.0 / model.bonds.offsets.length).astype(T)
        rows = len(model.bonds.row_node)
        self.e_plastic = np.zeros(rows)  # per row of the stencil
        self.e_broken = np.zeros(rows)
        self.e_scratch = np.zeros(n)
        self.intact = np.zeros(n, np.int32)
        self.c_index = np.zeros(n, np.int64)  # contact scratch: points moved this step, their impulse
        self.c_impulse = np.zeros((3, n))
        self.a_cand = np.zeros((3, n))  # accelerations of the contact candidates
        self.movable = model.points.movable  # derived once, read every step
        self.ghosts_before = ghosts_before(model.points.kind)
        self.proj = np.zeros(K.PROJ_SIZE)  # indexed by kernels.P_*
        self.proj[K.P_Z] = model.scene.plate.thickness  # the tip starts at the top face
        self.proj[K.P_VZ] = -model.scene.projectile.impact_velocity  # -z is the flight direction
        self.proj[K.P_T_FIRST] = self.proj[K.P_T_LAST] = -1.0
        self.proj[K.P_AXIS_X], self.proj[K.P_AXIS_Y] = model.scene.model_axis

    @property
    def speed(self) -> float:
        """Projectile speed along the flight direction, m/s (negative: moving back)."""
        return -float(self.proj[K.P_VZ])

    def stencil(self, model: Model) -> tuple:
        """Stencil arguments of the kernels, geometry in the arithmetic precision; the block split
        follows the current Numba thread count."""
        b = model.bonds
        return (b.row_node, b.row_base, b.row_len, b.row_layer, b.layer_k, b.layer_start, b.lin_off,
                self.xi, self.length, self.inv_length, b.block_start, b.color_start,
                numba.get_num_threads(), model.points.kind, self.ghosts_before)


def ledger(model: Model, st: _State) -> dict:
    """Energies of the whole plate, J (a model's figures divided by its share of the plate)."""
    scale = 1.0 / model.share
    p = model.points
    # ghosts are current: the loop fills them after the last change of the displacement
    K.elastic_energy(*st.stencil(model), st.w, st.sp, st.runs, st.uc, p.volume, st.e_scratch)
    m_pt = model.scene.material.density * p.volume
    e = {
        "ke_projectile": 0.5 * model.scene.projectile.mass * st.proj[K.P_VZ] ** 2,
        "ke_plate": scale * 0.5 * m_pt * float(np.sum(st.v * st.v)),
        "elastic": scale * float(np.sum(st.e_scratch)),
        "plastic": scale * float(np.sum(st.e_plastic)),
        "broken": scale * float(np.sum(st.e_broken)),
        "contact_loss": scale * st.proj[K.P_LOSS],
    }
    e0 = 0.5 * model.scene.projectile.mass * model.scene.projectile.impact_velocity ** 2
    total = sum(e.values())
    e["balance_error"] = abs(e0 - total) / e0
    e["mechanical_error"] = abs(e0 - (total - e["contact_loss"])) / e0
    return e


def damage(model: Model, st: _State) -> np.ndarray:
    """(n,) 1 - intact / initial bonds per node (0 off material)."""
    b = model.bonds
    K.intact_bonds(b.row_node, b.row_base, b.row_len, b.row_layer, b.layer_start, b.lin_off, b.layer_k, st.w,
                   st.intact)
    n0 = model.bonds.n_initial
    return np.where(n0 > 0, 1.0 - st.intact / np.maximum(n0, 1), 0.0)


def _positions(model: Model, st: _State) -> np.ndarray:
    return model.points.x + st.u


def max_speed(st: _State) -> float:
    """Fastest point of the sheet, m/s."""
    return float(np.sqrt(np.max(np.sum(st.v * st.v, axis=0))))


def _axis_r2(model: Model, st: _State, y: np.ndarray) -> np.ndarray:
    """Squared distance of positions y (3, n) from the projectile's axis, m^2."""
    return (y[0] - st.proj[K.P_AXIS_X]) ** 2 + (y[1] - st.proj[K.P_AXIS_Y]) ** 2


def _candidates(model: Model, st: _State, horizon_time: float, vmax: float) -> np.ndarray:
    """Movable points the projectile can reach within horizon_time (contact work only near it),
    given the fastest point's speed vmax, m/s."""
    p = model.points
    y = _positions(model, st)
    reach = 2.0 * p.dx + (vmax + abs(st.proj[K.P_VZ])) * horizon_time * 1.5
    radius = 0.5 * model.scene.projectile.diameter
    near = (_axis_r2(model, st, y) < (radius + reach) ** 2) & (y[2] > st.proj[K.P_Z] - reach)
    return np.flatnonzero(near & (p.kind == FREE)).astype(np.int64)


def _cleared(model: Model, st: _State, z_top: float) -> bool:
    """Nothing still attached to the clamp lies inside the projectile's radius below height z_top
    (m), the part of the swept cylinder the nose has still to pass (a plug or fragments flying
    ahead do not count)."""
    p = model.points
    y = _positions(model, st)
    radius = 0.5 * model.scene.projectile.diameter
    ahead = np.flatnonzero((_axis_r2(model, st, y) < radius**2) & (y[2] < z_top) & (p.kind == FREE))
    if len(ahead) == 0:
        return True
    return not np.any(_attached_to_clamp(model, st)[ahead])


def _attached_to_clamp(model: Model, st: _State) -> np.ndarray:
    """(n,) bool: nodes joined to a clamped node through intact bonds."""
    return _pieces(model, st)[0]


def _pieces(model: Model, st: _State) -> tuple[np.ndarray, np.ndarray]:
    """((n,) bool joined to the clamp, (n,) label of each node's piece of the sheet: nodes joined
    through intact bonds)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    b, p = model.bonds, model.points
    n = len(p.kind)
    real = np.arange(n)
    real[p.ghost_dst] = p.ghost_src  # a bond to a ghost joins the ghost's partner
    node, k = slot_bonds(b)
    intact = st.w != 0
    i = node[intact]
    j = real[i + b.lin_off[k[intact]]]
    g = coo_matrix((np.ones(len(i), np.int8), (i, j)), shape=(n, n)).tocsr()
    _, label = connected_components(g, directed=False)
    return np.isin(label, np.unique(label[p.kind == CLAMP])), label


def _guard(model: Model, st: _State, step: int, t: float, energy: dict, vmax: float) -> None:
    where = f"at step {step} (t = {t * 1e6:.2f} us)"
    if not (np.isfinite(st.proj).all() and np.isfinite(st.u).all() and np.isfinite(st.v).all()):
        raise SimulationError(f"non-finite state {where}: lower numerics.dt_safety or use a finer numerics.dx")
    vlim = 0.25 * model.points.dx / model.dt
    if vmax > vlim:
        raise SimulationError(
            f"a point moves at {vmax:.4g} m/s {where}, over the stability limit dx/(4 dt) = {vlim:.4g} m/s: "
            f"lower numerics.dt_safety")
    lim = model.scene.numerics.max_energy_error
    if energy["balance_error"] > lim:
        raise SimulationError(
            f"energy balance error {energy['balance_error']:.3g} over numerics.max_energy_error = {lim} {where}: "
            f"lower numerics.dt_safety or use a finer numerics.dx")


def _snapshot(model: Model, st: _State, t: float) -> Snapshot:
    mat = model.points.material
    return Snapshot(time=t, position=np.ascontiguousarray(_positions(model, st)[:, mat].T),
                    displacement=np.ascontiguousarray(st.u[:, mat].T), damage=damage(model, st)[mat])


def advance(model: Model, st: _State, n_steps: int, vmax: float) -> int:
    """n_steps of the time loop; vmax (m/s) sizes the contact search. Returns the points in
    contact at the last step."""
    p, c, proj = model.points, model.constants, model.scene.projectile
    cand = _candidates(model, st, n_steps * model.dt, vmax)
    return K.run_steps(n_steps, model.dt, p.x, st.u, st.uc, st.v, st.a, st.movable, cand, p.ghost_dst,
                       p.ghost_src, p.ghost_flip, *st.stencil(model), st.w, st.sp, st.runs,
                       model.kernel_yield_stretch,
                       c.break_stretch, model.scene.material.density, p.volume, st.e_plastic, st.e_broken,
                       st.proj, model.model_mass, model.nose_code, 0.5 * proj.diameter, model.tan_half_angle,
                       proj.edge_radius, st.c_index, st.c_impulse, st.a_cand)


class _Rows:
    """History rows, one per chunk of steps; past 2 x `target` rows, neighbouring pairs merge (the
    later state, the mean contact force) and the chunk doubles, so a run that goes on long keeps
    between `target` and 2 x `target` rows."""

    def __init__(self, target: int, chunk: int):
        self.target, self.chunk = target, chunk
        self.cols = {k: [] for k in HISTORY_FIELDS}

    def add(self, row: dict) -> None:
        for k in HISTORY_FIELDS:
            self.cols[k].append(row[k])
        if len(self.cols["time"]) >= 2 * self.target:
            self._merge()

    def _merge(self) -> None:
        t = self.cols["time"]
        f = self.cols["contact_force"]
        # a row's force is the mean over the interval since the row before: merged, the time-weighted mean
        force = [f[0]] + [(f[i] * (t[i] - t[i - 1]) + f[i + 1] * (t[i + 1] - t[i])) / (t[i + 1] - t[i - 1])
                          for i in range(1, len(t) - 1, 2)]
        for k, v in self.cols.items():
            keep = [v[0]] + v[2::2]  # the t = 0 row, then the later row of each pair
            if len(v) % 2 == 0:
                keep.append(v[-1])  # an unpaired last row stays as it is
            self.cols[k] = keep
        if len(t) % 2 == 0:
            force.append(f[-1])
        self.cols["contact_force"] = force
        self.chunk *= 2

    def history(self) -> History:
        return History({k: np.asarray(v, dtype=np.float64) for k, v in self.cols.items()})


def simulate(scene: Scene, progress: Optional[ProgressFn] = None,
             should_stop: Optional[Callable[[], bool]] = None, model: Optional[Model] = None) -> Result:
    """Run one impact until its outcome is decided (engine.outcome) or the cap is reached.
    progress(fraction, simulated_time_s) and should_stop() are called between chunks of steps;
    should_stop() returning True raises Cancelled."""
    t_setup = time.perf_counter()
    if scene.numerics.threads:
        numba.set_num_threads(min(scene.numerics.threads, numba.config.NUMBA_NUM_THREADS))
    model = model or build_model(scene)
    st = _State(model)
    num, proj = scene.numerics, scene.projectile
    dt, n_cap = model.dt, model.n_steps
    radius = 0.5 * proj.diameter
    referee = Referee(proj.impact_velocity, nose_length(proj.nose, radius, proj.cone_angle_deg),
                      scene.plate.thickness, scene.cap_time, lambda z: _cleared(model, st, z))
    n_expected = max(1, int(referee.expected / dt))
    rows = _Rows(num.history_points, max(1, n_expected // num.history_points))
    snap_every = max(1, n_expected // num.snapshots) if num.snapshots else 0
    snapshots: list[Snapshot] = []
    setup_s = time.perf_counter() - t_setup

    def record(t: float, force: float, n_contact: int) -> dict:
        e = ledger(model, st)
        rows.add({"time": t, "tip_z": st.proj[K.P_Z], "velocity": st.speed, "contact_force": force,
                  "contact_points": n_contact / model.share, **e})
        return e

    energy = record(0.0, 0.0, 0)
    e_max = energy["balance_error"]
    t0 = time.perf_counter()
    step, vmax, verdict = 0, 0.0, None
    next_snap = snap_every
    while step < n_cap:
        if should_stop is not None and should_stop():
            raise Cancelled(f"cancelled at step {step} (t = {step * dt * 1e6:.2f} us)")
        n = min(rows.chunk, n_cap - step)
        impulse_before = st.proj[K.P_IMPULSE]
        n_contact = advance(model, st, n, vmax)
        step += n
        t = step * dt
        impulse = (st.proj[K.P_IMPULSE] - impulse_before) / model.share  # whole projectile, N s
        energy = record(t, impulse / (n * dt), n_contact)
        e_max = max(e_max, energy["balance_error"])
        vmax = max_speed(st)
        _guard(model, st, step, t, energy, vmax)
        if snap_every and step >= next_snap and len(snapshots) < num.snapshots:
            snapshots.append(_snapshot(model, st, t))
            next_snap += snap_every
        verdict = referee.judge(t, st.proj[K.P_Z], st.speed, st.proj[K.P_T_FIRST], st.proj[K.P_T_LAST])
        if verdict is not None:
            break
        if progress is not None:
            progress(min(t / referee.estimated_end(t, st.proj[K.P_Z], st.speed), 0.99), t)
    wall = time.perf_counter() - t0
    t_end = step * dt
    if verdict is None:
        verdict = Verdict("undecided", False, None)
    if progress is not None:
        progress(1.0, t_end)
    if not snapshots or snapshots[-1].time < t_end:
        snapshots.append(_snapshot(model, st, t_end))
    mat = model.points.material
    speed = st.speed
    if verdict.outcome == "perforated":
        v_r = speed
    elif verdict.outcome == "undecided":
        v_r = max(speed, 0.0)  # provisional: the sheet only slows the projectile, so an upper bound
    else:
        v_r = 0.0
    t_first, t_last = (float(st.proj[k]) for k in (K.P_T_FIRST, K.P_T_LAST))
    attached, label = _pieces(model, st)
    loose = (model.points.kind == FREE) & ~attached
    detached = int(np.count_nonzero(loose))
    largest = int(np.bincount(label[loose]).max()) if detached else 0
    return Result(
        scene=scene, symmetry=model.symmetry, outcome=verdict.outcome, decided=verdict.decided,
        decided_time=verdict.time, residual_velocity=float(v_r),
        first_contact_time=t_first if t_first >= 0 else None,
        last_contact_time=t_last if t_last >= 0 else None,
        history=rows.history(), snapshots=snapshots, fixed=(model.points.kind[mat] == CLAMP).astype(np.uint8),
        reference=np.ascontiguousarray(model.points.x[:, mat].T),
        n_points=len(mat), n_bonds=model.n_bonds, n_steps=step, dt=dt,
        dt_stable=model.dt_stable,
        simulated_time=t_end, wall_time_s=wall, setup_time_s=setup_s,
        energy_balance_error=float(energy["balance_error"]), energy_balance_error_max=float(e_max),
        mechanical_balance_error=float(energy["mechanical_error"]),
        max_damage=float(max(np.max(s.damage) for s in snapshots)) if snapshots else 0.0,
        ultimate_stretch=model.constants.break_stretch if model.constants.law == DUCTILE else None,
        detached_mass=detached * scene.material.density * model.points.volume / model.share,
        # times 1/share: exact for a piece across the mirror planes (a plug), its mirror images
        # counted with it for a piece off them
        largest_piece_mass=largest * scene.material.density * model.points.volume / model.share,
        engine_version=__version__,
    )
