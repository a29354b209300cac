"""Wave speed: a long longitudinal pulse in a slender bar travels at the bar speed sqrt(E/rho)."""
import numpy as np
import pytest
from blocks import STEEL, lattice_index, make_block


def test_longitudinal_pulse_speed():
    nx, ny, dx = 200, 10, 1e-3
    b = make_block(nx, ny, ny, dx=dx)
    mat = b.points.material
    x = b.points.x[0]
    x0, sigma = 0.5 * nx * dx, 8 * dx
    b.u[0, mat] = 1e-7 * np.exp(-(x[mat] - x0) ** 2 / (2 * sigma**2))  # splits into two pulses at +-c
    ix = lattice_index(b)[0, mat]
    xs = (np.arange(nx) + 0.5) * dx

    def right_peak():
        ux = np.bincount(ix, weights=b.u[0, mat], minlength=nx) / (ny * ny)
        k = int(np.argmax(np.where(xs > x0 + 2 * dx, ux, -np.inf)))
        y0, y1, y2 = ux[k - 1], ux[k], ux[k + 1]
        return xs[k] + 0.5 * dx * (y0 - y2) / (y0 - 2 * y1 + y2)  # parabolic sub-cell peak

    b.step(20)
    p1 = right_peak()
    b.step(80)
    p2 = right_peak()
    c = (p2 - p1) / (80 * b.dt)
    c_bar = np.sqrt(STEEL.youngs_modulus / STEEL.density)
    c_strain = np.sqrt(1.2 * STEEL.youngs_modulus / STEEL.density)
    # PD dispersion at wavelength ~50 dx and the bar's lateral inertia both slow it slightly
    # (measured 0.975 c_bar); 5 % bound, and it must be the bar speed, not the uniaxial-strain one
    assert c == pytest.approx(c_bar, rel=0.05)
    assert abs(c - c_bar) < abs(c - c_strain)
