"""Reliability, part 2: long runs and large motion (issue 6).

- Large motion: the free base tumbling several full turns (through the FMU) and an arm bent
  past 90° - from a static equilibrium under a large cable tension and by a dynamic pull -
  show no quaternion sign flip, no loss of unit norm and no singularity (non-finite value or
  jump) in any output.
- Soak: ``benchmarks/soak.py`` runs 10⁵ steps (500 s) of the conservative paper case and prints
  the figures of the issue (docs/reliability.md); the test here runs its first 10⁴ steps (50 s,
  marked slow).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.simulation import Simulation

from .test_fmu_support import CANTILEVER, Driver
from .test_reliability_fuzz import time_limit, tiny_fmu

REPO = Path(__file__).resolve().parent.parent


def quaternions(names: list[str], rows: np.ndarray, prefix: str) -> np.ndarray:
    return rows[:, [names.index(f"{prefix}.quaternion.a{k}") for k in range(4)]]


def rotation_angle_travelled(q: np.ndarray) -> float:
    """Sum of the rotation angles between consecutive attitude samples (rad)."""
    dots = np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), 0.0, 1.0)
    return float(np.sum(2.0 * np.arccos(dots)))


def tangent(q: np.ndarray) -> np.ndarray:
    """Body x axis in the inertial frame, rows of unit quaternions (scalar first)."""
    a0, v = q[:, :1], q[:, 1:]
    ex = np.array([1.0, 0.0, 0.0])
    return ex + 2.0 * a0 * np.cross(v, ex) + 2.0 * np.cross(v, np.cross(v, ex))


def assert_smooth_attitudes(names: list[str], rows: np.ndarray, max_angle_per_sample: float,
                            norm_tol: float = 1e-9) -> None:
    """Every quaternion output: unit norm, and consecutive samples on the same side (no sign
    flip: q_k . q_k+1 close to +1, not to -1)."""
    assert np.all(np.isfinite(rows)), [n for n, ok in zip(names, np.isfinite(rows).all(0), strict=True) if not ok]
    prefixes = sorted({n.rsplit(".quaternion", 1)[0] for n in names if ".quaternion." in n})
    assert "base" in prefixes and any(p.startswith("arm[") for p in prefixes)
    for p in prefixes:
        q = quaternions(names, rows, p)
        assert np.abs(np.linalg.norm(q, axis=1) - 1.0).max() < norm_tol, p
        dots = np.sum(q[1:] * q[:-1], axis=1)
        assert dots.min() > np.cos(max_angle_per_sample / 2), (p, dots.min())


# ----- large motion: tumbling --------------------------------------------------------------------
TUMBLE = {"base.initial_angular_velocity.x": 0.3, "base.initial_angular_velocity.y": 6.0,
          "base.initial_angular_velocity.z": 0.2, "solver.step": 0.005}


def run_retrying(d: Driver, stop: float, h: float, split: int = 20) -> tuple[np.ndarray, int]:
    """A careful master: steps of ``h``; a discarded step is retried as ``split`` smaller steps
    (fmi2Discard keeps the state at the step's start).  Returns the rows at the grid points."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2Discard

    n, retries = round(stop / h), 0
    rows = [d.output_vector()]
    for k in range(1, n + 1):
        t0, t1 = (k - 1) * h, k * h
        try:
            d.slave.doStep(currentCommunicationPoint=t0, communicationStepSize=t1 - t0)
        except FMICallException as exc:
            assert exc.status == fmi2Discard
            retries += 1
            for j in range(split):
                a, b = t0 + j * (t1 - t0) / split, t0 + (j + 1) * (t1 - t0) / split
                d.slave.doStep(currentCommunicationPoint=a, communicationStepSize=b - a)
        rows.append(d.output_vector())
    d.time = n * h
    return np.array(rows), retries


def test_base_tumbling_several_turns_through_the_fmu():
    """The tiny free-floating FMU (light base, two flexible arms, one array) thrown into a
    tumble: > 3 full turns in 3.3 s, sampled every 50 ms (about 0.3 rad per sample).  At 6 rad/s
    a 5 ms step is close to what Newton can follow: the master retries a discarded step in
    smaller steps (the documented protocol)."""
    with time_limit(300):
        d = Driver(tiny_fmu(), "tumble", start_values=TUMBLE)
        try:
            rows, retries = run_retrying(d, 3.3, 0.05)
        finally:
            d.free()
    assert retries <= 3, retries
    names = d.outputs
    turns = rotation_angle_travelled(quaternions(names, rows, "base")) / (2 * np.pi)
    assert turns > 3.0, turns
    assert_smooth_attitudes(names, rows, max_angle_per_sample=0.6)
    # no jump in the body angular velocity (an attitude singularity would show here)
    w = rows[:, [names.index(f"base.angular_velocity.{c}") for c in "xyz"]]
    assert np.abs(np.diff(w, axis=0)).max() < 0.2 * np.linalg.norm(w, axis=1).max()
    # free motion: momentum kept, energy only dissipated by rho_inf < 1 (never gained)
    H = rows[:, [names.index(f"momentum.angular.{c}") for c in "xyz"]]
    P = rows[:, [names.index(f"momentum.linear.{c}") for c in "xyz"]]
    assert np.abs(H - H[0]).max() < 1e-4 * np.linalg.norm(H[0])
    assert np.abs(P - P[0]).max() < 1e-4 * np.linalg.norm(H[0])  # |P| ~ 0.1 N s; H0 sets the scale
    E = rows[:, names.index("energy.total")]
    assert E.max() <= E[0] * (1 + 1e-6) and E[-1] > 0.999 * E[0]


def test_fast_spin_does_not_stall_the_newton_iteration():
    from .test_reliability_fuzz import tiny_model

    cfg = config.load(tiny_model(), {"base.initial_angular_velocity": [0.05, 4.0, 0.05], "solver.rho_inf": 1.0,
                                     "array.damping_ratio": 0.0})
    with time_limit(120):
        Simulation(cfg).advance(0.3)


# ----- large motion: an arm bent past 90 degrees ----------------------------------------------------------
# The cantilever rod with four light disks per module: the +z cable follows the backbone, so a
# constant tension bends the module into an arc (about 15 degrees per newton).
BENDABLE = {"arm.initial_tip_velocity": [0.0, 0.0, 0.0], "arm.disks_per_module": 4, "arm.elements_per_interval": 1,
            "arm.disk.mass": 0.01, "arm.disk.inertia_axial": 1e-6, "arm.disk.inertia_transverse": 0.6e-6}


def tip_angles(sim_rows: np.ndarray, names: list[str]) -> np.ndarray:
    """Signed angle of the tip tangent from +x toward +z, unwrapped (degrees)."""
    t = tangent(quaternions(names, sim_rows, "arm[1].tip"))
    return np.degrees(np.unwrap(np.arctan2(t[:, 2], t[:, 0])))


def test_arm_bent_past_90_degrees_from_a_static_equilibrium_and_released():
    with time_limit(240):
        cfg = config.load(CANTILEVER, {**BENDABLE, "simulation.initial_equilibrium": True,
                                       "inputs.tensions": [[9.0, 0.0, 0.0, 0.0]]})
        sim = Simulation(cfg)  # load stepping from straight to 136 degrees
        first = tip_angles(sim.output_vector()[None, :], sim.output_names)[0]
        assert first > 120.0, first
        sim.set_inputs(tensions=[[3.0, 0.0, 0.0, 0.0]])  # release to a third: the arm swings back
        result = sim.run(0.4, 0.005, progress=False)
    angles = tip_angles(result.values, result.names)
    assert angles[0] == pytest.approx(first) and angles.min() < 85.0  # it swings back through 90 degrees
    assert_smooth_attitudes(result.names, result.values, max_angle_per_sample=0.3)


def test_arm_bent_past_90_degrees_by_a_dynamic_pull():
    with time_limit(240):
        sim = Simulation(config.load(CANTILEVER, BENDABLE))
        sim.set_inputs(tensions=[[10.0, 0.0, 0.0, 0.0]])  # sudden pull from straight
        result = sim.run(0.4, 0.005, progress=False)
    angles = tip_angles(result.values, result.names)
    assert angles.max() > 95.0, angles.max()
    assert_smooth_attitudes(result.names, result.values, max_angle_per_sample=0.3)


def test_large_bend_static_equilibrium_converges():
    """12 N bends the arm past 180 degrees; 4 equal load steps fail at step 3/4 and the
    equilibrium solver halves the increment there (it used to stop with an error)."""
    cfg = config.load(CANTILEVER, {**BENDABLE, "simulation.initial_equilibrium": True,
                                   "inputs.tensions": [[12.0, 0.0, 0.0, 0.0]]})
    sim = Simulation(cfg)
    # a single sample cannot be unwrapped: the tangent's angle is known modulo 360 degrees
    bend = tip_angles(sim.output_vector()[None, :], sim.output_names)[0] % 360.0
    assert 180.0 < bend < 270.0, bend


# ----- soak ---------------------------------------------------------------------------------------------
def soak_module():
    spec = importlib.util.spec_from_file_location("cmsr_soak", REPO / "benchmarks" / "soak.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_soak_ten_thousand_steps():
    """The first 10⁴ steps (50 s) of ``benchmarks/soak.py --moderate``: energy, momentum,
    quaternion norms, memory.  (The full 10⁵-step figures, also at the calibrated excitation whose
    momentum error is the scheme's O(h²), are in docs/reliability.md.)"""
    soak = soak_module()
    with time_limit(1800):
        f = soak.soak(10_000, overrides=soak.MODERATE)
    print(soak.report(f))
    assert f["energy_error"] < 1e-4 and f["energy_trend"] < 1e-4
    assert f["quaternion_min_consecutive_dot"] > 0.99
    assert f["rss_growth"] < 0.05
    assert f["linear_momentum_drift"] < 1e-6
    assert f["angular_momentum_drift"] < 1e-6
    assert f["quaternion_norm_error"] < 1e-10


def test_soak_script_runs_and_reports_the_figures():
    """A 300-step smoke run of the soak script itself (figures and limits printed)."""
    soak = soak_module()
    f = soak.soak(300, sample_every=10, rss_after=100)
    text = soak.report(f)
    for key in ("energy", "momentum drift", "quaternion norms", "RSS after 100 steps", "limits:"):
        assert key in text
    assert f["steps"] == 300 and f["energy_error"] < 1e-3 and np.isfinite(f["energy_trend"])
