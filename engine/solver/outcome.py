"""Old name of engine.solver.stop_rule (the stop rule), kept for the service until it imports the new
name; nothing in the engine imports it."""
from .stop_rule import expected_duration as expected_duration  # noqa: F401  (service.estimate)
