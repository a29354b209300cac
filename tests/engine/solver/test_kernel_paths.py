"""The force kernel's shortcuts change nothing: the thread split, the elastic-run path (no plastic
stretch read or written), the no-ghost path and skipping dead runs give the same numbers as the
general path."""
import numpy as np
import pytest

from engine import preset
from engine.discretization.lattice import GHOST, RUN_DEAD, RUN_ELASTIC, RUN_YIELDED, run_states
from engine.model import build_model
from engine.solver.forces import block_slot, forces, part_start
from engine.solver.state import BondState
from engine.solver.stepper import Stepper


@pytest.fixture(scope="module")
def impacted():
    """A tiny quarter model (mirror ghosts) 150 steps into a 150 m/s impact: elastic, yielded and
    dead runs side by side."""
    m = build_model(preset("tiny", nose="hemispherical", impact_velocity=150.0))
    run = Stepper(m)
    for _ in range(5):
        run.advance(30)
    for state in (RUN_ELASTIC, RUN_YIELDED, RUN_DEAD):
        assert np.any(run.bonds.runs == state)
    return m, run


# Two code paths of the force kernel (the lean elastic loop, the general loop) are compiled
# separately with reassociating fast-math: LLVM may sum a point's pair forces in another order in
# each, by the target's vector width (an AVX-512 EPYC differed by 8e-14 relative in 131 of 6144
# components). Each component is a sum of ~100 pair terms, so reordering moves it by at most
# ~100 ulp of the largest term: 1e-12 of the largest |a| bounds that with room. The same path
# (any thread split, with or without callbacks) stays bit-identical: that is a real property.
def assert_same_sum(x, y):
    np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * max(np.max(np.abs(y)), 1e-300))


def all_yielded(run):
    """Run states that send every run down the general path (sp read and written, none skipped)."""
    return np.full_like(run.bonds.runs, RUN_YIELDED)


def one_pass(m, run, parts=None, runs=None, sp=None):
    """One force pass on copies of the state: (a, w, sp, runs, e_plastic, e_broken)."""
    b = run.bonds
    copy = BondState(b.w.copy(), (b.sp if sp is None else sp).copy(), (b.runs if runs is None else runs).copy(),
                     np.zeros_like(b.e_plastic), np.zeros_like(b.e_broken))
    a = np.zeros_like(run.field.a)
    forces(run.stencil(parts), copy, run.law, run.field.uc, a)
    return (a, *copy)


@pytest.mark.parametrize("parts", [1, 3, 7])
def test_the_thread_split_does_not_change_the_result(impacted, parts):
    m, run = impacted
    ref = one_pass(m, run, parts=2)
    # blocks of one colour never share a node and each row sums its own energies: bit for bit
    for x, y in zip(one_pass(m, run, parts=parts), ref):
        np.testing.assert_array_equal(x, y)


def test_every_block_lands_in_exactly_one_part(impacted):
    m, _ = impacted
    b = m.bonds
    n_slots = len(b.stencil_weight)
    for c in range(2):
        c0, c1 = b.color_start[c], b.color_start[c + 1]
        for parts in (1, 2, 3, 16):
            cuts = [part_start(b.row_base, b.block_start, n_slots, c0, c1, p, parts) for p in range(parts + 1)]
            assert cuts[0] == c0 and cuts[-1] == c1 and cuts == sorted(cuts)


def test_the_split_balances_work_on_a_quarter_plate():
    m = build_model(preset("standard", nose="hemispherical", impact_velocity=100.0,
                                numerics={"registration": (0.0, 0.0)}))
    assert m.symmetry == "quarter"
    b = m.bonds
    n_slots = len(b.stencil_weight)

    def slot(blk):
        return block_slot(b.row_base, b.block_start, n_slots, blk)

    for c in range(2):
        c0, c1 = b.color_start[c], b.color_start[c + 1]
        mid = part_start(b.row_base, b.block_start, n_slots, c0, c1, 1, 2)
        work = [slot(mid) - slot(c0), slot(c1) - slot(mid)]
        largest_block = max(slot(k + 1) - slot(k) for k in range(c0, c1))
        # a cut at a block boundary can miss the even split by at most half the largest block
        assert abs(work[0] - work[1]) <= largest_block


