"""The benchmark references: beam formulas, the FEM peer, exact solids, extrapolation.

Expected values come from arithmetic on the textbook formulas (stated next to
each), from an independent 1-D Timoshenko finite-element model, from numerical
integration over the profiles of solids of revolution (scipy), and from the
converged 3-D deflection of docs/design.md section 13.
"""
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from smem_core.bench import references
from smem_core.bench.fem_peer import richardson, solve_cantilever
from smem_core.bench.references import Cantilever


BEAM = Cantilever()  # L = 1, 0.1 x 0.1, E = 1e8, nu = 0.3, rho = 1000, g = 9.8


# ---------------------------------------------------------------------- beam formulas
def test_euler_bernoulli_numbers_of_the_design_beam():
    # q = rho g A = 1000 * 9.8 * 0.01 = 98 N/m; I = 0.1^4 / 12; w = q L^4 / (8 E I) = 98 / 6666.67 = 14.700 mm
    assert BEAM.euler_bernoulli_tip_deflection() == pytest.approx(0.014700, abs=5e-7)
    # f1 = 1.87510407^2 / (2 pi) * sqrt(E I / (rho A)) = 0.5595927 * 9.1287093 = 5.10835 Hz (Euler-Bernoulli)
    assert BEAM.euler_bernoulli_frequency() == pytest.approx(5.10835, abs=5e-6)


def test_timoshenko_static_adds_the_shear_deflection():
    # kappa = 10 (1 + nu) / (12 + 11 nu) = 13 / 15.3; G = E / 2.6; q L^2 / (2 kappa G A) = 0.150 mm: 14.850 mm
    assert BEAM.shear_coefficient == pytest.approx(13.0 / 15.3)
    assert BEAM.timoshenko_tip_deflection() == pytest.approx(0.014850, abs=5e-7)


def _timoshenko_fe(beam: Cantilever, n: int = 200) -> tuple[float, float]:
    """Tip deflection and first frequency of a 1-D Timoshenko beam of n linear elements
    (reduced one-point shear integration, consistent translational and rotary mass)."""
    E, G, k = beam.youngs_modulus, beam.shear_modulus, beam.shear_coefficient
    A, I, rho, L = beam.area, beam.second_moment, beam.density, beam.length
    h = L / n
    N = 2 * (n + 1)
    K = np.zeros((N, N))
    M = np.zeros((N, N))
    f = np.zeros(N)
    bend = np.array([0.0, -1.0 / h, 0.0, 1.0 / h])
    shear = np.array([-1.0 / h, -0.5, 1.0 / h, -0.5])
    m2 = np.array([[2.0, 1.0], [1.0, 2.0]]) * h / 6.0
    for e in range(n):
        idx = np.arange(2 * e, 2 * e + 4)  # w_e, phi_e, w_e+1, phi_e+1
        K[np.ix_(idx, idx)] += E * I * h * np.outer(bend, bend) + k * G * A * h * np.outer(shear, shear)
        M[np.ix_(idx[[0, 2]], idx[[0, 2]])] += rho * A * m2
        M[np.ix_(idx[[1, 3]], idx[[1, 3]])] += rho * I * m2
        f[idx[[0, 2]]] += beam.line_load * h / 2.0
    free = np.arange(2, N)
    u = np.linalg.solve(K[np.ix_(free, free)], f[free])
    lam = scipy.linalg.eigh(K[np.ix_(free, free)], M[np.ix_(free, free)], eigvals_only=True, subset_by_index=[0, 0])
    return float(u[-2]), float(np.sqrt(lam[0]) / (2.0 * np.pi))


def test_timoshenko_frequency_matches_an_independent_beam_model():
    tip, freq = _timoshenko_fe(BEAM)
    assert tip == pytest.approx(BEAM.timoshenko_tip_deflection(), rel=1e-6)
    assert BEAM.timoshenko_frequency() == pytest.approx(freq, rel=1e-4)
    # shear and rotary inertia lower the frequency of this stocky (L / h = 10) beam below Euler-Bernoulli
    assert BEAM.timoshenko_frequency() < BEAM.euler_bernoulli_frequency()


def test_timoshenko_frequency_tends_to_euler_bernoulli_for_a_slender_beam():
    slender = Cantilever(width=0.002, height=0.002)  # L / h = 500
    assert slender.timoshenko_frequency() == pytest.approx(slender.euler_bernoulli_frequency(), rel=1e-5)


def test_torsion_constant_of_a_square_section():
    # Saint-Venant: J = 0.1406 a^4 for a square (Timoshenko & Goodier, beta = 0.1406)
    assert BEAM.torsion_constant() == pytest.approx(0.1406 * 0.1 ** 4, rel=1e-3)


