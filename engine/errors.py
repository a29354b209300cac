"""Errors the engine raises; each message says what to change."""


class SceneError(ValueError):
    """The scene cannot be run as given (checked before any step)."""


class SimulationError(RuntimeError):
    """A guard stopped the run: the message names the step, the time and what to change."""


class Cancelled(RuntimeError):
    """should_stop() asked the run to stop."""