def test_elastic_runs_and_dead_runs_take_shortcuts_without_changing_anything(impacted):
    m, stepper = impacted
    general = one_pass(m, stepper, runs=all_yielded(stepper))  # every run reads and writes sp, none skipped
    fast = one_pass(m, stepper)  # elastic runs take the lean path, dead runs are skipped
    assert_same_sum(fast[0], general[0])  # forces: sums over pairs, see assert_same_sum
    np.testing.assert_array_equal(fast[1], general[1])  # the same bonds intact and broken
    # plastic stretches where a bond is intact (each one pair's arithmetic, no sum); the general
    # path goes on updating the (unused) plastic stretch of broken bonds, a skipped dead run leaves
    # it as it was
    intact = fast[1] != 0.0
    np.testing.assert_allclose(fast[2][intact], general[2][intact], rtol=1e-12, atol=1e-15)
    # the energy sums are vector reductions whose lane count may differ between the two loops
    for x, y in zip(fast[4:], general[4:]):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=0)
    # each run's state says what its pairs hold; a dead run keeps its state untouched
    b = m.bonds
    w, sp, runs = fast[1], fast[2], fast[3]
    for r in range(len(b.row_node)):
        n, q0 = b.row_len[r], b.layer_start[b.row_layer[r]]
        for q in range(b.layer_start[b.row_layer[r] + 1] - q0):
            run = slice(b.row_base[r] + q * n, b.row_base[r] + (q + 1) * n)
            alive = np.any(w[run] != 0.0)
            plastic = np.any(sp[run] != 0.0)
            assert runs[r, q] == (RUN_DEAD if not alive else RUN_YIELDED if plastic else RUN_ELASTIC)
            if stepper.bonds.runs[r, q] == RUN_DEAD:
                np.testing.assert_array_equal(sp[run], stepper.bonds.sp[run])


def test_a_run_starts_dead_exactly_when_it_holds_no_bond():
    m = build_model(preset("standard", nose="hemispherical", impact_velocity=100.0,
                                numerics={"registration": (0.0, 0.0)}))
    b, runs = m.bonds, run_states(m.bonds)
    dead = 0
    for r in range(len(b.row_node)):
        n, q0 = b.row_len[r], b.layer_start[b.row_layer[r]]
        for q in range(b.layer_start[b.row_layer[r] + 1] - q0):
            s0 = b.row_base[r] + q * n
            empty = not np.any(b.stencil_weight[s0:s0 + n])
            assert runs[r, q] == (RUN_DEAD if empty else RUN_ELASTIC)
            dead += empty
    assert dead > 0.2 * runs.size  # a quarter plate: ghost-ghost pairs, partners off the plate


def test_a_first_yield_in_an_elastic_run_is_recorded(impacted):
    m, run = impacted
    sp_before = one_pass(m, run)[2]
    zero = np.zeros_like(run.bonds.sp)  # pretend nothing has yielded yet
    elastic = np.where(run.bonds.runs == RUN_DEAD, RUN_DEAD, RUN_ELASTIC).astype(np.uint8)
    a1, _, sp1, y1, ep1, _ = one_pass(m, run, runs=elastic, sp=zero)
    a2, _, sp2, _, ep2, _ = one_pass(m, run, runs=all_yielded(run), sp=zero)
    assert np.any(y1 == RUN_YIELDED)
    intact = run.bonds.w != 0.0
    # _settle stores what the general path stores (one pair's arithmetic: a few ulp at most)
    np.testing.assert_allclose(sp1[intact], sp2[intact], rtol=1e-12, atol=1e-15)
    assert np.count_nonzero(sp1[intact]) == np.count_nonzero(sp2[intact])  # the same bonds yielded
    assert_same_sum(a1, a2)
    np.testing.assert_allclose(ep1, ep2, rtol=1e-12, atol=0)  # reductions: see above
    assert not np.array_equal(sp1, sp_before)  # the reset really changed the input


