"""The `failure` block (engine/failure.py) of tiny-preset runs: a blunt perforation ejects a plug of
about the nose's disc, a rebound has no plug and mode `none`, petals are counted with the model's
mirrors said, the invariants hold, an ensemble folds its members' blocks."""
import json
import math

import numpy as np
import pytest

from engine import preset, simulate
from engine.discretization.lattice import FREE
from engine.failure import MODES, aggregate_failure
from engine.model import build_model

# A tiny plate's 20 mm span leaves 3.5 mm between the 13 mm nose's edge and the clamp: the blunt nose
# shears the whole span off there. At 30 mm the plug is the nose's disc, as on the paper's plate.
WIDE = {"span_diameter": 0.03}
REGISTERED = {"registration": [0.3535533905932738, 0.1464466094067262]}  # full plate, no mirror


@pytest.fixture(scope="module")
def blunt():
    return simulate(preset("tiny", nose="blunt", impact_velocity=150.0, plate=WIDE))


@pytest.fixture(scope="module")
def rebound():
    # tiny hemispherical 30 m/s rebounds on every registration tried (docs/results.md)
    return simulate(preset("tiny", nose="hemispherical", impact_velocity=30.0))


def plate_mass(result) -> float:
    """The free sheet's mass on the lattice that ran, whole plate, kg."""
    m = build_model(result.scene)
    n = np.count_nonzero(m.points.kind == FREE)
    return n * m.points.volume * result.scene.material.density / m.share


def check_invariants(result) -> dict:
    f = result.summary()["failure"]
    json.dumps(f, allow_nan=False)  # strict JSON like the rest of the summary
    span = result.scene.plate.span_diameter
    assert f["mode"] in MODES
    assert 0.0 <= f["plug_mass"] <= plate_mass(result)
    assert 0.0 <= f["hole_diameter"] <= span
    # the plug's equal-area diameter counts lattice columns: a lattice disc holds up to a ring of
    # columns more than the continuum disc of the same diameter (one spacing on the diameter)
    assert 0.0 <= f["plug_diameter"] <= span + result.scene.effective_dx
    assert f["petals"] >= 0 and f["bulge_depth"] >= 0.0
    assert f["units"]["plug_mass"] == "kg" and f["units"]["hole_diameter"] == "m"
    return f


def test_blunt_perforation_ejects_a_plug_of_the_nose_disc(blunt):
    assert blunt.outcome == "perforated"
    f = check_invariants(blunt)
    assert f["mode"] in ("plug", "plug+petals")
    d = blunt.scene.projectile.diameter
    # the shear band lies within a horizon of the nose's edge: the plug's diameter is D within one
    # horizon (tiny: 1.5 mm on 13 mm; measured 12.4 mm)
    assert abs(f["plug_diameter"] - d) <= blunt.scene.horizon
    # its mass is the sheet of that disc (each lattice column of the plug holds every layer, to a
    # few columns cut through by the shear band: 10 %)
    disc = math.pi * f["plug_diameter"] ** 2 / 4 * blunt.scene.plate.thickness * blunt.scene.material.density
    assert f["plug_mass"] == pytest.approx(disc, rel=0.10)
    # the plug is the largest piece that left (engine.result's own count of it)
    assert f["plug_mass"] == pytest.approx(blunt.largest_piece_mass, rel=1e-12)
    # the hole is the plug's: the nose went through it
    assert abs(f["hole_diameter"] - d) <= 2 * blunt.scene.horizon


def test_a_rebound_has_no_plug_and_mode_none(rebound):
    assert rebound.outcome == "rebounded"
    f = check_invariants(rebound)
    assert f["mode"] == "none" and f["plug_mass"] == 0.0 and f["plug_diameter"] == 0.0
    # whatever cracked under the nose, the opening is smaller than the projectile
    assert f["hole_diameter"] < rebound.scene.projectile.diameter


def test_mirrored_model_says_its_petals_are_mirrored(tiny_hemi_150):
    f = check_invariants(tiny_hemi_150)
    assert tiny_hemi_150.symmetry == "quarter"
    assert f["petals_mirrored"] is True and "quarter model, mirrored" in f["petals_counted_on"]
    assert f["mode"] in ("petals", "plug+petals") and f["petals"] >= 2
    # the projectile went through: the opening is at least half its diameter (petals spring back)
    assert 0.5 * tiny_hemi_150.scene.projectile.diameter <= f["hole_diameter"]


def test_full_plate_counts_petals_without_mirrors():
    r = simulate(preset("tiny", nose="conical", impact_velocity=150.0, numerics=REGISTERED))
    assert r.symmetry == "full" and r.outcome == "perforated"
    f = check_invariants(r)
    assert f["petals_mirrored"] is False and f["petals_counted_on"] == "full model"
    assert f["mode"] == "petals" and f["petals"] >= 2 and f["plug_mass"] == 0.0


def test_an_ensemble_folds_its_members_blocks(blunt, rebound):
    members = [blunt.summary(), blunt.summary(), rebound.summary()]
    f = aggregate_failure(members)
    assert f["mode"] == blunt.summary()["failure"]["mode"] and f["modes"].count("none") == 1
    assert f["plug_mass"] == pytest.approx(2 / 3 * blunt.summary()["failure"]["plug_mass"], rel=1e-12)
    assert f["averaged_over"] == 3 and len(f["members"]) == 3
    # members stored without a block (before it existed) are not guessed at
    old = [{k: v for k, v in s.items() if k != "failure"} for s in members]
    assert aggregate_failure(old)["mode"] is None
