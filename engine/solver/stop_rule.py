"""The stop rule: when the projectile's state settles the outcome of a run.

A run is over when its answer can no longer change:
- perforated: the projectile has touched the sheet, no axial contact impulse has acted on it for
  QUIET_WINDOW, its tip is past the back face, and nothing still attached to the clamp lies in
  the cylinder it sweeps ahead of its full-diameter section (a detached plug or fragment does
  not count). The sheet then cannot slow it any more: petals that grip the nose keep the run
  going, and a slender cone whose tip threads between lattice columns must still meet the
  sheet with its wider part.
- not perforated: once its axial velocity is <= 0 it can never perforate (contact only pushes it
  back), so the residual velocity 0 is final. It is `rebounded` once it moves back faster than
  REBOUND_FRACTION of the impact speed and the sheet has left it (no axial contact impulse for
  QUIET_WINDOW), so that the rebound speed it reports is the one it flies off with; `embedded`
  if it is not moving back that fast EMBED_WINDOW after it stopped. A rebound the sheet still
  pushes REBOUND_WINDOW after the stop is called rebounded then (the result says its speed was
  still changing).
- undecided: none of these before the cap (numerics.max_time).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

QUIET_WINDOW = 10e-6     # s without axial contact impulse before a perforation counts as settled
EMBED_WINDOW = 50e-6     # s after the projectile stopped without moving back before it counts as embedded
REBOUND_FRACTION = 0.01  # moving back faster than this fraction of the impact speed: rebounded
# s after the stop a rebound may stay in contact before it is called: the sheet springs back with the
# projectile for about half its first period (~160 us for the 40 mm clamped disc, docs/results.md)
REBOUND_WINDOW = 200e-6
# margin beyond the nose and the sheet the projectile travels before a perforation is decided, m
# (the petals or the plug it pushes), for the expected duration only
_TRAVEL_MARGIN = 2e-3

OUTCOMES = ("perforated", "embedded", "rebounded", "undecided")


@dataclass(frozen=True)
class Verdict:
    outcome: str            # one of OUTCOMES
    decided: bool
    time: float | None   # s, when it was decided (None: undecided)


def expected_duration(impact_velocity: float, nose_length: float, thickness: float, cap: float) -> float:
    """Simulated time a perforating run takes at about its impact speed, s (sizes history chunks
    and the first estimate of progress)."""
    t = (nose_length + thickness + _TRAVEL_MARGIN) / impact_velocity + QUIET_WINDOW
    return min(max(t, 20e-6), cap)


class Referee:
    """Applies the stop rule chunk by chunk. cleared(z) says whether nothing attached to the clamp
    lies within the projectile's radius below height z (m); it costs a connectivity search, so it
    is asked at most once per half quiet window while it keeps saying no."""

    def __init__(self, impact_velocity: float, nose_length: float, thickness: float, cap: float,
                 cleared: Callable[[float], bool]):
        self.v0, self.nose_length, self.thickness, self.cap = impact_velocity, nose_length, thickness, cap
        self.cleared = cleared
        self.stopped_at: float | None = None
        self.first_contact: float | None = None  # s, as of the last judge()
        self._next_clear_check = 0.0
        self.expected = expected_duration(impact_velocity, nose_length, thickness, cap)

    def judge(self, t: float, tip_z: float, speed: float, t_first: float, t_last: float) -> Verdict | None:
        """The verdict at time t (s), or None to go on. speed: along the flight direction, m/s;
        t_first, t_last: first and last time of an axial contact impulse, s (< 0: none yet)."""
        self.first_contact = t_first if t_first >= 0.0 else None
        if speed <= 0.0 and self.stopped_at is None:
            self.stopped_at = t
        if self.stopped_at is not None:
            if speed < -REBOUND_FRACTION * self.v0:
                if t - t_last >= QUIET_WINDOW or t - self.stopped_at >= REBOUND_WINDOW:
                    return Verdict("rebounded", True, t)
            elif t - self.stopped_at >= EMBED_WINDOW:
                return Verdict("embedded", True, t)
            return None
        touched = t_first >= 0.0
        if (touched and t - t_last >= QUIET_WINDOW and tip_z < 0.0 and t >= self._next_clear_check):
            if self.cleared(tip_z + self.nose_length):
                return Verdict("perforated", True, t)
            self._next_clear_check = t + 0.5 * QUIET_WINDOW
        return None

    def estimated_end(self, t: float, tip_z: float, speed: float) -> float:
        """Expected end of the run, s, refined with the current state (for progress and the
        snapshot spacing): the sooner of a perforation at the current speed and a stop at the mean
        deceleration since first contact, each with the window the stop rule then waits for."""
        if self.stopped_at is not None:
            return min(self.stopped_at + (REBOUND_WINDOW if speed < 0.0 else EMBED_WINDOW), self.cap)
        if speed <= 0.0:  # stopped since the last judge(): it hears of it at the end of this chunk
            return min(t + EMBED_WINDOW, self.cap)
        ahead = max(0.0, tip_z + self.nose_length + _TRAVEL_MARGIN)
        end = t + ahead / speed + QUIET_WINDOW
        t1 = self.first_contact
        if t1 is not None and t > t1 and speed < self.v0:
            decel = (self.v0 - speed) / (t - t1)  # m/s^2, mean since first contact
            end = min(end, t + speed / decel + EMBED_WINDOW)
        return min(end, self.cap)
