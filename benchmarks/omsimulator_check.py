"""The FMUs in OpenModelica's OMSimulator, a native host (no Python in its process but the FMUs'
own), against FMPy and OSP libcosim.  Not a test: CI has no OMSimulator.

    python benchmarks/omsimulator_check.py --omsimulator DIR [--stop-time 2] [--step 0.05]
                                           [--loop-stop-time 3] [--arm-stop-time 1]
                                           [--json benchmarks/results/omsimulator.json]

``DIR`` is an OMSimulator installation (the folder with ``bin/OMSimulator`` and
``bin/OMSimulatorPython3``, or its parent).  The script builds, into a temporary folder, CMSR.fmu
of ``models/paper_case.toml`` (FMI 2.0 and FMI 3.0), the attitude controller and
``AttitudeLoop.ssp`` (examples/ssp_attitude_loop.py), the arm controller (designed for the tips of
examples/ssp_arm_loop.py) and ``ArmLoop.ssp`` (examples/ssp_arm_loop.py), then checks, each
OMSimulator run in that folder and on a fixed-step master of ``--step`` s (the arm loop: of the
design's sample time, 0.01 s):

- CMSR.fmu (FMI 2.0) with a parameter and an input set (``arm.backbone.E``, a cable tension):
  in OMSimulator's command line (a one-component .ssp, the values in an .ssv), through its Python
  API (``OMSimulatorPython3``, the ``OMSimulator`` package: SSP, instantiate, setValue, simulate)
  and in a Lua script (``oms_addSubModel``, ``oms_setReal``, ...) run by its command line;
- the FMI 3.0 FMU with the same values in the command line;

each against FMPy driving the same FMU by hand (``FMU2Slave`` / ``FMU3Slave``) with the same
values on the communication points OMSimulator used (read from its result, as its master adds the
step to the time); every output at every point, from OMSimulator's .mat results (full precision;
its CSV keeps 12 digits);

- the attitude loop (CMSR.fmu and AttitudeController.fmu wired in a loop by the .ssp) in
  OMSimulator's command line against libcosim running the same package, both fixed step: CMSR's
  outputs and the controller's torque at every communication point;
- the arm loop (CMSR.fmu, ArmController.fmu and the attitude controller as a despin loop: 100+
  connections, the arm controller with a String parameter and numpy in its embedded Python) in
  OMSimulator's command line against libcosim running the same package (examples/ssp_arm_loop.py's
  ``run_ssp``): CMSR's outputs at every communication point over ``--arm-stop-time`` s (1 s: the
  closed loop from the paper case's initial state amplifies round-off by an e-folding every
  0.15 s, so the two masters' last-bit differences grow by about e^7 over the first second).

Prints a table and writes ``--json``.  Agreement is the largest difference over the outputs and
points, absolute and relative to each output's largest magnitude.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without installing
sys.path.insert(0, str(ROOT / "examples"))
MODEL = ROOT / "models" / "paper_case.toml"
DEFAULT_JSON = ROOT / "benchmarks" / "results" / "omsimulator.json"
PARAMETER, TENSION = ("arm.backbone.E", 5.0e7), ("arm[1].cable[1].tension", 20.0)  # the default E is 45 MPa
ARM_TIPS = {0: [2.98, -0.5, 0.2], 1: [2.98, 0.5, 0.2]}  # the arm controller's targets (examples/ssp_arm_loop.py)
TOLERANCE = 1e-14  # relative, against FMPy: the same FMU on the same points
# an output of the loop smaller than this everywhere is zero but for round-off (the linear momentum
# along y, 1e-16 kg m/s): left out of the relative agreement, listed in the result
ROUND_OFF = 1e-9
OMS_NAMESPACE = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"


def executables(folder: Path) -> tuple[Path, Path]:
    """``bin/OMSimulator`` and ``bin/OMSimulatorPython3`` of an installation (or of its ``install/``)."""
    for base in (folder, folder / "install"):
        cli, python = base / "bin" / "OMSimulator", base / "bin" / "OMSimulatorPython3"
        if cli.is_file() and python.is_file():
            return cli, python
    raise SystemExit(f"no bin/OMSimulator and bin/OMSimulatorPython3 under {folder}")


# ----- OMSimulator's results ----------------------------------------------------------------------
def read_mat(path: Path, prefix: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(times, {variable: values})`` of an OMSimulator .mat result (MATLAB v4, Dymola's layout:
    ``name`` and ``dataInfo``, parameters in ``data_1``, signals in ``data_2``) for the variables
    named ``prefix + name``, one row per communication point: OMSimulator writes a point twice
    (before and after the inputs are updated), the last row of each time is kept."""
    from scipy.io import loadmat

    m = loadmat(str(path), chars_as_strings=False)
    names = ["".join(column).rstrip() for column in m["name"].T]
    times = m["data_2"][0]
    last = np.flatnonzero(np.append(np.diff(times) != 0.0, True))
    values = {}
    for j, name in enumerate(names):
        if not name.startswith(prefix):
            continue
        table, column = int(m["dataInfo"][0, j]), int(m["dataInfo"][1, j])
        data = m["data_1"] if table == 1 else m["data_2"]
        row = np.sign(column) * data[abs(column) - 1]
        values[name[len(prefix):]] = np.full(len(last), row[0]) if table == 1 else row[last]
    return times[last], values


