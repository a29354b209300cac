"""Fixtures shared by the engine tests."""
import pytest


@pytest.fixture(scope="session")
def tiny_hemi_150():
    """One tiny-preset perforation, shared by the tests that only read its result."""
    from engine import preset, simulate

    return simulate(preset("tiny", nose="hemispherical", impact_velocity=150.0))