def test_cantilever_from_a_scene():
    scene = {"geometry": {"type": "slab_beam", "length": 2.0, "width": 0.2, "height": 0.1, "slabs": 4},
             "materials": [{"type": "linear", "youngs_modulus": 1e7, "poisson_ratio": 0.25, "density": 500.0}],
             "loads": [{"type": "gravity", "acceleration": [0.0, -3.0, -4.0]}]}
    b = Cantilever.from_scene(scene)
    assert (b.length, b.width, b.height, b.youngs_modulus, b.poisson_ratio, b.density) == (2.0, 0.2, 0.1, 1e7, 0.25,
                                                                                            500.0)
    assert b.gravity == pytest.approx(5.0)
    assert not b.is_design_beam()
    assert Cantilever.from_scene({"geometry": {"type": "slab_beam"}}).is_design_beam()


# ---------------------------------------------------------------------- the FEM peer
@pytest.fixture(scope="module")
def p2_modest():
    return solve_cantilever(BEAM, "P2", (20, 2, 2))


def test_p2_on_a_modest_mesh_is_close_to_the_converged_deflection(p2_modest):
    # docs/design.md section 13: 14.722 mm converged (P2 refined to 140k unknowns and extrapolated)
    assert p2_modest.tetrahedra == 6 * 20 * 2 * 2
    assert p2_modest.tip_deflection == pytest.approx(references.DESIGN_TIP_DEFLECTION, rel=0.015)
    # and it is below it: a conforming displacement method is too stiff
    assert p2_modest.tip_deflection < references.DESIGN_TIP_DEFLECTION
    assert p2_modest.tip_deflection_mean == pytest.approx(p2_modest.tip_deflection, rel=1e-3)
    assert p2_modest.first_frequency == pytest.approx(references.DESIGN_FIRST_FREQUENCY, rel=0.005)


def test_p1_is_stiffer_than_p2(p2_modest):
    p1 = solve_cantilever(BEAM, "P1", (20, 3, 3))
    assert p1.tetrahedra == 1080
    assert p1.tip_deflection < p2_modest.tip_deflection
    assert p1.first_frequency > p2_modest.first_frequency
    # docs/design.md section 13: linear tetrahedra lock, 62 % of the deflection at 1,080 tetrahedra
    assert p1.tip_deflection / references.DESIGN_TIP_DEFLECTION == pytest.approx(0.62, abs=0.01)


def test_peer_scales_with_the_load():
    # linear elasticity: half the density halves the deflection, leaves the frequency (E / rho scales it)
    a = solve_cantilever(BEAM, "P2", (10, 1, 1))
    b = solve_cantilever(Cantilever(density=500.0), "P2", (10, 1, 1))
    assert b.tip_deflection == pytest.approx(0.5 * a.tip_deflection, rel=1e-9)
    assert b.first_frequency == pytest.approx(math.sqrt(2.0) * a.first_frequency, rel=1e-8)


def test_richardson_recovers_a_known_limit():
    # v(h) = 3 + 2 h^1.5 exactly: the limit 3 and the order 1.5
    h = [0.4, 0.2, 0.1]
    ext = richardson([3 + 2 * x ** 1.5 for x in h], h)
    assert ext["value"] == pytest.approx(3.0, abs=1e-9)
    assert ext["order"] == pytest.approx(1.5, abs=1e-6)
    assert richardson([1.0, 2.0], [0.2, 0.1])["value"] is None  # too few answers
    assert richardson([1.0, 2.0, 4.0], [0.4, 0.2, 0.1])["value"] is None  # diverging


# ---------------------------------------------------------------------- exact solids
def _revolution(profile_r, z0, z1):
    """Volume, I_zz and I_xx (about the centroid at the origin) of the solid of revolution
    {(r, z): r <= profile_r(z)} about z, by numerical integration (scipy.integrate.quad)."""
    V = scipy.integrate.quad(lambda z: math.pi * profile_r(z) ** 2, z0, z1)[0]
    Izz = scipy.integrate.quad(lambda z: math.pi * profile_r(z) ** 4 / 2.0, z0, z1)[0]
    Ixx = scipy.integrate.quad(lambda z: math.pi * profile_r(z) ** 4 / 4.0 + z * z * math.pi * profile_r(z) ** 2,
                               z0, z1)[0]
    return V, Izz, Ixx


