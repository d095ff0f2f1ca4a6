"""What the assembled system (system.py) reports and sets up besides its equations: initial
velocities, dead loads, the strain energy's parts, centres of mass, array edge deflections, the tip
and the input record.  References, none of them the code under test:

- the initial velocity field (its docstring, model.md §3): the configured base velocity and body
  angular velocity rotated to the inertial frame, the quaternion rates ``ȧ = ½ (0, ω) ⊗ a`` of
  Hamilton's product, and per arm a velocity linear in arc length with the configured tip velocity
  relative to the base (``(-1)^k`` of it on arm ``k`` in the 'opposite' pattern); without a tip
  velocity it is a rigid motion of the whole system;
- a dead load's virtual power: force ``f`` and moment ``m`` on a node do work ``f·ṙ + m·ω`` at every
  velocity, scaled by ``load_scale``;
- the strain energy of uniform states in closed form: ``½ EA ε² L`` (stretch), ``½ GJ τ² L``
  (twist), and ``½ EI κ² L`` for an arc to the Hermite element's interpolation error;
- the first moment's rate along any velocity is the linear momentum (per component);
- the arrays' nodal mode values at the free edge's nodes (plate.py's mass-normalized shapes).
"""

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.rotations import quat_conj, quat_from_rotvec, quat_mul, rotate
from cmsr_fmu.system import CMSRSystem, Inputs, cable_angles

from .conftest import MODELS
from .test_system_lagrangian import derivative

BASE_V, BASE_W, TIP_V = (0.02, -0.01, 0.03), (0.01, 0.03, -0.02), (0.01, 0.015, -0.01)


def rotation(axis, angle):
    return quat_from_rotvec(angle * np.asarray(axis, float) / np.linalg.norm(axis))


def pure(w):
    return np.concatenate([[0.0], w])


def angular_velocity(a, a_dot):
    """Inertial ω from ``ȧ = ½ (0, ω) ⊗ a``."""
    return 2.0 * quat_mul(a_dot, quat_conj(a))[1:]


def moving_system(pattern):
    """Two arms of two 0.8 m modules with cables and disks, one array, every initial velocity set."""
    return CMSRSystem(config.load(MODELS / "paper_case.toml", {
        "array.count": 1, "arm.modules": 2, "arm.module_length": 0.8, "arm.cables_per_module": 3,
        "base.initial_velocity": list(BASE_V), "base.initial_angular_velocity": list(BASE_W),
        "arm.initial_tip_velocity": list(TIP_V), "arm.initial_velocity_pattern": pattern}))


@pytest.fixture(scope="module")
def moving():
    return moving_system("opposite")


@pytest.fixture(scope="module")
def cantilever():
    return CMSRSystem(config.load(MODELS / "cantilever_arm.toml"))


def moved(s, q, turn, shift):
    """``q`` moved rigidly: every position rotated by quaternion ``turn`` and shifted, every
    attitude turned (a configuration of the same shape)."""
    q = q.copy()
    points = [np.arange(3)] + [d[:3] for d in s.node_dofs]
    quats = [np.arange(3, 7)] + [d[3:7] for d in s.node_dofs]
    for p in points:
        q[p] = rotate(turn, q[p]) + shift
    for a in quats:
        q[a] = quat_mul(turn, q[a])
    return q


