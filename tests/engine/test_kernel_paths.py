"""The force kernel's shortcuts change nothing: the thread split, the elastic-run path (no plastic
stretch read or written) and the no-ghost path give the same numbers as the general path."""
import numpy as np
import pytest

from engine import preset
from engine.model import build_model
from engine.simulation import _State, advance, max_speed
from engine.solver import kernels as K


@pytest.fixture(scope="module")
def impacted():
    """A tiny quarter model (mirror ghosts) 150 steps into a 150 m/s impact: yielded and elastic
    runs side by side."""
    m = build_model(preset("tiny", nose="hemispherical", impact_velocity=150.0))
    st = _State(m)
    for _ in range(5):
        advance(m, st, 30, max_speed(st))
    assert st.yielded.any() and not st.yielded.all()
    return m, st


def one_pass(m, st, parts=None, yielded=None):
    """One force pass on copies of the state: (a, w, sp, yielded, e_plastic, e_broken)."""
    sten = list(st.stencil(m))
    if parts is not None:
        sten[12] = parts
    w, sp = st.w.copy(), st.sp.copy()
    y = (st.yielded if yielded is None else yielded).copy()
    a = np.zeros_like(st.a)
    ep, eb = np.zeros_like(st.e_plastic), np.zeros_like(st.e_broken)
    c = m.constants
    K.forces(*sten, w, sp, y, st.uc, m.kernel_yield_stretch, c.break_stretch, 1.0 / m.scene.material.density,
             m.points.volume, a, ep, eb)
    return a, w, sp, y, ep, eb


@pytest.mark.parametrize("parts", [1, 3, 7])
def test_the_thread_split_does_not_change_the_result(impacted, parts):
    m, st = impacted
    ref = one_pass(m, st, parts=2)
    # blocks of one colour never share a node and each row sums its own energies: bit for bit
    for x, y in zip(one_pass(m, st, parts=parts), ref):
        np.testing.assert_array_equal(x, y)


def test_every_block_lands_in_exactly_one_part(impacted):
    m, _ = impacted
    b = m.bonds
    n_slots = len(b.stencil_weight)
    for c in range(2):
        c0, c1 = b.color_start[c], b.color_start[c + 1]
        for parts in (1, 2, 3, 16):
            cuts = [K._part(b.row_base, b.block_start, n_slots, c0, c1, p, parts) for p in range(parts + 1)]
            assert cuts[0] == c0 and cuts[-1] == c1 and cuts == sorted(cuts)


def test_the_split_balances_work_on_a_quarter_plate():
    m = build_model(preset("standard", nose="hemispherical", impact_velocity=100.0))
    assert m.symmetry == "quarter"
    b = m.bonds
    n_slots = len(b.stencil_weight)

    def slot(blk):
        return K._block_slot(b.row_base, b.block_start, n_slots, blk)

    for c in range(2):
        c0, c1 = b.color_start[c], b.color_start[c + 1]
        mid = K._part(b.row_base, b.block_start, n_slots, c0, c1, 1, 2)
        work = [slot(mid) - slot(c0), slot(c1) - slot(mid)]
        largest_block = max(slot(k + 1) - slot(k) for k in range(c0, c1))
        # a cut at a block boundary can miss the even split by at most half the largest block
        assert abs(work[0] - work[1]) <= largest_block


def test_elastic_runs_skip_the_plastic_stretch_without_changing_anything(impacted):
    m, st = impacted
    general = one_pass(m, st, yielded=np.ones_like(st.yielded))  # every run reads and writes sp
    fast = one_pass(m, st)  # runs never yielded take the elastic path
    for x, y in zip(fast[:3], general[:3]):  # forces, weights, plastic stretches: bit for bit
        np.testing.assert_array_equal(x, y)
    # the energy sums are vector reductions whose lane count may differ between the two loops
    for x, y in zip(fast[4:], general[4:]):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=0)
    # a run is flagged exactly when one of its pairs carries a plastic stretch
    b = m.bonds
    y = fast[3]
    for r in range(len(b.row_node)):
        n, q0 = b.row_len[r], b.layer_start[b.row_layer[r]]
        for q in range(b.layer_start[b.row_layer[r] + 1] - q0):
            s0 = b.row_base[r] + q * n
            assert bool(y[r, q]) == bool(np.any(fast[2][s0:s0 + n] != 0.0))


def test_a_first_yield_in_an_elastic_run_is_recorded(impacted):
    m, st = impacted
    none = np.zeros_like(st.yielded)
    sp_before = one_pass(m, st)[2]
    st_sp, st.sp = st.sp, np.zeros_like(st.sp)  # pretend nothing has yielded yet
    try:
        a1, _, sp1, y1, ep1, _ = one_pass(m, st, yielded=none)
        a2, _, sp2, _, ep2, _ = one_pass(m, st, yielded=np.ones_like(st.yielded))
    finally:
        st.sp = st_sp
    assert y1.any()
    np.testing.assert_array_equal(sp1, sp2)  # _first_yield stores what the general path stores
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_allclose(ep1, ep2, rtol=1e-12, atol=0)  # reductions: see above
    assert not np.array_equal(sp1, sp_before)  # the reset really changed the input