def _pair_stretches(run, u):
    """(slots,) stretch of every stored pair, |y|/|xi| - 1 (Silling & Askari 2005), computed here in
    NumPy from the stencil, independent of the kernel; with the j index and its mirror-ghost share."""
    st = run.stencil()
    s = np.zeros(len(run.bonds.w))
    share = np.zeros(len(run.bonds.w))
    row_of = np.zeros(len(run.bonds.w), np.int64)
    ghost_row = run.model.points.kind == GHOST
    for r in range(len(st.row_node)):
        i0, n, lay = st.row_node[r], st.row_len[r], st.row_layer[r]
        i = i0 + np.arange(n)
        for q in range(st.layer_start[lay + 1] - st.layer_start[lay]):
            k = st.layer_k[st.layer_start[lay] + q]
            j = i + st.lin_off[k]
            slots = st.row_base[r] + q * n + np.arange(n)
            y = st.xi[:, k:k + 1].astype(np.float64) + u[:, j] - u[:, i]
            s[slots] = np.linalg.norm(y, axis=0) / float(st.length[k]) - 1.0
            share[slots] = np.where(ghost_row[j], 0.5, 1.0) * float(st.length[k])
            row_of[slots] = r
    return s, share, row_of


def test_one_pass_leaves_every_intact_pair_on_the_law_and_books_each_increment(impacted):
    """Whatever path a run takes (lean scan, booking only where a pair yields or breaks), after a
    force pass every intact pair lies within the yield band, every pair past the ultimate stretch is
    broken, and the plastic work booked equals c s_y |d sp| |xi| V^2 summed over the increments the
    pass stored (the paper's modified bond; docs/model.md)."""
    m, run = impacted
    before = run.bonds
    # the state a few steps on (the fixture's own step has booked its yields already)
    u = run.field.uc + (4 * m.dt * run.field.v).astype(run.field.uc.dtype)
    copy = BondState(before.w.copy(), before.sp.copy(), before.runs.copy(), np.zeros_like(before.e_plastic),
                     np.zeros_like(before.e_broken))
    forces(run.stencil(), copy, run.law, u, np.zeros_like(run.field.a))
    w, sp, e_plastic = copy.w, copy.sp, copy.e_plastic
    s, share, row_of = _pair_stretches(run, u.astype(np.float64))
    law, sy = run.law, run.law.yield_stretch
    live = before.w != 0.0  # pairs with a bond before the pass
    intact = live & (w != 0.0)
    # sp is stored in the plastic precision (float32 under `mixed`): its rounding, not the kernel's
    tol = 4 * np.finfo(sp.dtype).eps * max(float(np.max(np.abs(sp))), sy)
    assert np.all(np.abs(s[intact] - sp[intact].astype(np.float64)) <= sy + tol)  # no yield missed
    assert np.all(s[live & (w == 0.0)] >= law.break_stretch * (1 - 1e-12))  # broken: past s_u
    assert np.all(s[intact] < law.break_stretch * (1 + 1e-12))  # no break missed
    d_sp = np.abs(sp.astype(np.float64) - before.sp.astype(np.float64)) * (w != 0.0) * w.astype(np.float64)
    assert np.count_nonzero(d_sp) > 0  # the state is mid-impact: some pairs yield in this pass
    row_share = np.where(run.model.points.kind[run.stencil().row_node] == GHOST, 0.5, 1.0)
    expected = row_share * sy * np.bincount(row_of, weights=d_sp * share, minlength=len(e_plastic)) * law.volume
    # float32 storage of sp and w rounds each increment by ~1e-7 of |sp|: the booked sums agree to that
    np.testing.assert_allclose(e_plastic, expected, rtol=1e-5, atol=1e-6 * float(np.max(expected)))