@pytest.mark.parametrize("pattern", ["opposite", "same"])
def test_initial_velocities_are_the_configured_field(moving, pattern):
    s = moving if pattern == "opposite" else moving_system(pattern)
    q = moved(s, s.initial_positions(), rotation([1.0, 2.0, -0.5], 0.7), np.array([0.3, -0.2, 0.5]))
    v = s.initial_velocities(q)
    a0 = q[3:7]
    V, W = rotate(a0, np.array(BASE_V)), rotate(a0, np.array(BASE_W))
    np.testing.assert_allclose(v[:3], V, rtol=0, atol=1e-15)
    np.testing.assert_allclose(angular_velocity(a0, v[3:7]), W, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a0 @ v[3:7], 0.0, atol=1e-16)  # tangent to the unit sphere
    np.testing.assert_array_equal(v[7:7 + s.n_eta], 0.0)  # arrays at rest relative to the base
    L = s.cfg.arm.modules * s.cfg.arm.module_length
    for arm, sign in ((0, 1.0), (1, -1.0 if pattern == "opposite" else 1.0)):
        tip = sign * rotate(a0, np.array(TIP_V))
        for k in range(s.layout.n_nodes):
            d = s.node_dofs[s.node(arm, k)]
            r, a = q[d[:3]], q[d[3:7]]
            arc = k * s.layout.element_length
            tangent = rotate(a, np.array([1.0, 0.0, 0.0]))
            np.testing.assert_allclose(v[d[:3]], V + np.cross(W, r - q[:3]) + tip * arc / L, rtol=0, atol=1e-15)
            # the tangent turns with dv/ds = W x t + v_tip / L (its normal part), the stretch rate is its axial part
            np.testing.assert_allclose(angular_velocity(a, v[d[3:7]]), W + np.cross(tangent, tip) / L, rtol=0,
                                       atol=1e-14)
            assert v[d[7]] == pytest.approx(tangent @ tip / L, abs=1e-15)