def agreement(got: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> dict:
    """Largest absolute and relative difference over the reference's variables (each relative to
    its largest magnitude), and the variable of the largest relative one."""
    rows = []
    for name, ref in reference.items():
        diff, scale = float(np.max(np.abs(got[name] - ref))), float(np.max(np.abs(ref)))
        rows.append((diff / scale if scale > 0.0 else (0.0 if diff == 0.0 else float("inf")), diff, name))
    worst = max(rows)
    return {"max_abs": max(r[1] for r in rows), "max_rel": worst[0], "worst_variable": worst[2] if worst[0] else None,
            "variables": len(reference), "bitwise_equal": all(np.array_equal(got[n], r) for n, r in reference.items())}


# ----- the references ------------------------------------------------------------------------------
def fmpy_run(fmu: Path, times: np.ndarray, values: dict[str, float], fmi_version: int) -> dict[str, np.ndarray]:
    """Every output of ``fmu`` driven by hand through FMPy on the points ``times`` (from the
    first), the start values ``values`` set in initialization mode."""
    import fmpy

    md = fmpy.read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    common = dict(guid=md.guid, unzipDirectory=fmpy.extract(str(fmu)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="reference")
    if fmi_version == 2:
        from fmpy.fmi2 import FMU2Slave

        slave = FMU2Slave(**common)
        slave.instantiate()
        slave.setupExperiment(startTime=float(times[0]))
        slave.enterInitializationMode()
        slave.setReal([vr[n] for n in values], list(values.values()))
        slave.exitInitializationMode()
        read_real, read_integer, step = slave.getReal, slave.getInteger, slave.doStep
    else:
        from fmpy.fmi3 import FMU3Slave

        slave = FMU3Slave(**common)
        slave.instantiate(logMessage=lambda *_: None)  # FMPy's default prints the FMU's messages
        slave.enterInitializationMode(startTime=float(times[0]))
        slave.setFloat64([vr[n] for n in values], list(values.values()))
        slave.exitInitializationMode()
        read_real, read_integer, step = slave.getFloat64, slave.getInt32, slave.doStep
    reals = [v for v in outputs if v.type in ("Real", "Float64")]
    integers = [v for v in outputs if v not in reals]
    rows = []

    def sample():
        rows.append([*read_real([v.valueReference for v in reals]),
                     *read_integer([v.valueReference for v in integers])])

    sample()
    for t, t_next in zip(times[:-1], times[1:], strict=True):
        step(float(t), float(t_next - t))
        sample()
    slave.terminate()
    slave.freeInstance()
    table = np.array(rows, dtype=float)
    return {v.name: table[:, k] for k, v in enumerate(reals + integers)}


def libcosim_run(ssp: Path, stop_time: float, step: float, instances: dict[str, list[str]]) -> tuple:
    """``(times, {instance.variable: values})`` of libcosim running ``ssp`` (its fixed step from the
    package), sampled after every step (and at the start: the start values' outputs)."""
    from libcosim_attitude_loop import NS, variable_references
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    refs = {name: variable_references(execution, name) for name in instances}
    index = {name: execution.slave_index_from_instance_name(name) for name in instances}
    times, rows = [], []
    for _ in range(round(stop_time / step)):
        if not execution.step(1):
            raise RuntimeError(f"libcosim step failed: {execution.status()}")
        times.append(execution.status().current_time / NS)
        rows.append([x for name, names in instances.items()
                     for x in observer.last_real_values(index[name], [refs[name][n] for n in names])])
    execution.stop()
    table = np.array(rows)
    labels = [f"{name}.{n}" for name, names in instances.items() for n in names]
    return np.array(times), {label: table[:, k] for k, label in enumerate(labels)}


# ----- OMSimulator's three interfaces ----------------------------------------------------------------
def one_component_ssp(fmu: Path, path: Path, values: dict[str, float], step: float) -> Path:
    """An .ssp of ``fmu`` alone as component ``cmsr``, ``values`` in ``resources/case.ssv``, with
    OpenModelica's fixed-step master annotation (as examples/ssp_attitude_loop.py writes it); no
    DefaultExperiment (OMSimulator warns "Wrong/deprecated content" about one without its own
    annotation): the stop time comes from the command line."""
    import zipfile

    parameters = "".join(f'<ssv:Parameter name="{name}"><ssv:Real value="{value!r}"/></ssv:Parameter>'
                         for name, value in values.items())
    ssv = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet version="1.0" name="case" '
           'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">'
           f"<ssv:Parameters>{parameters}</ssv:Parameters></ssv:ParameterSet>\n")
    ssd = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription version="1.0" name="case" '
           'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
           'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon">'
           '<ssd:System name="case"><ssd:Elements>'
           f'<ssd:Component name="cmsr" type="application/x-fmu-sharedlibrary" source="resources/{fmu.name}" '
           'implementation="CoSimulation"><ssd:ParameterBindings><ssd:ParameterBinding source="resources/case.ssv"/>'
           '</ssd:ParameterBindings></ssd:Component></ssd:Elements>'
           f'<ssd:Annotations><ssc:Annotation type="org.openmodelica" xmlns:oms="{OMS_NAMESPACE}"><oms:Annotations>'
           f'<oms:SimulationInformation><oms:FixedStepMaster description="oms-ma" stepSize="{step!r}"/>'
           "</oms:SimulationInformation></oms:Annotations></ssc:Annotation></ssd:Annotations>"
           "</ssd:System></ssd:SystemStructureDescription>\n")
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.writestr("resources/case.ssv", ssv)
        z.write(fmu, f"resources/{fmu.name}")
    return path


