"""simulate(scene) -> Result, run_model(model) -> Result: the time loop in chunks of steps (a long
one in parts, so that the callbacks run every ~0.5 s), with the ledger, the guards, the stop rule
(solver.stop_rule), snapshots and the history."""
from __future__ import annotations

import time
from collections.abc import Callable

import numba
import numpy as np

from ..columns import HISTORY_FIELDS, LEDGER_TERMS
from ..errors import Cancelled
from ..model import Model, build_model
from ..physics.constants import DUCTILE
from ..physics.nose import nose_length
from ..result import History, Result, Snapshot
from ..scene import Scene
from ..version import __version__
from .failure_state import failure_block
from .ledger import close
from .snapshots import SnapshotSchedule
from .state import P_IMPULSE
from .stepper import Stepper
from .stop_rule import Referee, Verdict
from .threads import ThreadChoice

# progress(fraction 0..1, simulated time s): the fraction is against the referee's expected end,
# never decreases, and is 1.0 once, at the end. A progress object with a method
# finished(outcome, decided_time_s, simulated_time_s) also hears how the run ended, after that;
# one with a method row(time_s, speed_m_s) hears each history row as it is recorded (a live v(t)).
ProgressFn = Callable[[float, float], None]


# The elastic energy (a full bond pass, solver.forces.elastic_energy) is booked on a history row
# only when at least this many steps have passed since the last row that booked it, and on the
# last row; the other ledger terms are cheap and booked on every row. A row in between takes the
# elastic energy interpolated linearly in time between the booked rows around it (its balance
# errors follow from its terms), and the energy guard and the worst balance error of the result
# look only at booked rows. Chosen so that the ledger's pass costs at most ~1/16 of a force pass
# per step (a coarse run records a row every 2 steps: the pass took 25 % of its time).
LEDGER_STEPS = 16
_INTERPOLATED = ("elastic", "balance_error")  # None on a row until booked


class HistoryRows:
    """History rows, one per chunk of steps; past 2 x `target` rows, neighbouring pairs merge (the
    later state, the mean contact force) and the chunk doubles, so a run that goes on long keeps
    between `target` and 2 x `target` rows. A row added without the elastic energy (its
    _INTERPOLATED fields None) is completed when the next booked row comes (fill)."""

    def __init__(self, target: int, chunk: int, e0: float = 1.0):
        self.target, self.chunk, self.e0 = target, chunk, e0
        self.cols: dict[str, list] = {k: [] for k in HISTORY_FIELDS}

    def add(self, row: dict) -> None:
        for k in HISTORY_FIELDS:
            self.cols[k].append(row.get(k))
        if row.get("elastic") is not None:
            self._fill()
        if len(self.cols["time"]) >= 2 * self.target:
            self._merge()

    def replace_last(self, energy: dict) -> None:
        """The last row's ledger again, now with every term (the state has not changed since)."""
        for k in HISTORY_FIELDS:
            if k in energy:
                self.cols[k][-1] = energy[k]
        self._fill()

    def _fill(self) -> None:
        """Completes the rows between the last two booked rows (unbooked rows only ever trail)."""
        el, t = self.cols["elastic"], self.cols["time"]
        b = len(el) - 1
        a = b - 1
        while a >= 0 and el[a] is None:
            a -= 1
        if a < 0 or a == b - 1:
            return
        for i in range(a + 1, b):
            e = {k: self.cols[k][i] for k in LEDGER_TERMS if k != "elastic"}
            e["elastic"] = el[a] + (el[b] - el[a]) * (t[i] - t[a]) / (t[b] - t[a])
            close(e, self.e0)
            for k in _INTERPOLATED:
                self.cols[k][i] = e[k]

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


# Callbacks run at least this often (wall time, s) while a run goes on: a chunk of steps that
# would take longer is advanced in parts (Stepper.advance: same arithmetic as one call).
POLL_S = 0.5