def test_sphere_and_cylinder_match_numerical_integration():
    s = references.sphere(1.3)
    V, Izz, Ixx = _revolution(lambda z: math.sqrt(max(1.3 ** 2 - z * z, 0.0)), -1.3, 1.3)
    assert s.volume == pytest.approx(V, rel=1e-9)
    assert np.diag(s.inertia) == pytest.approx([Ixx, Ixx, Izz], rel=1e-7)
    c = references.cylinder(0.5, 2.0)
    V, Izz, Ixx = _revolution(lambda z: 0.5, -1.0, 1.0)
    assert c.volume == pytest.approx(V, rel=1e-12)
    assert np.diag(c.inertia) == pytest.approx([Ixx, Ixx, Izz], rel=1e-12)


def test_truncated_sphere_matches_numerical_integration():
    R, h = 0.05, 0.03
    s = references.truncated_sphere(R, h)
    V, Izz, Ixx = _revolution(lambda z: math.sqrt(R * R - z * z), -h, h)
    assert s.volume == pytest.approx(V, rel=1e-9)
    assert np.diag(s.inertia) == pytest.approx([Ixx, Ixx, Izz], rel=1e-7)
    assert s.centroid == pytest.approx([0.0, 0.0, 0.0])


def test_torus_matches_numerical_integration():
    R, a = 1.0, 0.3
    t = references.torus(R, a)
    # over the tube disk in the (r, z) half-plane, dV = 2 pi r dr dz
    inside = dict(gfun=lambda r: -math.sqrt(max(a * a - (r - R) ** 2, 0.0)),
                  hfun=lambda r: math.sqrt(max(a * a - (r - R) ** 2, 0.0)))
    V = scipy.integrate.dblquad(lambda z, r: 2 * math.pi * r, R - a, R + a, **inside)[0]
    Izz = scipy.integrate.dblquad(lambda z, r: 2 * math.pi * r ** 3, R - a, R + a, **inside)[0]
    Ixx = scipy.integrate.dblquad(lambda z, r: 2 * math.pi * r * (r * r / 2 + z * z), R - a, R + a, **inside)[0]
    assert t.volume == pytest.approx(V, rel=1e-7)
    assert np.diag(t.inertia) == pytest.approx([Ixx, Ixx, Izz], rel=1e-6)


def test_box_and_slab_beam():
    b = references.box([0, 0, 0], [1.0, 0.5, 0.25])
    assert b.volume == pytest.approx(0.125)
    assert b.centroid == pytest.approx([0.5, 0.25, 0.125])
    # I_xx = V (b^2 + c^2) / 12 with (a, b, c) = (1, 0.5, 0.25)
    assert b.inertia[0, 0] == pytest.approx(0.125 * (0.25 + 0.0625) / 12)
    s = references.exact_solid({"type": "slab_beam", "length": 1.0, "width": 0.1, "height": 0.2, "slabs": 3})
    assert s.volume == pytest.approx(0.02)
    assert s.centroid == pytest.approx([0.5, 0.0, 0.0])
    with pytest.raises(ValueError, match="no exact solid"):
        references.exact_solid({"type": "iges", "path": "x.igs"})


def test_exact_solid_errors():
    s = references.sphere(1.0)
    e = s.errors(1.01 * s.volume, s.centroid + [0.0, 0.0, 0.02], 0.98 * s.inertia)
    assert e["volume"] == pytest.approx(0.01)
    assert e["centroid"] == pytest.approx(0.02 / s.volume ** (1 / 3))
    assert e["inertia"] == pytest.approx(0.02)


def test_twist_energy_is_bounded_below_by_saint_venant():
    from smem_core.bench.fem_peer import solve_twist

    sv = BEAM.torsion_energy(0.01)
    coarse = solve_twist(BEAM, "P2", (10, 1, 1), 0.01).twist_energy
    fine = solve_twist(BEAM, "P2", (20, 2, 2), 0.01).twist_energy
    # a conforming displacement solution with prescribed end motion over-estimates the energy, and holding
    # the end sections rigid (no warping) only adds constraints to Saint-Venant's problem: both bound it above
    assert coarse > fine > sv
    assert fine == pytest.approx(sv, rel=0.05)
    # linear elasticity: the energy is quadratic in the angle
    assert solve_twist(BEAM, "P2", (10, 1, 1), 0.02).twist_energy == pytest.approx(4.0 * coarse, rel=1e-9)