LUA = """\
oms_setTempDirectory("{work}")
oms_newModel("model")
oms_addSystem("model.root", oms_system_wc)
oms_addSubModel("model.root.cmsr", "{fmu}")
{sets}
oms_setFixedStepSize("model.root", {step!r})
oms_setStartTime("model", 0.0)
oms_setStopTime("model", {stop!r})
oms_setResultFile("model", "{result}")
oms_instantiate("model")
oms_initialize("model")
oms_simulate("model")
oms_terminate("model")
oms_delete("model")
"""

PYTHON_API = """\
from OMSimulator import SSP, CRef

model = SSP(temp_dir={work!r})
model.addResource({fmu!r}, new_name="resources/CMSR.fmu")
model.addComponent(CRef("default", "cmsr"), "resources/CMSR.fmu")
instance = model.instantiate()
for name, value in {values!r}.items():
    instance.setValue(CRef("default", "cmsr", name), value)
instance.setResultFile({result!r})
instance.setStopTime({stop!r})
instance.setFixedStepSize({step!r})
instance.initialize()
instance.simulate()
instance.terminate()
instance.delete()
"""


def run(command: list[str], work: Path, env: dict | None = None, summary: bool = True) -> float:
    """Run an OMSimulator command in ``work``; returns its wall time.  Raises on a failure, an error
    or an algebraic loop in its log (its exit status is 0 after some errors), and, with
    ``summary`` (the command line prints one at its end), without its "0 errors"."""
    start = time.perf_counter()
    proc = subprocess.run(command, cwd=work, capture_output=True, text=True, env=env, timeout=1800)
    wall = time.perf_counter() - start
    log = proc.stdout + proc.stderr
    bad = [line for line in log.splitlines() if line.startswith("error:") or "Alg. loop" in line]
    if proc.returncode != 0 or bad or (summary and "info:    0 errors" not in log):
        raise RuntimeError(f"{' '.join(command)} (exit {proc.returncode}):\n{log[-3000:]}")
    return wall