def test_without_a_tip_velocity_the_initial_field_is_a_rigid_motion(moving):
    s = moving
    rigid = CMSRSystem(config.load(MODELS / "paper_case.toml", {
        "array.count": 1, "arm.modules": 2, "arm.module_length": 0.8, "arm.cables_per_module": 3,
        "base.initial_velocity": list(BASE_V),
        "base.initial_angular_velocity": list(BASE_W), "arm.initial_tip_velocity": [0.0, 0.0, 0.0]}))
    q = moved(s, s.initial_positions(), rotation([0.0, 1.0, 1.0], -0.4), np.array([1.0, 0.0, -0.5]))
    v = rigid.initial_velocities(q)
    V, W = rotate(q[3:7], np.array(BASE_V)), rotate(q[3:7], np.array(BASE_W))
    R = rigid.rigid_velocity_basis(q)  # about the inertial origin: δV = V - W x r0
    np.testing.assert_allclose(v, R @ np.concatenate([V - np.cross(W, q[:3]), W]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(rigid.body_angular_velocity(q, v), BASE_W, rtol=0, atol=1e-15)


def test_a_dead_load_does_its_virtual_work():
    s = CMSRSystem(config.load(MODELS / "cantilever_arm.toml"))
    q = moved(s, s.initial_positions(), rotation([0.3, -1.0, 0.2], 0.9), np.zeros(3))
    zero = np.zeros(s.n_q)
    force, moment = np.array([0.4, -1.2, 0.7]), np.array([-0.05, 0.02, 0.08])
    free = s.residual(q, zero, zero, s.make_inputs())
    node = s.layout.tip_node - 3
    s.add_dead_load(0, node, force=force, moment=moment)
    assert s.packed_model(s.make_inputs()) is None  # a dead load runs the reference iteration
    for scale in (1.0, 0.25):
        u = Inputs(np.zeros((1, s.cfg.cables_per_arm)), np.zeros(3), np.zeros(3), load_scale=scale)
        load = -(s.residual(q, zero, zero, u) - free)  # the generalized force Q
        d = s.node_dofs[s.node(0, node)]
        elsewhere = np.setdiff1d(np.arange(s.n_q), d[:7])
        np.testing.assert_array_equal(load[elsewhere], 0.0)
        np.testing.assert_allclose(load[d[:3]], scale * force, rtol=0, atol=1e-15)
        a = q[d[3:7]]
        assert load[d[3:7]] @ a == pytest.approx(0.0, abs=1e-15)  # no work along the norm direction
        for w in np.eye(3):  # Q_a · ȧ = m · ω for ȧ = ½ (0, ω) ⊗ a
            assert load[d[3:7]] @ (0.5 * quat_mul(pure(w), a)) == pytest.approx(scale * moment @ w, abs=1e-15)
    # its tangent (the follower moment's stiffness) is the derivative of its residual
    u = s.make_inputs()
    zero_lam = np.zeros(s.n_c)
    K = s.iteration_matrices(q, zero, zero, zero_lam, u)[2].toarray()
    np.testing.assert_allclose(K, derivative(lambda x: s.residual(x, zero, zero, u), q), rtol=0,
                               atol=1e-6 * np.abs(K).max())


def test_strain_energy_parts_of_uniform_states(cantilever):
    s = cantilever
    sec, L = s.section, s.cfg.arm.module_length
    q0 = s.initial_positions()
    nodes = [s.node_dofs[s.node(0, k)] for k in range(s.layout.n_nodes)]
    arcs = np.arange(s.layout.n_nodes) * s.layout.element_length
    root, a_root = q0[nodes[0][:3]], q0[nodes[0][3:7]]

    def uniform(stretch=0.0, twist=0.0, curvature=0.0):
        q = q0.copy()
        for d, arc in zip(nodes, arcs, strict=True):
            if curvature:  # an arc in the root's (e1, e2) plane
                local = np.array([np.sin(curvature * arc), 1.0 - np.cos(curvature * arc), 0.0]) / curvature
            else:
                local = np.array([(1.0 + stretch) * arc, 0.0, 0.0])
            q[d[:3]] = root + rotate(a_root, local)
            turn = quat_mul(rotation([0, 0, 1], curvature * arc), rotation([1, 0, 0], twist * arc))
            q[d[3:7]] = quat_mul(a_root, turn)
            q[d[7]] = stretch
        return s.backbone_strain_energy_parts(q)

    parts = uniform(stretch=0.01)
    assert parts["axial"] == pytest.approx(0.5 * sec.EA * 0.01**2 * L, rel=1e-12)
    assert parts["bending"] == pytest.approx(0.0, abs=1e-12 * parts["axial"])
    assert parts["torsion"] == pytest.approx(0.0, abs=1e-12 * parts["axial"])
    parts = uniform(twist=0.8)
    assert parts["torsion"] == pytest.approx(0.5 * sec.GJ * 0.8**2 * L, rel=1e-12)
    assert parts["axial"] + parts["bending"] == pytest.approx(0.0, abs=1e-12 * parts["torsion"])
    parts = uniform(curvature=1.5)  # κ l = 0.05: the cubic's error in κ² is ~(κ l)² / 10
    assert parts["bending"] == pytest.approx(0.5 * sec.EI * 1.5**2 * L, rel=1e-3)
    assert parts["axial"] < 1e-6 * parts["bending"] and parts["torsion"] < 1e-12 * parts["bending"]
    rng = np.random.default_rng(2)
    q = q0 + 0.01 * rng.standard_normal(s.n_q)  # any state: the parts add up to the strain energy
    assert sum(s.backbone_strain_energy_parts(q).values()) == pytest.approx(
        s.energies(q, np.zeros(s.n_q))["arms.strain"], rel=1e-12)


def test_a_model_without_arms_has_no_arm_mass():
    s = CMSRSystem(config.load(MODELS / "paper_case.toml", {"arm.count": 0, "array.elements_span": 4,
                                                           "array.elements_chord": 2, "array.n_modes": 2}))
    masses = s.centers_of_mass(s.initial_positions())
    assert masses["arms"][0] == 0.0
    np.testing.assert_array_equal(masses["arms"][1], np.zeros(3))
    assert masses["total"][0] == masses["base"][0] > 0


def test_the_first_moment_changes_at_the_rate_of_the_momentum(moving):
    # the floating-frame kinetic energy (model.md §5.3) keeps the undeformed arrays' first moment in
    # its rotation coupling, so with deflected arrays the base's momentum lacks ω x A0 P η, the
    # rate of the deflection's share that centers_of_mass includes
    s = moving
    rng = np.random.default_rng(4)
    q = moved(s, s.initial_positions(), rotation([1.0, -1.0, 2.0], 0.5), np.array([0.2, 0.1, -0.3]))
    free = np.concatenate([np.arange(7, 7 + s.n_eta), s.node_dofs[:, [0, 1, 2, 7]].ravel()])
    q[free] += 0.01 * rng.standard_normal(free.size)  # deformed (quaternions stay unit)
    v = rng.standard_normal(s.n_q)
    omega = rng.standard_normal(3)
    v[3:7] = 0.5 * quat_mul(pure(omega), q[3:7])  # rotation rates ȧ = ½ (0, ω) ⊗ a
    for d in s.node_dofs:
        v[d[3:7]] = 0.5 * quat_mul(pure(rng.standard_normal(3)), q[d[3:7]])
    deflection = np.cross(omega, rotate(q[3:7], s.floating.P @ q[s.eta_offset:s.node_offset]))
    base = np.arange(7 + s.n_eta)
    for component, dofs, missing in (("base", base, deflection), ("total", np.arange(s.n_q), deflection),
                                     ("arms", np.setdiff1d(np.arange(s.n_q), base), np.zeros(3))):
        w = np.where(np.isin(np.arange(s.n_q), dofs), v, 0.0)
        step = 1e-6
        first = [np.prod(s.centers_of_mass(q + sgn * step * w)[component][0]) * s.centers_of_mass(
            q + sgn * step * w)[component][1] for sgn in (1.0, -1.0)]
        rate = (first[0] - first[1]) / (2 * step)
        momentum = s.momentum(q, w)[0]
        # central differences, step 1e-6: truncation ~1e-12 of the rotation terms
        np.testing.assert_allclose(rate, momentum + missing, rtol=0, atol=1e-8 * np.abs(momentum).max(),
                                   err_msg=component)
    masses = s.centers_of_mass(q)
    assert masses["total"][0] == pytest.approx(masses["base"][0] + masses["arms"][0], rel=1e-15)
    assert masses["arms"][0] == pytest.approx(sum(
        s.section.rho_A * s.cfg.arm.modules * s.cfg.arm.module_length + s.node_mass[[s.node(a, k) for k in range(
            s.layout.n_nodes)]].sum() for a in range(s.n_arms)), rel=1e-14)


def test_edge_deflections_are_the_modes_at_the_free_edge_nodes(moving):
    s = moving
    modes = s.plate_modes
    nodes = modes.nodes
    points = modes.edge_points()
    rows = [int(np.flatnonzero(np.all(np.isclose(nodes, p, rtol=0, atol=1e-12), axis=1))[0]) for p in points]
    q = np.zeros(s.n_q)
    for j in range(s.n_modes):
        q[s.eta_offset:s.node_offset] = 0.0
        q[s.eta_offset + j] = 0.3
        np.testing.assert_allclose(s.edge_deflections(q), 0.3 * modes.shapes[[3 * r for r in rows], j][None, :],
                                   rtol=1e-12, atol=1e-15)
    two = CMSRSystem(config.load(MODELS / "paper_case.toml"))  # array k's coordinates give row k
    q = np.zeros(two.n_q)
    q[two.eta_offset + two.n_modes + 1] = 1.0
    out = two.edge_deflections(q)
    np.testing.assert_array_equal(out[0], 0.0)
    np.testing.assert_allclose(out[1], two.plate_modes.shapes[[3 * r for r in rows], 1], rtol=1e-12)
    assert CMSRSystem(config.load(MODELS / "cantilever_arm.toml")).edge_deflections(np.zeros(1)).shape == (0, 3)


def test_the_tip_is_the_last_node_of_each_arm(moving):
    s = moving
    q = s.initial_positions()
    L = s.cfg.arm.modules * s.cfg.arm.module_length
    for arm in range(s.n_arms):
        d = s.tip_dofs(arm)
        np.testing.assert_allclose(q[d[:3]], s.mounts[arm] + L * rotate(s.mount_quats[arm], np.array([1.0, 0, 0])),
                                   rtol=0, atol=1e-15)
        np.testing.assert_array_equal(s.tip_quaternion(q, arm), q[d[3:7]])
        assert d[0] == s.node_dofs[s.node(arm, s.layout.n_nodes - 1)][0]
    assert not np.array_equal(s.tip_dofs(0), s.tip_dofs(1))


def test_inputs_compare_by_value():
    t, f, m = np.ones((2, 3)), np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3])
    u = Inputs(t, f, m)
    assert u.same_as(u) and u.same_as(Inputs(t.copy(), f.copy(), m.copy()))
    for changed in (Inputs(t + 1e-12, f, m), Inputs(t, f + 1e-12, m), Inputs(t, f, m + 1e-12),
                    Inputs(t, f, m, load_scale=0.5)):
        assert not u.same_as(changed) and not changed.same_as(u)


