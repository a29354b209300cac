"""Errors the engine raises; each message says what to change."""


class SceneError(ValueError):
    """The scene cannot be run as given (checked before any step)."""


class SimulationError(RuntimeError):
    """A guard stopped the run: the message names the step, the time and what to change."""


# how the drift guard's message starts (solver.stepper): a sweep tells that stop from the numerical ones,
# since it depends on the outcome (a run that keeps flying drifts furthest)
DRIFTED = "the oblique projectile drifted"


class Cancelled(RuntimeError):
    """should_stop() asked the run to stop."""