def test_the_curved_p2_peer_meshes_the_cylinder_and_agrees_with_beam_theory():
    # an independent check of the curved-model reference: the curved mesh's volume is pi r^2 L (mathematics),
    # and a slender clamped cylinder under gravity deflects like Euler-Bernoulli's q L^4 / (8 E I) within the
    # shear and clamp effects (Timoshenko: +0.7 %)
    import math

    from smem_core.bench.fem_solids import solve_cylinder

    r, L, E, rho, g = 0.05, 1.0, 1e8, 1000.0, 9.8
    res = solve_cylinder(r, L, E, 0.3, rho, g, 0.05, modal=True)
    assert res.volume == pytest.approx(math.pi * r * r * L, rel=2e-3)
    eb = rho * g * math.pi * r * r * L ** 4 / (8 * E * math.pi * r ** 4 / 4)
    assert res.end_deflection == pytest.approx(eb, rel=0.02)
    f_eb = 1.875104 ** 2 / (2 * math.pi) * math.sqrt(E * math.pi * r ** 4 / 4 / (rho * math.pi * r * r * L ** 4))
    assert res.first_frequency == pytest.approx(f_eb, rel=0.02)
    # the second is the other bending plane of the round section (equal but for the mesh's asymmetry), the third
    # the second bending mode: Euler-Bernoulli's ratio (4.694091 / 1.875104)^2 = 6.267, lowered by shear and
    # rotary inertia (Timoshenko, r / L = 0.05: about 1 %); torsion (49 Hz) and extension (79 Hz) lie above
    assert res.second_frequency == pytest.approx(res.first_frequency, rel=2e-3)
    assert res.third_frequency == pytest.approx(f_eb * (4.694091 / 1.875104) ** 2, rel=0.03)
    assert res.first_frequency <= res.second_frequency <= res.third_frequency


def test_the_curved_p2_peer_meshes_a_hollow_tube():
    # the tube's volume is pi (b^2 - a^2) L; its Euler-Bernoulli deflection q L^4 / (8 E I), I = pi (b^4 - a^4) / 4
    import math

    from smem_core.bench.fem_solids import solve_cylinder

    a, b, L, E, rho, g = 0.03, 0.05, 1.0, 1e8, 1000.0, 9.8
    res = solve_cylinder(b, L, E, 0.3, rho, g, 0.03, modal=False, inner=a)
    area = math.pi * (b * b - a * a)
    assert res.volume == pytest.approx(area * L, rel=2e-3)
    eb = rho * g * area * L ** 4 / (8 * E * math.pi * (b ** 4 - a ** 4) / 4)
    assert res.end_deflection == pytest.approx(eb, rel=0.03)


def test_the_curved_p2_peer_squeezes_a_truncated_sphere_within_the_ritz_bound():
    # the mesh's volume is the truncated sphere's (mathematics); with nu = 0 the affine field
    # u = d (z + h) / (2 h) meets both bonded plates and lies in the P2 space, so by minimum potential energy the
    # P2 force is at most its force E |d| V / (4 h^2) (Rayleigh-Ritz; here 1152 N); the problem is linear, so
    # twice the displacement gives twice the force and pulling gives the pressing force
    from smem_core.bench.fem_solids import solve_squeezed_sphere

    R, h, E = 0.05, 0.03, 1e8
    V = references.truncated_sphere(R, h).volume
    press = solve_squeezed_sphere(R, h, [0.0, 0.0, -1e-4], E, 0.0, 1000.0, 0.02, modal=False)
    assert press.volume == pytest.approx(V, rel=2e-3)
    ritz = E * 1e-4 * press.volume / (4 * h * h)
    assert 0.5 * ritz < press.reaction_force < ritz
    double = solve_squeezed_sphere(R, h, [0.0, 0.0, -2e-4], E, 0.0, 1000.0, 0.02, modal=False)
    assert double.reaction_force == pytest.approx(2.0 * press.reaction_force, rel=1e-9)
    pull = solve_squeezed_sphere(R, h, [0.0, 0.0, 1e-4], E, 0.0, 1000.0, 0.02, modal=False)
    assert pull.reaction_force == pytest.approx(press.reaction_force, rel=1e-9)


def test_the_p2_peer_s_second_and_third_frequencies_of_the_square_beam(p2_modest):
    # a square section bends alike in both planes (the structured split into tetrahedra breaks the symmetry
    # slightly: 4e-4 measured); the third is the second bending mode, below Euler-Bernoulli's
    # (4.694091 / 1.875104)^2 f_EB because shear and rotary inertia soften it (Timoshenko, h / L = 0.1: a few
    # per cent; measured -4.3 %); torsion (about 45 Hz) lies above
    f1, f2, f3 = p2_modest.first_frequency, p2_modest.second_frequency, p2_modest.third_frequency
    assert f1 <= f2 <= f3
    assert f2 == pytest.approx(f1, rel=1e-3)
    second_bending = BEAM.euler_bernoulli_frequency() * (4.694091 / 1.875104) ** 2
    assert 0.93 * second_bending < f3 < second_bending
