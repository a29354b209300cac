"""The presets (engine/presets.py): each builds a valid Scene whose lattice, horizon, registration
and model are what engine/presets.py, README.md ('Presets') and docs/convergence.md say."""
import math

import pytest

from engine import PRESET_NAMES, Scene, preset
from engine.discretization.lattice import plate_points
from engine.model import check_time_step, stable_dt_bound
from engine.presets import DELTA, HALF_REGISTRATION, REGISTRATION
from engine.scene import Material, Plate, estimated_points, mirror_allowed, resolve_symmetry

R2 = 2**0.5 / 4  # 0.354 dx: the shift along x of the standard and fine lattices

# name: (span m, dx m, layers, horizon m, registration (dx), symmetry auto runs)
# README 'Presets' and docs/convergence.md 'What the presets are now'
EXPECTED = {
    "tiny": (0.02, 0.5e-3, 2, 3.015 * 0.5e-3, (0.0, 0.0), "quarter"),
    "coarse": (0.04, 0.5e-3, 2, 2 * DELTA, (0.0, 0.0), "quarter"),
    "standard": (0.04, 0.25e-3, 4, DELTA, (R2, 0.0), "half"),
    "fine": (0.04, 0.2e-3, 5, DELTA, (R2, 0.5 - R2), "full"),
}


def test_the_preset_names():
    assert PRESET_NAMES == ("tiny", "coarse", "standard", "fine")
    assert set(EXPECTED) == set(PRESET_NAMES)


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_each_preset_is_a_valid_scene_that_reads_back(name):
    scene = preset(name)
    assert isinstance(scene, Scene) and scene.preset == name
    again = Scene.model_validate(scene.model_dump(mode="json"))  # the JSON a service or file holds
    assert again == scene and again.scene_hash() == scene.scene_hash()
    # overrides keep the preset's lattice and label
    hit = preset(name, nose="blunt", impact_velocity=120.0)
    assert hit.preset == name and hit.numerics == scene.numerics and hit.projectile.nose == "blunt"


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_lattice_horizon_and_registration(name):
    span, dx, layers, horizon, registration, symmetry = EXPECTED[name]
    s = preset(name)
    assert s.plate.span_diameter == span and s.plate.thickness == 1e-3 and s.plate.span_shape == "disc"
    assert s.effective_dx == pytest.approx(dx, rel=1e-12) and s.layers == layers
    assert s.horizon == pytest.approx(horizon, rel=1e-12)
    assert s.numerics.registration == pytest.approx(registration, abs=1e-15)
    assert s.numerics.family == "centre" and s.numerics.precision == "mixed"
    assert resolve_symmetry(s) == symmetry and mirror_allowed(s, symmetry)
    assert s.model_axis == pytest.approx((registration[0] * dx, registration[1] * dx), abs=1e-18)


def test_the_horizons_quoted_in_the_readme():
    # delta 0.754 mm on standard and fine, 1.5 mm on coarse, m = 3.015 / 3.77 on the 4 / 5 layer sheets
    assert preset("standard").horizon == pytest.approx(0.754e-3, abs=0.5e-6)
    assert preset("fine").horizon == preset("standard").horizon
    assert preset("coarse").horizon == pytest.approx(1.5e-3, abs=0.01e-3)
    assert preset("standard").horizon_factor_used == pytest.approx(3.015, rel=1e-12)
    assert preset("fine").horizon_factor_used == pytest.approx(3.77, abs=0.005)
    # tiny sets no horizon: 3.015 x its dx, which is coarse's horizon, not standard's
    assert preset("tiny").numerics.horizon is None and preset("tiny").horizon == pytest.approx(preset("coarse").horizon)


def test_presets_share_the_paper_plate_and_bonds():
    for name in PRESET_NAMES:
        s = preset(name)
        # s_y and s_u shared by every preset (README); the paper's material and projectile
        assert s.material == Material() and s.ultimate_stretch == 0.03 and s.material.yield_stretch == 0.006
        assert s.projectile.mass == 0.030 and s.projectile.diameter == 0.013
        if name != "tiny":
            assert s.plate == Plate()  # the paper's 40 mm clamped disc, 1 mm thick


def test_tiny_is_sized_for_tests():
    n = preset("tiny").numerics
    assert (n.max_time, n.snapshots, n.history_points) == (1e-3, 3, 150)
    # and it holds few points: seconds per run
    assert estimated_points(preset("tiny")) < 5000


def test_the_registration_is_the_incentre_of_the_cell_symmetry_triangle():
    """The lattice's mirror lines about the axis cut the cell into triangles (0,0)-(1/2,0)-(1/2,1/2)
    (in lattice spacings); REGISTRATION is equally far, the inradius, from all three sides."""
    x, y = REGISTRATION
    inradius = (0.5 + 0.5 - math.sqrt(0.5)) / 2  # (a + b - c) / 2 of the right triangle with legs 1/2
    for d in (y, 0.5 - x, (x - y) / math.sqrt(2)):  # to y = 0, to x = 1/2, to y = x
        assert d == pytest.approx(inradius, rel=1e-12)
    # the half registration keeps the mirror plane y = 0 only
    assert HALF_REGISTRATION == (x, 0.0)


@pytest.mark.parametrize("sym,mx,my,points", [("full", False, False, 86_640), ("half", False, True, 43_320),
                                              ("quarter", True, True, 21_660)])
def test_the_standard_lattice_point_counts(sym, mx, my, points):
    # engine/presets.py: 'half model: 43.3 k points'; docs/performance.md: 86,640 full, 21,660 quarter
    s = preset("standard")
    p = plate_points(s.plate.span_shape, s.plate.span_diameter, s.layers, s.effective_dx, s.family_reach,
                     mirror_x=mx, mirror_y=my)
    assert len(p.material) == points
    if sym == "full":  # the estimate the size guard uses: the disc's area in cells (1 % here)
        assert estimated_points(s) == pytest.approx(points, rel=0.01)


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_every_preset_has_a_usable_time_step_at_the_papers_speeds(name):
    # the stable bound from a small patch (no plate built) and the step check a run makes at set-up
    for v in (100.0, 180.0):
        s = preset(name, impact_velocity=v)
        bound = stable_dt_bound(s)
        dt = check_time_step(s, bound)
        assert dt == pytest.approx(0.8 * bound, rel=1e-15) and v * dt <= 0.25 * s.effective_dx