class Parts:
    """Advances a chunk of steps in parts of at most ~poll_s of wall time each, sized from the
    measured wall time per step, and calls between(steps) after every part but the last. The first
    part of a run is one step (nothing measured yet: at the largest model one step takes well under
    a second), so even the first chunk of a scene with huge chunks stays responsive. A chunk whose
    whole expected time fits in poll_s goes in one call, so ordinary runs advance as before."""

    def __init__(self, run: Stepper, poll_s: float, between: Callable[[], None],
                 clock: Callable[[], float] = time.perf_counter):
        self.run, self.poll_s, self.between, self.clock = run, poll_s, between, clock
        self.s_per_step: float | None = None  # latest measured wall time per step, s

    def advance(self, n: int) -> int:
        done = 0
        while True:
            left = n - done
            if self.s_per_step is None:
                k = 1
            elif left * self.s_per_step <= self.poll_s:
                k = left
            else:  # parts of about half the budget: a slower part still fits in it
                k = min(left, max(1, int(0.5 * self.poll_s / self.s_per_step)))
            t = self.clock()
            n_contact = self.run.advance(k, opening=done == 0, closing=done + k == n)
            self.s_per_step = (self.clock() - t) / k
            done += k
            if done == n:
                return n_contact
            self.between()


def simulate(scene: Scene, progress: ProgressFn | None = None,
             should_stop: Callable[[], bool] | None = None, model: Model | None = None,
             poll_s: float = POLL_S) -> Result:
    """Discretise the scene (model.build_model) and run it (run_model). model: the scene's model,
    built already (an older form of run_model(model, ...); it must be this scene's)."""
    if model is not None and model.scene != scene:
        raise ValueError("simulate: the model given is not this scene's (run_model(model) runs a model)")
    t_setup = time.perf_counter()
    if model is None:
        model = build_model(scene)
    return run_model(model, progress, should_stop, poll_s, t_setup=t_setup)


def run_model(model: Model, progress: ProgressFn | None = None, should_stop: Callable[[], bool] | None = None,
              poll_s: float = POLL_S, t_setup: float | None = None) -> Result:
    """Run one impact until its outcome is decided (solver.stop_rule) or the cap is reached.
    progress(fraction, simulated_time_s) and should_stop() are called between chunks of steps, and
    at least every poll_s of wall time within a chunk that takes longer (it is then advanced in
    parts with the same arithmetic, so the results do not depend on the callbacks or the clock);
    should_stop() returning True raises Cancelled. t_setup: perf_counter() when the set-up began
    (the result's setup_time_s counts from there; default: now)."""
    threads_before = numba.get_num_threads()
    try:
        return _run(model, progress, should_stop, poll_s, time.perf_counter() if t_setup is None else t_setup)
    finally:  # the thread count is this thread's setting: leave it as found
        numba.set_num_threads(threads_before)