def check_case(label: str, host: str, wall: float, result: Path, prefix: str, fmu: Path, fmi_version: int) -> dict:
    times, got = read_mat(result, prefix)
    reference = fmpy_run(fmu, times, dict((PARAMETER, TENSION)), fmi_version)
    row = {"check": label, "host": host, "reference": f"FMPy FMU{fmi_version}Slave, the same points",
           "points": len(times), "stop_time_s": float(times[-1]), "wall_s": wall,
           **agreement({n: got[n] for n in reference}, reference)}
    row["ok"] = row["max_rel"] <= TOLERANCE
    return row


def check_arm_loop(cli: Path, work: Path, ssp: Path, stop_time: float, step: float, outputs: list[str],
                   libcosim_run_ssp) -> dict:
    """ArmLoop.ssp in OMSimulator's command line against libcosim running it
    (``libcosim_run_ssp``: examples/ssp_arm_loop.py's ``run_ssp``): CMSR's ``outputs`` after every
    communication step, OMSimulator's point after its k-th step against libcosim's (k h)."""
    result = work / "arm_loop.mat"
    wall = run([str(cli), f"--stopTime={stop_time!r}", f"--tempDir={work}", f"--resultFile={result}", str(ssp)], work)
    times, got = read_mat(result, "ArmLoop.ArmLoop.")
    ref_times, values = libcosim_run_ssp(ssp, outputs, stop_time=stop_time, step=step)
    after = times[1:len(ref_times) + 1]
    if len(after) != len(ref_times) or np.abs(after - ref_times).max() > 1e-9 * step:
        raise RuntimeError(f"OMSimulator's points {times} are not libcosim's {ref_times}")
    reference = {f"cmsr.{n}": values[:, k] for k, n in enumerate(outputs)}
    signals = {n: ref for n, ref in reference.items() if np.abs(ref).max() > ROUND_OFF}
    return {"check": f"ArmLoop.ssp (3 FMUs), step {step:g} s", "host": "OMSimulator CLI",
            "reference": "libcosim, the same .ssp", "points": len(ref_times), "stop_time_s": float(ref_times[-1]),
            "step_s": step, "wall_s": wall, "oms_points": len(times),
            "time_points_max_diff_s": float(np.abs(after - ref_times).max()),
            "round_off_outputs": sorted(set(reference) - set(signals)),
            **agreement({n: got[n][1:len(ref_times) + 1] for n in signals}, signals), "ok": None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--omsimulator", required=True, type=Path, help="OMSimulator installation folder")
    parser.add_argument("--stop-time", type=float, default=2.0, help="CMSR.fmu runs, s (default %(default)s)")
    parser.add_argument("--step", type=float, default=0.05, help="fixed communication step, s (default %(default)s)")
    parser.add_argument("--loop-stop-time", type=float, default=3.0, help="attitude loop, s (default %(default)s)")
    parser.add_argument("--arm-stop-time", type=float, default=1.0,
                        help="arm loop, s (default %(default)s: round-off grows an e-fold every 0.15 s)")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON, help="result file (default %(default)s)")
    args = parser.parse_args(argv)
    cli, python_api = executables(args.omsimulator.resolve())
    version = subprocess.run([str(cli), "--version"], capture_output=True, text=True).stdout.strip()

    from libcosim_attitude_loop import build_controller, connections
    from ssp_arm_loop import run_ssp as arm_run_ssp
    from ssp_arm_loop import write_ssp as arm_write_ssp
    from ssp_attitude_loop import write_ssp

    from cmsr_fmu import config
    from cmsr_fmu.control.design import design_controller
    from cmsr_fmu.fmu.build import build_fmu
    from cmsr_fmu.fmu.controller_build import build_controller_fmu
    from cmsr_fmu.host import machine

    rows = []
    with tempfile.TemporaryDirectory(prefix="cmsr_omsimulator_") as tmp:
        work = Path(tmp)
        start = time.perf_counter()
        fmu2 = build_fmu(MODEL, work / "fmi2" / "CMSR.fmu")
        fmu3 = build_fmu(MODEL, work / "fmi3" / "CMSR.fmu", fmi_version=3)
        controller = build_controller(work / "controller")
        loop = write_ssp(fmu2, controller, work / "AttitudeLoop.ssp", stop_time=args.loop_stop_time, step=args.step)
        design = design_controller(config.load(MODEL), ARM_TIPS)
        arm = build_controller_fmu(design, work / "arm" / "ArmController.fmu")
        arm_loop = arm_write_ssp(fmu2, arm, controller, work / "ArmLoop.ssp", stop_time=args.arm_stop_time,
                                 step=design.step)
        print(f"built the FMUs, AttitudeLoop.ssp and ArmLoop.ssp in {time.perf_counter() - start:.1f} s ({version})",
              flush=True)
        values = dict((PARAMETER, TENSION))
        stop = repr(args.stop_time)

        for fmu, fmi_version in ((fmu2, 2), (fmu3, 3)):
            ssp = one_component_ssp(fmu, work / f"case{fmi_version}.ssp", values, args.step)
            result = work / f"cli{fmi_version}.mat"
            wall = run([str(cli), f"--stopTime={stop}", f"--tempDir={work}", f"--resultFile={result}", str(ssp)],
                       work)
            rows.append(check_case(f"CMSR.fmu FMI {fmi_version}.0", "OMSimulator CLI (.ssp + .ssv)", wall, result,
                                   "case.case.cmsr.", fmu, fmi_version))
            print(f"  {rows[-1]['check']}, {rows[-1]['host']}: max rel {rows[-1]['max_rel']:.3g}", flush=True)
            if fmi_version == 3:
                break
            script = work / "case.lua"
            result = work / "lua.mat"
            script.write_text(LUA.format(work=work / "lua", fmu=fmu, step=args.step, stop=args.stop_time, result=result,
                                         sets="\n".join(f'oms_setReal("model.root.cmsr.{n}", {v!r})'
                                                        for n, v in values.items())))
            wall = run([str(cli), str(script)], work, summary=False)  # a script prints no summary
            rows.append(check_case("CMSR.fmu FMI 2.0", "OMSimulator Lua script", wall, result, "model.root.cmsr.",
                                   fmu, 2))
            print(f"  {rows[-1]['check']}, {rows[-1]['host']}: max rel {rows[-1]['max_rel']:.3g}", flush=True)
            script = work / "case_api.py"
            result = work / "api.mat"
            (work / "api").mkdir()
            script.write_text(PYTHON_API.format(work=str(work / "api"), fmu=str(fmu), values=values, step=args.step,
                                                stop=args.stop_time, result=str(result)))
            # its wrapper runs the first python3 on PATH: this one; its model's temp folder goes to TMPDIR
            env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
                   "TMPDIR": str(work / "api")}
            wall = run([str(python_api), str(script)], work, env, summary=False)
            rows.append(check_case("CMSR.fmu FMI 2.0", "OMSimulator Python API", wall, result, "default.cmsr.", fmu, 2))
            print(f"  {rows[-1]['check']}, {rows[-1]['host']}: max rel {rows[-1]['max_rel']:.3g}", flush=True)

        import fmpy

        outputs = [v.name for v in fmpy.read_model_description(str(fmu2)).modelVariables
                   if v.causality == "output" and v.type == "Real"]
        rows.append(check_arm_loop(cli, work, arm_loop, args.arm_stop_time, design.step, outputs, arm_run_ssp))
        print(f"  {rows[-1]['check']}, {rows[-1]['host']}: max rel {rows[-1]['max_rel']:.3g}", flush=True)

        result = work / "loop.mat"
        # the command line's stop time is its --stopTime (default 1 s), whatever the package's DefaultExperiment
        wall = run([str(cli), f"--stopTime={args.loop_stop_time!r}", f"--tempDir={work}", f"--resultFile={result}",
                    str(loop)], work)
        times, got = read_mat(result, "AttitudeLoop.AttitudeLoop.")
        torques = sorted({o for s, o, _, _ in connections() if s == "controller"})
        ref_times, reference = libcosim_run(loop, args.loop_stop_time, args.step, {"cmsr": outputs,
                                                                                     "controller": torques})
        # OMSimulator adds the step to the time, libcosim counts nanoseconds (k h): OMSimulator's point
        # after its k-th step against libcosim's; at 3 s OMSimulator is at 2.9999999999999973 after 60
        # steps and takes a 61st of 2.7e-15 s to the stop time (in which the controller takes new inputs)
        after = times[1:len(ref_times) + 1]
        if len(after) != len(ref_times) or np.abs(after - ref_times).max() > 1e-9 * args.step:
            raise RuntimeError(f"OMSimulator's points {times} are not libcosim's {ref_times}")
        signals = {n: ref for n, ref in reference.items() if np.abs(ref).max() > ROUND_OFF}
        rows.append({"check": "AttitudeLoop.ssp (CMSR + controller)", "host": "OMSimulator CLI",
                     "reference": "libcosim, the same .ssp", "points": len(ref_times),
                     "stop_time_s": float(ref_times[-1]), "wall_s": wall, "oms_points": len(times),
                     "time_points_max_diff_s": float(np.abs(after - ref_times).max()),
                     "round_off_outputs": sorted(set(reference) - set(signals)),
                     **agreement({n: got[n][1:len(ref_times) + 1] for n in signals}, signals)})
        rows[-1]["ok"] = None  # no tolerance: two masters, stated as measured
        print(f"  {rows[-1]['check']}, {rows[-1]['host']}: max rel {rows[-1]['max_rel']:.3g}", flush=True)
        # what the two masters' points alone make, without the loop: CMSR.fmu with the case's values in
        # FMPy on OMSimulator's points (t + h) against libcosim's (k h)
        grid = np.append(0.0, ref_times)
        start = time.perf_counter()
        on_sums = fmpy_run(fmu2, times[:len(grid)], values, 2)
        on_multiples = fmpy_run(fmu2, grid, values, 2)
        signals = {n: ref for n, ref in on_multiples.items() if np.abs(ref).max() > ROUND_OFF}
        rows.append({"check": "CMSR.fmu FMI 2.0, points only", "host": "FMPy on OMSimulator's t + h",
                     "reference": "FMPy on libcosim's k h", "points": len(grid), "stop_time_s": float(grid[-1]),
                     "wall_s": time.perf_counter() - start, "ok": None,
                     **agreement({n: on_sums[n] for n in signals}, signals)})

    header = f"{'check':<38} {'host':<30} {'points':>6} {'max abs':>9} {'max rel':>9} {'bitwise':>7} {'wall/s':>7}"
    print("\n" + header + "\n" + "-" * len(header))
    for r in rows:
        print(f"{r['check']:<38} {r['host']:<30} {r['points']:>6} {r['max_abs']:>9.2e} {r['max_rel']:>9.2e} "
              f"{'yes' if r['bitwise_equal'] else 'no':>7} {r['wall_s']:>7.1f}")
    failed = [r for r in rows if r["ok"] is False]
    arm_row, loop_row, points_row = rows[-3:]
    print(f"\nagainst FMPy: {'all within' if not failed else 'NOT within'} {TOLERANCE:g} (relative); "
          f"the attitude loop against libcosim: {loop_row['max_rel']:.2e} relative ({loop_row['worst_variable']}), "
          f"CMSR.fmu alone on the two masters' points: {points_row['max_rel']:.2e}; the arm loop against libcosim "
          f"over {arm_row['stop_time_s']:g} s: {arm_row['max_rel']:.2e} relative ({arm_row['worst_variable']})")
    record = {"host": machine(), "date": date.today().isoformat(),
              "omsimulator": version, "model": MODEL.name, "step_s": args.step,
              "values": {PARAMETER[0]: PARAMETER[1], TENSION[0]: TENSION[1]}, "tolerance_rel": TOLERANCE,
              "checks": rows}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {args.json}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