def test_the_twist_inertia_is_lumped_half_an_element_to_each_node():
    # The backbone's polar inertia ρ J_p l is lumped on the nodes, half an element to each end, and
    # an element's twist stiffness is exactly GJ / l (element_strain_energy): the cantilever's
    # torsion (tip without axial inertia) is then a clamped-free chain of N equal springs k with
    # inertias J at the inner nodes and J/2 at the tip, whose frequencies are exactly
    # ω_n = 2 sqrt(k / J) sin((2n - 1) π / (4N)) (the symmetric modes of the mirrored fixed-fixed
    # chain of 2N springs).  The modal solver's accuracy, 1e-8, is the tolerance.
    from cmsr_fmu.analysis import linear

    s = CMSRSystem(config.load(MODELS / "cantilever_arm.toml"))
    n, l, sec = s.layout.n_nodes - 1, s.layout.element_length, s.section
    ma = linear.modal_analysis(s, n_modes=60)
    torsion = [m.frequency for m in ma.coupled if m.deformation == "torsion"][:3]
    chain = [2.0 * np.sqrt((sec.GJ / l) / (sec.rho_Jp * l)) * np.sin((2 * k - 1) * np.pi / (4 * n)) / (2 * np.pi)
             for k in (1, 2, 3)]
    assert torsion == pytest.approx(chain, rel=1e-8)