def _run(model: Model, progress: ProgressFn | None, should_stop: Callable[[], bool] | None, poll_s: float,
         t_setup: float) -> Result:
    scene = model.scene
    threads = ThreadChoice(scene.numerics.threads, model.n_bonds)
    threads.count()
    run = Stepper(model)
    num, proj = scene.numerics, scene.projectile
    dt, n_cap = model.dt, model.n_steps
    referee = Referee(proj.impact_velocity, nose_length(proj.nose, 0.5 * proj.diameter, proj.cone_angle_deg),
                      scene.plate.thickness, scene.cap_time, run.cleared)
    n_expected = max(1, int(referee.expected / dt))
    rows = HistoryRows(num.history_points, max(1, n_expected // num.history_points), run.whole.e0)
    schedule = SnapshotSchedule(num.snapshots)
    if num.snapshots:
        schedule.begin(run.snapshot())
    setup_s = time.perf_counter() - t_setup

    on_row = getattr(progress, "row", None)
    booked = [0]  # the step of the last row that booked the elastic energy

    def record(force: float, n_contact: int) -> dict | None:
        """A history row of the state now; returns the whole ledger where this row books the
        elastic energy (LEDGER_STEPS), else None."""
        full = run.steps == 0 or run.steps - booked[0] >= LEDGER_STEPS
        e = run.ledger(elastic=full)
        rows.add({"time": run.time, "tip_z": run.tip_z, "velocity": run.speed, "contact_force": force,
                  "contact_points": n_contact / model.share, **e})
        if on_row is not None:
            on_row(run.time, run.speed)
        if not full:
            return None
        booked[0] = run.steps
        return e

    first = record(0.0, 0)
    assert first is not None  # step 0 books every term
    energy: dict = first
    e_max = energy["balance_error"]
    def stop_if_asked() -> None:
        if should_stop is not None and should_stop():
            raise Cancelled(f"cancelled at step {run.steps} (t = {run.time * 1e6:.2f} us)")

    shown = [0.0]  # the largest fraction reported: an estimate that moves later never sends it back

    def report() -> None:
        if progress is not None:
            f = min(run.time / referee.estimated_end(run.time, run.tip_z, run.speed), 0.99)
            shown[0] = max(shown[0], f)
            progress(shown[0], run.time)

    def between_parts() -> None:
        report()
        stop_if_asked()

    # without callbacks nothing needs the loop back early: one call per chunk
    parts = Parts(run, poll_s, between_parts) if (progress is not None or should_stop is not None) else None
    t0 = time.perf_counter()
    verdict = None
    while run.steps < n_cap:
        stop_if_asked()
        n = min(rows.chunk, n_cap - run.steps)
        impulse_before = run.body.state[P_IMPULSE]
        threads.count()
        t_chunk = time.perf_counter()
        n_contact = parts.advance(n) if parts is not None else run.advance(n)
        threads.observe(n, time.perf_counter() - t_chunk)
        impulse = (run.body.state[P_IMPULSE] - impulse_before) / model.share  # whole projectile, N s
        e = record(impulse / (n * dt), n_contact)
        if e is not None:
            energy = e
            e_max = max(e_max, energy["balance_error"])
        run.check(e)
        left = int((referee.estimated_end(run.time, run.tip_z, run.speed) - run.time) / dt)
        if schedule.wants(run.steps, run.contact_times[0] >= 0.0, left):
            schedule.offer(run.steps, run.snapshot(), left)
        verdict = referee.judge(run.time, run.tip_z, run.speed, *run.contact_times)
        if verdict is not None:
            break
        report()
    if booked[0] != run.steps:  # the last row books the elastic energy too
        energy = run.ledger()
        rows.replace_last(energy)
        e_max = max(e_max, energy["balance_error"])
        run.check(energy)
    wall = time.perf_counter() - t0
    t_end = run.time
    if verdict is None:
        verdict = Verdict("undecided", False, None)
    if progress is not None:
        progress(1.0, t_end)
        finished = getattr(progress, "finished", None)
        if finished is not None:
            finished(verdict.outcome, verdict.time, t_end)
    snapshots: list[Snapshot] = schedule.finish(run.snapshot())
    speed = run.speed  # the normal component, which the outcome is judged on
    lateral = run.lateral_speed
    if lateral != 0.0:  # an oblique impact: the residual velocity is the speed |V| (a normal one: -V_z as before)
        full_speed = float(np.sqrt(speed * speed + lateral * lateral))
    if verdict.outcome == "perforated":
        v_r = speed if lateral == 0.0 else full_speed
    elif verdict.outcome == "undecided":
        # provisional: the sheet only slows the projectile, so an upper bound
        v_r = max(speed, 0.0) if lateral == 0.0 or speed <= 0.0 else full_speed
    else:
        v_r = 0.0
    t_first, t_last = run.contact_times
    detached_mass, largest_piece_mass = run.detached()
    failure = failure_block(run, verdict.outcome)
    history = rows.history()
    # the worst over the run: the booked rows, and the rows between them, whose elastic energy is
    # interpolated (an estimate, counted so that the figure stays an upper bound of the history's)
    e_max = max(e_max, float(np.max(history["balance_error"])))
    return Result(
        scene=scene, symmetry=model.symmetry, outcome=verdict.outcome, decided=verdict.decided,
        decided_time=verdict.time, residual_velocity=float(v_r),
        first_contact_time=t_first if t_first >= 0 else None,
        last_contact_time=t_last if t_last >= 0 else None,
        history=history, snapshots=snapshots, fixed=run.fixed(),
        reference=run.reference(),
        n_points=len(model.points.material), n_bonds=model.n_bonds, n_steps=run.steps, dt=dt,
        dt_stable=model.dt_stable,
        simulated_time=t_end, wall_time_s=wall, setup_time_s=setup_s,
        energy_balance_error=float(energy["balance_error"]), energy_balance_error_max=float(e_max),
        mechanical_balance_error=float(energy["mechanical_error"]),
        max_damage=float(max(np.max(s.damage) for s in snapshots)) if snapshots else 0.0,
        ultimate_stretch=model.constants.break_stretch if model.constants.law == DUCTILE else None,
        detached_mass=detached_mass, largest_piece_mass=largest_piece_mass,
        engine_version=__version__, footprint_damage=run.footprint_damage(), failure=failure,
        final_velocity=run.velocity, momentum=run.momentum(),
    )
