"""Fixtures shared by the engine, verification and CLI tests (tests/engine, tests/verification,
tests/cli). Helpers a test module imports by name live beside the tests that use them
(tests/verification/blocks.py): pytest puts a test module's folder on sys.path."""
import pytest


@pytest.fixture(scope="session")
def tiny_hemi_150():
    """One tiny-preset perforation, shared by the tests that only read its result."""
    from engine import preset, simulate

    return simulate(preset("tiny", nose="hemispherical", impact_velocity=150.0))
