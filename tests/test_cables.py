"""Cable actuation by virtual work (model.md §9)."""

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.analysis.equilibrium import solve_equilibrium
from cmsr_fmu.rotations import G_matrix, quat_from_rotvec, rotate
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS


def test_cable_forces_are_internal():
    # Zero net force and zero net moment about the origin, in a random bent configuration:
    # a frictionless cable only pulls its holes toward each other.
    cfg = config.load(MODELS / "paper_case.toml")
    s = CMSRSystem(cfg)
    rng = np.random.default_rng(3)
    q = s.initial_positions()
    nodes = s.node_dofs
    q[nodes[:, :3].ravel()] += 0.05 * rng.normal(size=nodes[:, :3].size)
    for d in nodes:
        q[d[3:7]] = quat_from_rotvec(0.3 * rng.normal(size=3))
    u = s.make_inputs(tensions=rng.uniform(0, 50, size=(2, cfg.cables_per_arm)))
    g = s.cables
    loc = -g.kernel(q[g.dofs], None, None, *g.params(u))  # generalized forces Q = -residual
    Q = np.bincount(g.dofs.ravel(), weights=loc.ravel(), minlength=s.n_q)
    f_r = Q[nodes[:, :3]]
    torque_body = 0.5 * np.einsum("nij,nj->ni", G_matrix(q[nodes[:, 3:7]]), Q[nodes[:, 3:7]])
    moment = np.cross(q[nodes[:, :3]], f_r).sum(0) + rotate(q[nodes[:, 3:7]], torque_body).sum(0)
    scale = 50 * 0.024
    assert np.abs(f_r.sum(0)).max() < 1e-12 * 50
    assert np.abs(moment).max() < 1e-12 * scale * 10


@pytest.mark.parametrize("tension", [0.05, 0.2])
def test_cable_bends_module_with_moment_T_rho(tension):
    # Small angles: a cable at routing radius ρ ending on the tip disk puts a pure moment T ρ on
    # the module, so the tip rotates by θ = T ρ L / EI toward the cable (+z).  The exact
    # elastica under a follower cable moment is a circular arc as well, so the relative error
    # must be far below 1 %; we allow 1e-3 (the cable's straight chords between disks add O(θ²)).
    # Massless disks at every node route the cable along the backbone.
    cfg = config.load(MODELS / "cantilever_arm.toml", {"arm.disks_per_module": 15, "arm.elements_per_interval": 1,
                                                       "arm.disk.mass": 1e-9, "arm.disk.inertia_axial": 0.0,
                                                       "arm.disk.inertia_transverse": 0.0})
    s = CMSRSystem(cfg)
    T = np.zeros((1, cfg.cables_per_arm))
    T[0, 0] = tension
    eq = solve_equilibrium(s, s.make_inputs(tensions=T), load_steps=2)
    tip = s.tip_dofs(0)
    t_axis = rotate(eq.q[tip[3:7]], np.array([1.0, 0.0, 0.0]))
    theta = np.arctan2(t_axis[2], t_axis[0])
    expected = tension * cfg.arm.routing_radius * cfg.arm.module_length / s.section.EI
    assert theta > 0
    assert theta == pytest.approx(expected, rel=1e-3)
    # cable forces are internal: the held base carries no reaction
    assert np.abs(eq.base_reaction_force).max() < 1e-10
    assert np.abs(eq.base_reaction_torque).max() < 1e-10


def test_holes_lie_in_the_disk_plane_and_a_segment_spans_two_holes():
    """A routing hole is a point of the disk's plane (normal: the backbone axis e1) at the routing
    radius and angle; a cable segment is the straight line between the same hole of two disks.
    Two disks s apart along x, the second turned by beta about y: the hole at +z is at (0, 0, r)
    and at (s + r sin(beta), 0, r cos(beta))."""
    from cmsr_fmu.components import cables

    r, alpha = 0.03, 0.7
    h = cables.hole_offset(r, alpha)
    assert h[0] == 0.0 and np.linalg.norm(h) == pytest.approx(r, rel=1e-15)
    assert np.arctan2(h[2], h[1]) == pytest.approx(alpha, rel=1e-15)
    s, beta = 0.05, 0.4
    top = cables.hole_offset(r, 0.5 * np.pi)
    q = np.concatenate([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [s, 0.0, 0.0], quat_from_rotvec([0.0, beta, 0.0])])
    expected = np.hypot(s + r * np.sin(beta), r * np.cos(beta) - r)
    assert cables.segment_length(q, top) == pytest.approx(expected, rel=1e-14)
