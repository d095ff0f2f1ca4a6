"""Compiled backbone kernels (cmsr_fmu/compiled/backbone_kernels.py) against the numpy reference
(cmsr_fmu/components/backbone.py): values, exact complex-step tangents, float/complex agreement.

Tolerance 1e-12 relative to the largest entry of each element's reference vector (or Jacobian):
the kernels evaluate the same formulas in a different operation order (scalar loops instead of
matrix products), so the two differ by round-off only.  Round-off is ~1e-16 per operation, but
the elastic force is ill-conditioned by a few digits (the axial term EA (1/l - 1/|r_ξ|) cancels
at strains ~0.02, and the nodal forces are sums of larger Gauss-point terms): the observed
differences reach ~3e-14, well below 1e-12.

The entries of one element's vector differ in size by orders of magnitude (EA/l against GJ/l,
N against N m), so a check relative to the largest entry alone would not see an error in the
small terms.  The elastic kernel is therefore also checked term by term (sections with only EA,
only EI or only GJ), and every comparison is repeated in consistent units (``r`` slots scaled
by the element length: forces in N m, Jacobians in N m or kg m²).

The test elements are placed near the origin (positions of the order of the element length); far
from it the reference itself loses digits (test_elastic_far_from_origin).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("numba")

from cmsr_fmu.compiled import backbone_kernels  # noqa: E402
from cmsr_fmu.components.backbone import (  # noqa: E402
    BackboneSection,
    element_elastic_force,
    element_inertia_force,
    element_strain_energy,
)
from cmsr_fmu.derivatives import STEP, complex_step_jacobian  # noqa: E402
from cmsr_fmu.rotations import axis_e1, quat_from_rotvec, quat_mul  # noqa: E402

RTOL = 1e-12
N_EL = 40
SECTIONS = {
    # silicone-like rod of a small continuum arm, and a stiff steel one
    "soft": BackboneSection.circular(modulus=45e6, poisson=0.3, density=1200.0, diameter=0.004),
    "stiff": BackboneSection.circular(modulus=200e9, poisson=0.3, density=7800.0, diameter=0.01),
}
# the three strain energy terms separately (the full section is "all")
TERMS = {
    "all": {},
    "axial": {"EI": 0.0, "GJ": 0.0},
    "bending": {"EA": 0.0, "GJ": 0.0},
    "torsion": {"EA": 0.0, "EI": 0.0},
}


def section_of(name, term):
    return dataclasses.replace(SECTIONS[name], **TERMS[term])


def random_elements(rng, n, lengths, bend=0.3, strain=0.02, offset=0.02, position=None):
    """Perturbed, bent and twisted elements (n, 16) as in tests/test_backbone.py::random_elements,
    with per-element lengths: random frames, relative rotation of ``bend`` rad rms, strains of
    ``strain`` rms, chord perturbed by ``offset * length``; ``r_i`` of rms ``position`` (m), by
    default the element length."""
    length = lengths[:, None]
    a_i = quat_from_rotvec(rng.normal(size=(n, 3)))
    a_j = quat_mul(a_i, quat_from_rotvec(bend * rng.normal(size=(n, 3))))
    r_i = (length if position is None else position) * rng.normal(size=(n, 3))
    r_j = r_i + length * (axis_e1(a_i) + axis_e1(a_j)) / 2 + offset * length * rng.normal(size=(n, 3))
    eps_i, eps_j = strain * rng.normal(size=(n, 1)), strain * rng.normal(size=(n, 1))
    return np.concatenate([r_i, a_i, eps_i, r_j, a_j, eps_j], axis=-1)


@pytest.fixture(scope="module")
def states():
    """``(qe, v, dv, lengths)``: elements of 1-5 cm and random rates."""
    rng = np.random.default_rng(20240611)
    lengths = rng.uniform(0.01, 0.05, N_EL)
    qe = random_elements(rng, N_EL, lengths)
    return qe, rng.normal(size=(N_EL, 16)), rng.normal(size=(N_EL, 16)), lengths


def elastic_params(length, section):
    return np.array([length, section.EA, section.EI, section.GJ])


def inertia_params(length, section):
    return np.array([length, section.rho_A])


def call(kernel, q, v, dv, p):
    out = np.empty_like(q)
    kernel(np.ascontiguousarray(q), np.ascontiguousarray(v), np.ascontiguousarray(dv), p, out)
    return out


def compiled_jacobian(kernel, args, which, p):
    """``∂out/∂args[which]`` (16, 16) by complex step of the compiled kernel (complex128 arrays)."""
    z = [np.asarray(a, dtype=np.complex128) for a in args]
    jac = np.empty((16, 16))
    for k in range(16):
        zk = list(z)
        zk[which] = z[which].copy()
        zk[which][k] += 1j * STEP
        jac[:, k] = call(kernel, *zk, p).imag / STEP
    return jac


def _check(actual, reference, what):
    scale = np.max(np.abs(reference))
    assert scale > 0.0
    err = np.max(np.abs(actual - reference))
    assert err <= RTOL * scale, f"{what}: max error {err:.3e} = {err / scale:.2e} of the scale {scale:.3e}"


def assert_close(actual, reference, length):
    """Max error <= RTOL * max |reference|, as is and in consistent units: ``S x`` for a vector,
    ``S J S`` for a Jacobian, ``S = diag(l (r slots), 1 (a, eps slots))``."""
    s = np.tile(np.r_[[length] * 3, [1.0] * 5], 2)
    _check(actual, reference, "plain")
    if reference.ndim == 1:
        _check(s * actual, s * reference, "consistent units")
    else:
        _check(s[:, None] * actual * s, s[:, None] * reference * s, "consistent units")


# ----------------------------------------------------------------------------------------------
# values
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("term", TERMS)
@pytest.mark.parametrize("name", SECTIONS)
def test_elastic_values(states, name, term):
    section = section_of(name, term)
    qe, v, dv, lengths = states
    reference = -element_elastic_force(qe, lengths, section)  # +∂U/∂q, the residual contribution
    for e in range(N_EL):
        out = call(backbone_kernels.backbone_elastic, qe[e], v[e], dv[e], elastic_params(lengths[e], section))
        assert_close(out, reference[e], lengths[e])


@pytest.mark.parametrize("term", TERMS)
@pytest.mark.parametrize("name", SECTIONS)
def test_strain_energy_values(states, name, term):
    """The compiled strain energy (the FMU's energy outputs) against the reference, term by term."""
    section = section_of(name, term)
    qe, _, _, lengths = states
    reference = element_strain_energy(qe, lengths, section)
    energy = np.array([backbone_kernels.backbone_strain_energy(qe[e], elastic_params(lengths[e], section))
                       for e in range(N_EL)])
    _check(energy, reference, "strain energy")


@pytest.mark.parametrize("name", SECTIONS)
def test_inertia_values(states, name):
    section = SECTIONS[name]
    qe, v, dv, lengths = states
    reference = element_inertia_force(qe, v, dv, lengths, section)
    for e in range(N_EL):
        out = call(backbone_kernels.backbone_inertia, qe[e], v[e], dv[e], inertia_params(lengths[e], section))
        assert_close(out, reference[e], lengths[e])


def test_elastic_far_from_origin():
    """Positions of ~1 m with 1-5 cm elements: the reference forms r_ξ as H1' r_i + H3' r_j and
    loses up to ~|r|/l digits to cancellation (up to 2e-11 relative on 2000 such elements, against
    an 80-bit evaluation; 4e-13 on these 40); the compiled kernel forms the chord r_j - r_i first
    (H1' = -H3'), so it is compared with the reference of the translated element (r_i = 0), which
    is well conditioned."""
    rng = np.random.default_rng(7)
    lengths = rng.uniform(0.01, 0.05, N_EL)
    qe = random_elements(rng, N_EL, lengths, position=1.0)
    moved = qe.copy()
    moved[:, 8:11] -= qe[:, 0:3]
    moved[:, 0:3] = 0.0
    for section in SECTIONS.values():
        reference = -element_elastic_force(moved, lengths, section)
        for e in range(N_EL):
            out = call(backbone_kernels.backbone_elastic, qe[e], qe[e], qe[e], elastic_params(lengths[e], section))
            assert_close(out, reference[e], lengths[e])


# ----------------------------------------------------------------------------------------------
# exact tangents (complex step through the compiled kernels)
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("term", TERMS)
@pytest.mark.parametrize("name", SECTIONS)
def test_elastic_tangent(states, name, term):
    section = section_of(name, term)
    qe, v, dv, lengths = states
    reference = complex_step_jacobian(lambda x, l: -element_elastic_force(x, l, section), qe, lengths)
    for e in range(N_EL):
        p = elastic_params(lengths[e], section)
        jac = compiled_jacobian(backbone_kernels.backbone_elastic, (qe[e], v[e], dv[e]), 0, p)
        assert_close(jac, reference[e], lengths[e])
        for which in (1, 2):  # v, dv unused
            assert not compiled_jacobian(backbone_kernels.backbone_elastic, (qe[e], v[e], dv[e]), which, p).any()


@pytest.mark.parametrize("name", SECTIONS)
def test_inertia_tangents(states, name):
    section = SECTIONS[name]
    qe, v, dv, lengths = states
    # ∂/∂q, ∂/∂v, ∂/∂dv of the reference, each by complex step in its own argument
    references = (
        complex_step_jacobian(lambda x, b, c, l: element_inertia_force(x, b, c, l, section), qe, v, dv, lengths),
        complex_step_jacobian(lambda x, a, c, l: element_inertia_force(a, x, c, l, section), v, qe, dv, lengths),
        complex_step_jacobian(lambda x, a, b, l: element_inertia_force(a, b, x, l, section), dv, qe, v, lengths),
    )
    for e in range(N_EL):
        p = inertia_params(lengths[e], section)
        for which, reference in enumerate(references):
            jac = compiled_jacobian(backbone_kernels.backbone_inertia, (qe[e], v[e], dv[e]), which, p)
            assert_close(jac, reference[e], lengths[e])


# ----------------------------------------------------------------------------------------------
# float64 and complex128 paths
# ----------------------------------------------------------------------------------------------
def _real_and_complex(kernel, q, v, dv, p):
    real = call(kernel, q, v, dv, p)
    cplx = call(kernel, *(x.astype(np.complex128) for x in (q, v, dv)), p)
    assert real.dtype == np.float64 and cplx.dtype == np.complex128
    assert not cplx.imag.any()
    return real, cplx.real


@pytest.mark.parametrize("name", SECTIONS)
def test_float_and_complex_agree(states, name):
    """With a zero imaginary part, +, -, *, / and sqrt of complex128 reduce exactly to the float64
    operations, so the inertia and the elastic force without torsion are bit-identical on both
    paths.  Complex arctan is not: numba (like numpy) evaluates its real part by a different
    formula than the real arctan, 1 ulp apart for some arguments, so with GJ > 0 the two paths
    agree to a few ulp of the force (the tangents use only the imaginary part)."""
    qe, v, dv, lengths = states
    section = SECTIONS[name]
    no_torsion = dataclasses.replace(section, GJ=0.0)
    for e in range(N_EL):
        real, cplx = _real_and_complex(
            backbone_kernels.backbone_inertia, qe[e], v[e], dv[e], inertia_params(lengths[e], section)
        )
        np.testing.assert_array_equal(cplx, real)
        real, cplx = _real_and_complex(
            backbone_kernels.backbone_elastic, qe[e], v[e], dv[e], elastic_params(lengths[e], no_torsion)
        )
        np.testing.assert_array_equal(cplx, real)
        real, cplx = _real_and_complex(
            backbone_kernels.backbone_elastic, qe[e], v[e], dv[e], elastic_params(lengths[e], section)
        )
        assert np.max(np.abs(cplx - real)) <= 1e-15 * np.max(np.abs(real))
