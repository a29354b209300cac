"""Time integration: velocity Verlet with the inner half kicks fused and mirror ghosts refreshed.
run_steps is the whole step loop of one chunk (the stable time step: model.stable_dt)."""
from __future__ import annotations

from numba import njit, prange

from .contact import contact
from .forces import forces
from .state import P_AXIS_X, P_AXIS_Y, P_CLAMP_X, P_CLAMP_Y, P_CLAMP_Z, P_TIME, P_VX, P_VY, P_VZ, P_Z

_OPTS = dict(cache=True, error_model="numpy")


@njit(**_OPTS)
def fill_ghosts(u, mirror):
    """Mirror ghosts take their partner's displacement with u_x / u_y negated across the plane
    (mirror: Mirror)."""
    dst, src, flip = mirror.dst, mirror.src, mirror.flip
    for g in range(dst.shape[0]):
        u[0, dst[g]] = flip[g, 0] * u[0, src[g]]
        u[1, dst[g]] = flip[g, 1] * u[1, src[g]]
        u[2, dst[g]] = u[2, src[g]]


@njit(parallel=True, **_OPTS)
def kick_drift(field, dt, kick_fraction):
    """v += kick_fraction dt a, then u += dt v (and its copy uc in the arithmetic precision), and a
    is zeroed for the next force pass (fused here: one pass over a less): kick_fraction 1/2 for
    the first step of a chunk, 1 where the closing half kick of the previous step is fused with
    this one (leapfrog). Fixed nodes have v = 0, so a select instead of a branch keeps them."""
    movable, u, uc, v, a = field.movable, field.u, field.uc, field.v, field.a
    h = kick_fraction * dt
    for i in prange(u.shape[1]):
        hi = h if movable[i] else 0.0
        for d in range(3):
            vd = v[d, i] + hi * a[d, i]
            v[d, i] = vd
            ud = u[d, i] + dt * vd
            u[d, i] = ud
            uc[d, i] = ud
            a[d, i] = 0.0


@njit(parallel=True, **_OPTS)
def kick(field, dt):
    """The closing half kick v += dt/2 a of the movable points."""
    movable, v, a = field.movable, field.v, field.a
    for i in prange(v.shape[1]):
        if movable[i]:
            for d in range(3):
                v[d, i] += 0.5 * dt * a[d, i]


@njit(nogil=True, **_OPTS)  # releases the GIL: a worker's heartbeat thread runs during a chunk
def run_steps(n_steps, dt, field, mirror, stencil, bonds, law, body, scratch, opening=True, closing=True):
    """Velocity Verlet (Silling & Askari 2005) with relocation contact for n_steps, the inner half
    kicks fused; returns the points in contact at the last step. Bundles: solver.state.
    The projectile moves with its velocity like the points (tip height, and with body.lateral > 0
    its axis); after each force pass the clamped nodes' summed bond force is booked as the clamp's
    reaction impulse (P_CLAMP_*, where scratch.clamp lists them).

    A chunk may run as several calls with the same arithmetic as one: opening=False fuses the
    first step's kick with the previous call's last one (no opening half kick), closing=False
    leaves the closing half kick to a later call (field.v then holds half-step velocities)."""
    mass_point = law.density * law.volume
    a, cand, a_cand, proj = field.a, scratch.candidates, scratch.a_cand, body.state
    clamp = scratch.clamp
    lateral = body.lateral
    n_in = 0
    for step in range(n_steps):
        for c in range(cand.shape[0]):  # contact needs a^n, which kick_drift zeroes
            for k in range(3):
                a_cand[k, c] = a[k, cand[c]]
        kick_drift(field, dt, 0.5 if (step == 0 and opening) else 1.0)
        proj[P_Z] += dt * proj[P_VZ]
        if lateral > 0:  # the axis drifts with the lateral velocity (the same update as the tip's)
            proj[P_AXIS_X] += dt * proj[P_VX]
            proj[P_AXIS_Y] += dt * proj[P_VY]
        proj[P_TIME] += dt
        n_in = contact(field, scratch, body, mass_point, dt)
        fill_ghosts(field.uc, mirror)
        forces(stencil, bonds, law, field.uc, field.a)
        if clamp.shape[0] > 0:  # Newton's third law: the clamp gives the sheet minus the bonds' force on it
            sx = 0.0
            sy = 0.0
            sz = 0.0
            for c in range(clamp.shape[0]):
                i = clamp[c]
                sx += a[0, i]
                sy += a[1, i]
                sz += a[2, i]
            h = mass_point * dt
            proj[P_CLAMP_X] -= h * sx
            proj[P_CLAMP_Y] -= h * sy
            proj[P_CLAMP_Z] -= h * sz
    if closing:
        kick(field, dt)  # closing half kick: full-step velocities for the ledger
    return n_in
