"""Mass, error term, energies, loads and constraints of the mechanical system (docs/design.md section 10).

Every check compares with mathematics: the quadratic forms against their
definitions through the kinematic model's own operators, conservation of
total mass and force, exactness of the error term on affine motions, finite
differences of the energies, and unit covariance.
"""
import numpy as np
import pytest
import scipy.sparse as sp

from smem_core.dynamics import Discretisation, MechanicalSystem
from smem_core.energies import ElasticEnergy, SumEnergy
from smem_core.errors import SmemError
from smem_core.linalg import blas_threads
from smem_core.pipeline import build
from smem_core.plugin_host import get_registry
from smem_core.testing import SMALL_MODELS, check_energy, make_stage, small_discretisation, small_system

MATERIALS = ["linear", "corotated", "stvk", "neohookean", "stable_neohookean"]


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with blas_threads(1):
        yield


@pytest.fixture(scope="module")
def km():
    return build({**SMALL_MODELS["box"], "kinematics": {"order": 2, "formulation": "paper"}})


def _system(disc, material=None, loads=(), conditions=(), **kw):
    mat = make_stage("material", material or {"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3})
    return MechanicalSystem.build(disc, [mat], [make_stage("load", x) for x in loads],
                                  [make_stage("boundary_condition", x) for x in conditions], **kw)


def _affine(q0, rng):
    A = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
    return q0 @ A.T + rng.standard_normal(3)


def test_discretisation_operators_match_the_kinematic_model(km):
    # Gq and Dq are the scalar forms of position_operator / gradient_operator (Kronecker structure)
    disc = Discretisation.from_kinematic_model(km)
    assert abs(disc.position_operator() - km.position_operator()).max() < 1e-14
    assert abs(disc.gradient_operator() - km.gradient_operator()).max() < 1e-12
    rng = np.random.default_rng(0)
    q = km.q0 + 0.01 * rng.standard_normal(km.q0.shape)
    np.testing.assert_allclose(disc.deformation_gradients(q), km.deformation_gradient(q), atol=1e-12)
    S, _ = km.operators_at(km.sample_points(), with_gradient=False)
    np.testing.assert_allclose((disc.Sq @ q), S @ (km.Pi @ q), atol=1e-12)


def test_discretisation_round_trips_through_a_file(km, tmp_path):
    disc = Discretisation.from_kinematic_model(km)
    path = tmp_path / "d.npz"
    disc.save(path)
    back = Discretisation.load(path)
    for name in ("Gamma", "G", "Pi", "Sq", "J", "crossings", "winding"):
        assert (getattr(back, name) != getattr(disc, name)).nnz == 0, name
    for name in ("q0", "points", "volumes", "sample_points", "sample_areas", "sample_parts", "dominant_part"):
        np.testing.assert_array_equal(getattr(back, name), getattr(disc, name))
    assert back.part_names == disc.part_names and back.length == disc.length


def test_mass_matrix_is_the_quadrature_of_rho_x_dot_squared(km):
    # M_rho = P^T diag(rho v (x) 1_3) P with P = position_operator (docs/design.md section 10.1), plus 2 E_mu
    disc = Discretisation.from_kinematic_model(km)
    system = _system(disc, {"type": "linear", "youngs_modulus": 1e6, "density": 1234.0})
    P = km.position_operator()
    W = sp.diags(np.repeat(1234.0 * km.quadrature_volumes, 3))
    M_expected = (P.T @ W @ P).toarray() + np.kron(2.0 * system.E_mu.toarray(), np.eye(3))
    M = system.mass_matrix().toarray()
    np.testing.assert_allclose(M, M_expected, atol=1e-12 * np.abs(M).max())
    # total mass: a translation u has kinetic energy 1/2 m |u|^2 (Gamma Pi reproduces translations, E_mu kills them)
    u = np.array([0.3, -1.0, 2.0])
    v = np.broadcast_to(u, disc.q0.shape).reshape(-1)
    m = 1234.0 * km.quadrature_volumes.sum()
    assert system.kinetic_energy(v) == pytest.approx(0.5 * m * u @ u, rel=1e-12)
    np.testing.assert_allclose(system.momentum(v), m * u, rtol=1e-12)
    # positive definite (the error term's mass holds the modes the fits do not see)
    assert np.linalg.eigvalsh(system.mass_scalar.toarray()).min() > 0


def test_error_term_vanishes_on_affine_motions_and_only_there():
    system = small_system()
    rng = np.random.default_rng(1)
    d = system.disc
    area = d.sample_areas.sum()
    for _ in range(3):
        Q = _affine(system.q0, rng)
        scale = np.abs(Q).max()
        # the fit reproduces the affine motion at every sample, to round-off
        assert np.abs(d.Sq @ Q - d.J @ Q).max() <= 1e-12 * scale
        # (the assembled form q^T H q cancels to round-off of gamma a |q|^2)
        assert system.coupling.value(Q.reshape(-1)) <= 1e-14 * system.gamma.max() * area * scale ** 2
    q = (system.q0 + 0.01 * system.length * rng.standard_normal(system.q0.shape)).reshape(-1)
    assert system.coupling.value(q) > 1e-8 * system.gamma.max() * area * (0.01 * system.length) ** 2
    # the quadratic form is its definition: sum_s gamma_s a_s |Gamma_s Pi q - J_s q|^2
    Q = q.reshape(-1, 3)
    r = d.Sq @ Q - d.J @ Q
    expected = float(np.sum(system.gamma[d.sample_parts] * d.sample_areas * np.sum(r * r, axis=1)))
    assert system.coupling.value(q) == pytest.approx(expected, rel=1e-12)


def test_coupling_coefficients_are_unit_consistent():
    # gamma = kappa E / l, mu_E = kappa_m rho l (docs/design.md section 10.2)
    disc = small_discretisation()
    s = _system(disc, {"type": "linear", "youngs_modulus": 2e6, "density": 500.0}, kappa=0.7, kappa_mass=0.2)
    np.testing.assert_allclose(s.gamma, 0.7 * 2e6 / s.length, rtol=1e-14)
    np.testing.assert_allclose(s.mu, 0.2 * 500.0 * s.length, rtol=1e-14)
    assert s.length == pytest.approx(float(np.linalg.norm(disc.q0.max(0) - disc.q0.min(0))), rel=1e-12)
    s2 = _system(disc, {"type": "linear", "youngs_modulus": 2e6}, length=0.5)
    np.testing.assert_allclose(s2.gamma, 2e6 / 0.5, rtol=1e-14)


@pytest.mark.parametrize("material", MATERIALS)
def test_force_is_minus_gradient_and_stiffness_is_hessian(material):
    # finite differences of value/gradient (smem_core.testing.check_energy), error term included
    s = small_system({"type": material, "youngs_modulus": 1e5, "poisson_ratio": 0.3})
    rng = np.random.default_rng(2)
    q = (s.q0 + 0.01 * s.length * rng.standard_normal(s.q0.shape)).reshape(-1)
    check_energy(SumEnergy([s.elastic, s.coupling]), q)
    # the fast terms equal the expanded-operator ElasticEnergy
    ee = ElasticEnergy(s.disc.gradient_operator(), s.disc.volumes, s.assignments)
    assert s.elastic.value(q) == pytest.approx(ee.value(q), rel=1e-12)
    np.testing.assert_allclose(s.elastic.gradient(q), ee.gradient(q), atol=1e-12 * np.abs(ee.gradient(q)).max())
    H = ee.hessian(q).toarray()
    np.testing.assert_allclose(s.elastic.hessian(q).toarray(), H, atol=1e-12 * np.abs(H).max())
    # force = -(dV/dq): the system's potential gradient, minus the external force
    f_ext = s.external_force()
    np.testing.assert_allclose(s.potential_gradient(q) + f_ext, s.elastic.gradient(q) + s.coupling.gradient(q))


def test_reduced_matrices_match_the_full_hessian():
    pin = {"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}
    s = small_system(conditions=[pin])
    rng = np.random.default_rng(3)
    q = (s.q0 + 0.005 * s.length * rng.standard_normal(s.q0.shape)).reshape(-1)
    fd = s.free_dofs
    H = (s.elastic.sparse_hessian(q) + s.coupling.hessian(q)).toarray()[np.ix_(fd, fd)]
    K = s.stiffness_free(q)
    np.testing.assert_allclose(K, H, atol=1e-12 * np.abs(H).max())
    M = s.mass_matrix().toarray()[np.ix_(fd, fd)]
    A = s.matrix_free(q, 2.0, 1e-3)
    np.testing.assert_allclose(A, 2.0 * M + 1e-3 * H, atol=1e-12 * np.abs(A).max())
    x = rng.standard_normal(q.size)
    full = 2.0 * s.mass_matrix() @ x + 1e-3 * (s.elastic.sparse_hessian(q) + s.coupling.hessian(q)) @ x
    np.testing.assert_allclose(s.apply_full(q, x, 2.0, 1e-3), full, atol=1e-12 * np.abs(full).max())


@pytest.mark.parametrize("block_limit", [10 ** 6, 0])
def test_sparse_reduced_stiffness_equals_the_dense_one(monkeypatch, block_limit):
    # the sparse path (systems above DENSE_LIMIT) assembles the same matrix: through the stencil
    # assembler's pair blocks, or (block_limit 0) the general block-sparse product
    import smem_core.dynamics.assembly as assembly
    import smem_core.dynamics.system as system_module

    pin = {"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}
    material = {"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3}
    s = small_system(material, conditions=[pin])
    q = (s.q0 + 0.005 * s.length * np.random.default_rng(4).standard_normal(s.q0.shape)).reshape(-1)
    K = s.stiffness_free(q)
    assert isinstance(K, np.ndarray)
    monkeypatch.setattr(system_module, "DENSE_LIMIT", 0)
    monkeypatch.setattr(assembly, "SPARSE_DENSE_BLOCK_LIMIT", block_limit)
    s2 = small_system(material, conditions=[pin])
    Ks = s2.stiffness_free(q)
    assert sp.issparse(Ks)
    np.testing.assert_allclose(Ks.toarray(), K, atol=1e-12 * np.abs(K).max())


def test_gravity_is_the_weight_and_tractions_and_point_forces_sum_to_their_totals():
    disc = small_discretisation()
    g = np.array([0.5, -9.8, 1.0])
    s = _system(disc, {"type": "linear", "youngs_modulus": 1e6, "density": 800.0},
                loads=[{"type": "gravity", "acceleration": g.tolist()}])
    mass = 800.0 * disc.volumes.sum()
    np.testing.assert_allclose(s.f_ext.sum(axis=0), mass * g, rtol=1e-12)
    # f = P^T (rho v (x) g) with P the kinematic model's position operator
    km = build({**SMALL_MODELS["box"], "kinematics": {"order": 2, "formulation": "paper"}})
    f = km.position_operator().T @ (np.repeat(800.0 * km.quadrature_volumes, 3) * np.tile(g, disc.n_points))
    np.testing.assert_allclose(s.f_ext.reshape(-1), f, atol=1e-12 * np.abs(f).max())
    # work of gravity on a translation u is m g . u
    u = np.array([0.1, 0.2, -0.3])
    assert float(s.external_force() @ np.broadcast_to(u, disc.q0.shape).reshape(-1)) == pytest.approx(mass * g @ u)
    # a traction t on a part: total force t * area (areas from the samples: a flat 0.2 x 0.1 face)
    t = np.array([0.0, 0.0, 1000.0])
    names = list(disc.part_names)
    s = _system(disc, loads=[{"type": "traction", "parts": ["zmax"], "traction": t.tolist()}])
    np.testing.assert_allclose(s.f_ext.sum(axis=0), t * 0.2 * 0.1, rtol=1e-12)
    assert np.all(s.f_ext[disc.part_of_control_points() != names.index("zmax")] == 0)
    # a point force at a surface point: through J^T of the nearest sample, total F
    F = np.array([1.0, 2.0, 3.0])
    s = _system(disc, loads=[{"type": "point_force", "point": [0.1, 0.05, 0.1], "force": F.tolist()}])
    np.testing.assert_allclose(s.f_ext.sum(axis=0), F, rtol=1e-12)
    s = _system(disc, loads=[{"type": "point_force", "region": {"parts": ["xmax"]}, "force": F.tolist()}])
    np.testing.assert_allclose(s.f_ext.sum(axis=0), F, rtol=1e-12)
    with pytest.raises(SmemError, match="exactly one of region"):
        _system(disc, loads=[{"type": "point_force", "force": F.tolist()}])


def test_pins_select_by_box_and_parts():
    disc = small_discretisation()
    box = {"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}
    s = _system(disc, conditions=[box])
    assert np.all(np.abs(disc.q0[s.fixed, 0]) < 1e-12) and s.fixed.size == np.sum(np.abs(disc.q0[:, 0]) < 1e-12)
    s = _system(disc, conditions=[{"type": "pin", "region": {"parts": ["xmin"]}}])
    assert s.fixed.size == 9
    both = {"type": "pin", "region": {"parts": ["ymin"], "box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}
    s = _system(disc, conditions=[both])
    assert s.fixed.size == 3  # the ymin face's edge on x = 0
    with pytest.raises(SmemError, match=r"boundary_conditions\[0\].region: selects no control point"):
        _system(disc, conditions=[{"type": "pin", "region": {"box": [[5, 5, 5], [6, 6, 6]]}}])
    with pytest.raises(SmemError, match="no part named 'nope'"):
        _system(disc, conditions=[{"type": "pin", "region": {"parts": ["nope"]}}])
    with pytest.raises(SmemError, match=r"already held by \$.boundary_conditions\[0\]"):
        _system(disc, conditions=[box, {"type": "pin", "region": {"parts": ["xmin"]}}])


def test_free_rigid_modes_count_what_the_pins_leave_free():
    disc = small_discretisation()
    corner = {"type": "pin", "region": {"box": [[-1e-9, -1e-9, -1e-9], [1e-9, 1e-9, 1e-9]]}}
    edge = {"type": "pin", "region": {"box": [[-1e-9, -1e-9, -1], [1e-9, 1e-9, 1]]}}
    face = {"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}
    assert _system(disc).free_rigid_modes() == 6
    assert _system(disc, conditions=[corner]).free_rigid_modes() == 3   # rotations about the point
    assert _system(disc, conditions=[edge]).free_rigid_modes() == 1     # rotation about the edge
    assert _system(disc, conditions=[face]).free_rigid_modes() == 0


def test_prescribed_rotation_is_rigid_and_holds_after_the_total_angle():
    disc = small_discretisation()
    w, total = 2.0, 1.0
    bc = {"type": "prescribed_rotation", "region": {"parts": ["xmax"]}, "axis": [2.0, 0.0, 0.0],
          "center": [0.2, 0.05, 0.05], "angular_velocity": w, "total_angle": total}
    s = _system(disc, conditions=[bc])
    rest = disc.q0[s.fixed]
    c = np.array([0.2, 0.05, 0.05])
    for t in (0.0, 0.3, 0.49):
        x, v = s.prescribed(t)
        a = w * t
        R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        np.testing.assert_allclose(x, c + (rest - c) @ R.T, atol=1e-15)
        np.testing.assert_allclose(v, w * np.cross([1.0, 0.0, 0.0], x - c), atol=1e-14)
        # distances between the moving points are kept (rigid)
        d0 = np.linalg.norm(rest[:, None] - rest[None], axis=2)
        np.testing.assert_allclose(np.linalg.norm(x[:, None] - x[None], axis=2), d0, atol=1e-14)
    x1, v1 = s.prescribed(0.5)
    x2, v2 = s.prescribed(3.0)
    np.testing.assert_allclose(x1, x2, atol=1e-15)
    assert np.all(v2 == 0)


def test_prescribed_translation_moves_together_and_holds_after_the_total_distance():
    disc = small_discretisation()
    vel, total = np.array([0.0, 3.0, -4.0]), 1.0  # speed 5: the distance is reached at t = 0.2
    bc = {"type": "prescribed_translation", "region": {"parts": ["xmax"]}, "velocity": vel.tolist(),
          "total_distance": total}
    s = _system(disc, conditions=[bc])
    rest = disc.q0[s.fixed]
    for t in (0.0, 0.05, 0.19):
        x, v = s.prescribed(t)
        np.testing.assert_allclose(x, rest + vel * t, atol=1e-15)
        np.testing.assert_allclose(v, np.broadcast_to(vel, rest.shape), atol=0)
    x1, v1 = s.prescribed(0.2)
    x2, v2 = s.prescribed(7.0)
    np.testing.assert_allclose(x2, rest + vel / 5.0 * total, atol=1e-15)
    np.testing.assert_allclose(x1, x2, atol=1e-15)
    assert np.all(v2 == 0)


def test_length_unit_scales_the_motion_exactly(tmp_path, monkeypatch):
    # the same scene in metres and in millimetres (length_unit "mm", geometry and boxes x 1000) moves the same
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path))
    from smem_core.scene import load_scene
    from smem_core.simulation import build_system

    def scene(scale, unit):
        return {
            "geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2 * scale, 0.1 * scale, 0.1 * scale],
                         "degree": 2},
            "length_unit": unit, "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6},
            "materials": [{"type": "neohookean", "youngs_modulus": 2e5, "density": 1000.0}],
            "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
            "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-9, -1e9, -1e9], [1e-9 * scale, 1e9, 1e9]]}}],
            "integrator": {"type": "linearly_implicit_euler", "dt": 0.01, "solver": "direct"},
        }

    traj = {}
    for scale, unit in ((1.0, "m"), (1000.0, "mm")):
        sc = load_scene(scene(scale, unit))
        system, _ = build_system(sc)
        integ = sc.stage("integrator")
        integ.setup(system, 5)
        st = integ.initial_state(system)
        for _ in range(5):
            st = integ.step(system, st)
        traj[unit] = st.q / system.unit  # back in model units
    np.testing.assert_allclose(traj["mm"], 1000.0 * traj["m"], rtol=1e-9, atol=1e-9 * 200.0)
    assert np.abs(traj["m"] - small_discretisation().q0).max() > 1e-4  # it moved


def test_consistent_units_give_the_same_motion_scaled():
    # unit covariance of the mechanics itself: lengths x s, E x 1/s, rho x 1/s^3, g x s (kg, s kept) must give
    # q x s; a coefficient such as "gamma = E" (not kappa E / l) would break it (docs/design.md section 12)
    disc = small_discretisation()
    s_ = 1000.0
    from dataclasses import replace

    disc_mm = replace(disc, q0=disc.q0 * s_, G=sp.csr_matrix(disc.G / s_), points=disc.points * s_,
                      volumes=disc.volumes * s_ ** 3, sample_points=disc.sample_points * s_,
                      sample_areas=disc.sample_areas * s_ ** 2, length=disc.length * s_)
    pin = {"type": "pin", "region": {"box": [[-1e-9, -1e9, -1e9], [1e-6, 1e9, 1e9]]}}
    out = []
    for d, E, rho, g in ((disc, 2e5, 1000.0, 9.8), (disc_mm, 2e5 / s_, 1000.0 / s_ ** 3, 9.8 * s_)):
        system = _system(d, {"type": "neohookean", "youngs_modulus": E, "density": rho, "poisson_ratio": 0.3},
                         loads=[{"type": "gravity", "acceleration": [0.0, -g, 0.0]}], conditions=[pin])
        integ = make_stage("integrator", {"type": "linearly_implicit_euler", "dt": 0.01, "solver": "direct"})
        integ.setup(system, 5)
        st = integ.initial_state(system)
        for _ in range(5):
            st = integ.step(system, st)
        out.append(st.q)
    np.testing.assert_allclose(out[1], s_ * out[0], rtol=1e-8, atol=1e-8 * s_ * disc.length)


def test_materials_are_assigned_per_part_and_the_inner_region_wins(tmp_path):
    # a ball inside a box: the ball's material takes the points inside the sphere, whatever the list order
    from smem_plugins.geometry.generators import box, sphere
    from smem_core.geometry import Model
    from smem_core.pipeline import build_from_parts

    outer = box((-1, -1, -1), (1, 1, 1), degree=2)
    ball = sphere(0.5, (0.1, 0.0, -0.1))
    model = Model(parts=outer.parts + ball.parts)
    km = build_from_parts(model, quadrature={"type": "raycast", "grid": [12, 12], "points_per_interval": 8})
    disc = Discretisation.from_kinematic_model(km)
    soft = {"type": "linear", "youngs_modulus": 1e5, "density": 100.0}
    hard = {"type": "linear", "youngs_modulus": 1e8, "density": 5000.0, "parts": [6]}
    inside = np.linalg.norm(disc.points - [0.1, 0.0, -0.1], axis=1) < 0.5
    for order in ((soft, hard), (hard, soft)):
        s = MechanicalSystem.build(disc, [make_stage("material", m) for m in order])
        rho = s.densities
        assert np.all(rho[inside] == 5000.0) and np.all(rho[~inside] == 100.0)
    # the ball's volume from its points converges to 4/3 pi r^3 (quadrature: a few per cent here)
    assert disc.volumes[inside].sum() == pytest.approx(4 / 3 * np.pi * 0.5 ** 3, rel=0.05)
    with pytest.raises(SmemError, match=r"\$.materials: the scene has no material"):
        MechanicalSystem.build(disc, [])
    with pytest.raises(SmemError, match=r"\$.materials\[0\].parts\[0\]: part index 99 is out of range"):
        MechanicalSystem.build(disc, [make_stage("material", {**soft, "parts": [99]})])
    with pytest.raises(SmemError, match="quadrature points are in no material's parts"):
        MechanicalSystem.build(disc, [make_stage("material", hard)])


def test_every_registered_load_and_condition_is_available():
    reg = get_registry()
    for kind in ("load", "boundary_condition", "integrator"):
        for name in reg.types(kind):
            assert reg.get(kind, name).available, f"{kind} {name}"