@pytest.mark.parametrize("which", ["two arms with disks", "cantilever without disks"])
def test_cable_lengths_of_a_straight_and_a_circular_arm(moving, cantilever, which):
    # model.md §9: the cables of module m run through the holes of every disk from the root to the
    # module's end; cable c of a module sits at angle φ_c = π/2 + 2π c / n in the disk frame
    # (cable 0 on +z), at the routing radius r.  Straight arm: each cable is as long as its modules.
    # Arm bent into a circle of radius R toward +z: the holes of cable c ride on a circle of radius
    # R - r sin φ_c, so each disk interval Δs holds a chord 2 (R - r sin φ_c) sin(Δs / 2R) (the
    # cantilever has no disks: one chord from root to tip).
    s = moving if which.startswith("two") else cantilever
    q = s.initial_positions()
    lay, arm = s.layout, s.cfg.arm
    documented = np.pi / 2 + 2 * np.pi * np.arange(arm.cables_per_module) / arm.cables_per_module  # in this order
    np.testing.assert_allclose(np.mod(cable_angles(arm.cables_per_module) - documented + np.pi, 2 * np.pi) - np.pi,
                               0.0, rtol=0, atol=1e-15)
    modules = np.repeat(np.arange(arm.modules), arm.cables_per_module)
    for lengths in s.cable_lengths(q):
        np.testing.assert_allclose(lengths, (modules + 1) * arm.module_length, rtol=1e-14)
    R = 2.0
    root, a_root = q[s.node_dofs[s.node(0, 0)][:3]], q[s.node_dofs[s.node(0, 0)][3:7]]
    for k in range(lay.n_nodes):
        d, arc = s.node_dofs[s.node(0, k)], k * lay.element_length
        q[d[:3]] = root + rotate(a_root, R * np.array([np.sin(arc / R), 0.0, 1.0 - np.cos(arc / R)]))
        q[d[3:7]] = quat_mul(a_root, rotation([0.0, 1.0, 0.0], -arc / R))  # tangent turning toward +z
    spacing = arm.elements_per_interval * lay.element_length
    intervals = (modules + 1) * (arm.disks_per_module + 1)
    phi = np.tile(documented, arm.modules)
    chords = intervals * 2.0 * (R - arm.routing_radius * np.sin(phi)) * np.sin(spacing / (2 * R))
    lengths = s.cable_lengths(q)
    np.testing.assert_allclose(lengths[0], chords, rtol=1e-13)
    if s.n_arms > 1:
        np.testing.assert_allclose(lengths[1], (modules + 1) * arm.module_length, rtol=1e-14)  # the other arm
    np.testing.assert_allclose(cable_angles(1), [np.pi / 2], rtol=0, atol=0)  # a single cable on +z


