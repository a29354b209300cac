"""The stop rule (engine.solver.stop_rule): no perforation before contact, the quiet window counted from the
last contact, undecided runs said so, the energy maximum, and history rows merged on long runs."""
import numpy as np
import pytest

from engine import SimulationError, preset, simulate
from engine.result import HISTORY_FIELDS
from engine.solver.stop_rule import EMBED_WINDOW, QUIET_WINDOW, REBOUND_FRACTION, REBOUND_WINDOW, Referee
from engine.solver.timeloop import HistoryRows


@pytest.fixture(scope="module")
def slender_cone():
    """A 30 degree cone at 100 m/s on a dx = 0.5 mm lattice: its tip threads between the point
    columns (dx/sqrt(2) off the axis) and is past the back face before anything touches it."""
    return simulate(preset("tiny", nose="conical", impact_velocity=100.0, projectile={"cone_angle_deg": 30.0}))


def test_a_slender_cone_touches_the_sheet_and_slows_down(slender_cone):
    r = slender_cone
    assert r.first_contact_time is not None
    # the tip was below the back face (z < 0) when the first point was met: it threaded through
    t = r.history["time"]
    tip_at_contact = np.interp(r.first_contact_time, t, r.history["tip_z"])
    assert tip_at_contact < 0.0
    assert r.outcome == "perforated" and r.decided
    # it really lost speed to the sheet, far beyond rounding (before the fix it kept all 100 m/s)
    assert r.velocity_drop > 1.0
    assert np.all(np.diff(r.history["velocity"]) <= 1e-9)


def test_perforation_is_decided_a_quiet_window_after_the_last_contact(slender_cone, tiny_hemi_150):
    for r in (slender_cone, tiny_hemi_150):
        assert r.decided and r.outcome == "perforated"
        assert r.first_contact_time <= r.last_contact_time < r.decided_time
        # the chunk that closes the window ends at most one chunk later
        assert r.decided_time - r.last_contact_time >= QUIET_WINDOW
        assert r.simulated_time == pytest.approx(r.decided_time)
        # the full-diameter section has left the sheet region or the plate is cleared around it
        assert r.history["tip_z"][-1] < 0.0


def test_a_run_cut_off_by_its_cap_is_undecided_everywhere():
    r = simulate(preset("tiny", nose="hemispherical", impact_velocity=150.0, numerics={"max_time": 20e-6}))
    assert r.outcome == "undecided" and not r.decided and r.decided_time is None
    assert not r.perforated
    s = r.summary()
    assert s["outcome"] == "undecided" and s["decided"] is False
    assert s["residual_velocity"] == pytest.approx(r.history["velocity"][-1])  # speed at the cap, provisional
    assert s["residual_velocity_uncertainty"] is None and "undecided" in s["uncertainty_method"]
    assert any("undecided" in w for w in s["warnings"])
    assert r.simulated_time == pytest.approx(20e-6, rel=0.05)


def test_a_run_without_contact_is_flagged():
    # the slender tip threads between the columns for its first microseconds
    r = simulate(preset("tiny", nose="conical", impact_velocity=100.0,
                        projectile={"cone_angle_deg": 20.0}, numerics={"max_time": 5e-6}))
    assert r.first_contact_time is None and r.last_contact_time is None
    assert r.outcome == "undecided" and not r.decided
    assert r.residual_velocity == pytest.approx(100.0)  # untouched, and said so
    assert any("never touched" in w for w in r.summary()["warnings"])


def test_a_slow_projectile_is_stopped_and_decided(tiny_slow_hemi):
    r = tiny_slow_hemi
    assert r.decided and r.outcome in ("rebounded", "embedded") and r.residual_velocity == 0.0
    v = r.history["velocity"]
    stop = r.history["time"][np.argmax(v <= 0.0)]
    if r.outcome == "rebounded":
        assert v[-1] < -REBOUND_FRACTION * 15.0
    else:
        assert r.decided_time - stop >= EMBED_WINDOW


@pytest.fixture(scope="module")
def tiny_slow_hemi():
    return simulate(preset("tiny", nose="hemispherical", impact_velocity=15.0))


def test_the_worst_energy_error_is_reported_and_guarded(tiny_hemi_150):
    r = tiny_hemi_150
    s = r.summary()
    assert s["energy_balance_error_max"] >= s["energy_balance_error"]
    assert s["energy_balance_error_max"] >= float(np.max(r.history["balance_error"]))
    assert s["energy_balance_error_max"] > 0.0
    # a tolerance below what the run reaches stops it with a message naming the field
    tight = r.scene.model_copy(update={"numerics": r.scene.numerics.model_copy(
        update={"max_energy_error": 0.5 * s["energy_balance_error_max"]})})
    with pytest.raises(SimulationError, match="numerics.max_energy_error"):
        simulate(tight)


