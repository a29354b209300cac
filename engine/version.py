"""The one version source of the engine (pyproject reads it; results and caches carry it)."""
__version__ = "0.5.0"