def test_arrays_and_arms_are_mounted_where_the_configuration_says():
    # array 0 spans +y from y = +root_offset, array 1 spans -y; a uniform plate's first moment about
    # the base centroid is its mass times its centre, side (root_offset + length / 2) along y; arm k's
    # root at (root_x, (k - (n - 1) / 2) root_spacing, 0)
    s = CMSRSystem(config.load(MODELS / "paper_case.toml", {"array.root_offset": 0.8, "arm.root_spacing": 0.7,
                                                           "arm.count": 3, "arm.disks_per_module": 1,
                                                           "array.elements_span": 4, "array.elements_chord": 2,
                                                           "array.n_modes": 2}))
    ac = s.cfg.array
    plate_mass = ac.density * ac.thickness * ac.length * ac.width
    for inertia, side in zip(s.array_inertias, (1.0, -1.0), strict=True):
        assert inertia.mass == pytest.approx(plate_mass, rel=1e-12)
        np.testing.assert_allclose(inertia.first_moment, [0.0, side * plate_mass * (0.8 + 0.5 * ac.length), 0.0],
                                   rtol=0, atol=1e-9 * plate_mass)
    q = s.initial_positions()
    for k in range(3):
        np.testing.assert_allclose(q[s.node_dofs[s.node(k, 0)][:3]], [s.cfg.arm.root_x, (k - 1) * 0.7, 0.0],
                                   rtol=0, atol=1e-15)


@pytest.mark.parametrize("rotary", [False, True])
def test_kinetic_energy_of_the_rigidly_turning_cantilever(rotary):
    # The straight cantilever turning rigidly about its root at rate ω: the rod's translation gives
    # ½ ω² ρA L³ / 3 about a transverse axis (the Hermite centerline holds the linear velocity field
    # exactly), the tip mass ½ ω² m L², and the cross sections' rotary inertia, when switched on,
    # ½ ω² ρI L with ρI = ρJ_p / 2 (circle); about the axis only the polar inertia ½ ω² ρJ_p L turns.
    s = CMSRSystem(config.load(MODELS / "cantilever_arm.toml", {"arm.backbone.rotary_inertia": rotary}))
    sec, L, tip = s.section, s.cfg.arm.module_length, s.cfg.arm.tip.mass
    q = s.initial_positions()
    root = q[s.node_dofs[0][:3]]
    for axis in np.eye(3):
        v = np.zeros(s.n_q)
        for d in s.node_dofs:
            v[d[:3]] = np.cross(axis, q[d[:3]] - root)
            v[d[3:7]] = 0.5 * quat_mul(pure(axis), q[d[3:7]])
        if axis[0]:  # the backbone axis
            expected = 0.5 * sec.rho_Jp * L
        else:
            expected = 0.5 * (sec.rho_A * L**3 / 3 + tip * L**2 + (0.5 * sec.rho_Jp * L if rotary else 0.0))
        assert s.energies(q, v)["arms.kinetic"] == pytest.approx(expected, rel=1e-12), axis


def test_energy_totals_and_the_momentum_rate_of_each_load(moving):
    s = moving
    rng = np.random.default_rng(8)
    q = s.initial_positions() + 0.01 * rng.standard_normal(s.n_q)
    e = s.energies(q, rng.standard_normal(s.n_q))
    assert e["arrays"] == pytest.approx(e["arrays.kinetic"] + e["arrays.elastic"], rel=1e-15)
    assert e["arms"] == pytest.approx(e["arms.kinetic"] + e["arms.strain"], rel=1e-15)
    assert e["base"] == e["base.kinetic"]
    assert e["total"] == pytest.approx(e["base"] + e["arrays"] + e["arms"], rel=1e-15)
    assert min(e["arrays.elastic"], e["arms.strain"], e["arrays.kinetic"]) > 0
    q = moved(s, s.initial_positions(), rotation([1.0, 1.0, 0.0], 0.6), np.array([0.5, -1.0, 2.0]))
    force, torque = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -0.4])
    for f, t in ((force, np.zeros(3)), (np.zeros(3), torque)):  # each alone: dL/dt = A0 f, dH/dt = r0 x A0 f + A0 τ
        rate = s.external_momentum_rate(q, s.make_inputs(base_force=f, base_torque=t))
        np.testing.assert_allclose(rate, np.concatenate([rotate(q[3:7], f), np.cross(q[:3], rotate(q[3:7], f))
                                                         + rotate(q[3:7], t)]), rtol=0, atol=1e-14)