def test_referee_never_calls_perforation_before_contact():
    calls = []

    def cleared(z):
        calls.append(z)
        return True

    ref = Referee(100.0, 6.5e-3, 1e-3, 1e-3, cleared)
    # past the back face, moving, quiet for long, but never touched: go on
    assert ref.judge(200e-6, -5e-3, 100.0, -1.0, -1.0) is None and calls == []
    # touched until 100 us: not before 110 us
    assert ref.judge(105e-6, -5e-3, 90.0, 1e-6, 100e-6) is None
    v = ref.judge(111e-6, -5e-3, 90.0, 1e-6, 100e-6)
    assert v.outcome == "perforated" and v.decided and v.time == 111e-6
    # the clear test looks below the full-diameter section, not below the tip
    assert calls == [pytest.approx(-5e-3 + 6.5e-3)]


def test_referee_calls_a_rebound_once_the_sheet_lets_go():
    def referee():
        r = Referee(40.0, 6.5e-3, 1e-3, 2e-3, lambda z: False)
        assert r.judge(100e-6, 0.5e-3, -0.1, 1e-6, 100e-6) is None  # stopped at 100 us, in contact
        return r

    back = -2 * REBOUND_FRACTION * 40.0
    r = referee()
    # moving back while the sheet still pushes: go on, the rebound speed is not final yet
    assert r.judge(150e-6, 0.6e-3, back, 1e-6, 150e-6) is None
    v = r.judge(161e-6, 0.7e-3, back, 1e-6, 150e-6)  # quiet for 11 us: it flew off
    assert v.outcome == "rebounded" and v.time == 161e-6
    r = referee()  # pushed back for ever: called at REBOUND_WINDOW after the stop, not before
    t = 100e-6 + REBOUND_WINDOW
    assert r.judge(t - 1e-6, 0.6e-3, back, 1e-6, t - 1e-6) is None
    assert r.judge(t, 0.6e-3, back, 1e-6, t).outcome == "rebounded"
    r = referee()  # not moving back: embedded EMBED_WINDOW after the stop, in contact or not
    assert r.judge(100e-6 + EMBED_WINDOW - 1e-6, 0.5e-3, -0.1, 1e-6, 140e-6) is None
    assert r.judge(100e-6 + EMBED_WINDOW, 0.5e-3, -0.1, 1e-6, 140e-6).outcome == "embedded"


def test_history_rows_merge_keeping_the_impulse():
    rows = HistoryRows(target=10, chunk=3)
    dt_chunk = 1e-6
    impulse = 0.0
    rows.add({name: 0.0 for name in HISTORY_FIELDS})
    for k in range(1, 101):
        f = float(k % 7)
        rows.add({**{name: 0.0 for name in HISTORY_FIELDS}, "time": k * dt_chunk, "contact_force": f})
        impulse += f * dt_chunk
    h = rows.history()
    assert 10 <= len(h) < 20 and h["time"][0] == 0.0 and h["time"][-1] == pytest.approx(100 * dt_chunk)
    assert rows.chunk > 3
    # each row's force is the mean over the interval since the row before, so sum(F dt) is the impulse
    t = h["time"]
    assert np.sum(h["contact_force"][1:] * np.diff(t)) == pytest.approx(impulse, rel=1e-12)


def test_a_near_limit_run_on_the_coarse_plate_is_not_cut_off_in_contact():
    # the case: 39 m/s on `coarse` used to stop at the old fixed 400 us end while the nose was
    # still in contact (at 393 us) and report a final answer
    r = simulate(preset("coarse", nose="hemispherical", impact_velocity=39.0))
    assert r.decided and r.outcome in ("perforated", "embedded", "rebounded")
    # its last contact lies within a quiet window of the old end: the old rule reported a final answer
    # before the sheet had let go of the nose for the quiet window
    assert r.last_contact_time > 400e-6 - QUIET_WINDOW
    assert r.decided_time - r.last_contact_time >= QUIET_WINDOW
    if r.perforated:
        assert 0.0 < r.residual_velocity < 39.0 and r.summary()["velocity_drop"] == pytest.approx(39.0 - r.residual_velocity)
