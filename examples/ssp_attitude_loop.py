"""The system-level example as an SSP package: CMSR.fmu + the PD attitude controller FMU in
``AttitudeLoop.ssp``, run by a master that reads SSP (OSP libcosim here; OMSimulator's command
line runs the same package: benchmarks/omsimulator_check.py).

The package holds the same system as :mod:`libcosim_attitude_loop` wires by script (its
functions give the connections, start values and step, so both stay one system):

    SystemStructure.ssd            components ``cmsr`` and ``controller``, their connectors (the
                                   connected variables and the parameters set, kinds from the
                                   FMUs' modelDescription.xml), the connections, the system's
                                   OpenModelica annotation, the default experiment with the
                                   step size
    resources/CMSR.fmu
    resources/AttitudeController.fmu
    resources/cmsr.ssv             CMSR's start values (arm.initial_tip_velocity.z)
    resources/controller.ssv       the gains Kp, Kd and the yaw command command.z

Written with pyssp-standard (0.9.1), except for what it has no classes for: the step size is
OSP's annotation of the default experiment (``<osp:Algorithm><osp:FixedStepAlgorithm
baseStepSize=...>``, libcosim's way to carry it; SSP 1.0 itself has no step size), built here as
lxml elements (pyssp-standard's XML library: its ``Annotation`` takes lxml elements, not the
standard library's) inside pyssp-standard's ``Annotation``; and OpenModelica's annotation of the
system, ``<ssc:Annotation type="org.openmodelica"><oms:Annotations><oms:SimulationInformation>
<oms:FixedStepMaster description="oms-ma" stepSize=...>``, the form OMSimulator's ``oms_export``
writes for a weakly coupled (co-simulation) system: OMSimulator's command line takes the system's
type from it and refuses a system without it ("[NewSystem] internal error").  Three pyssp-standard 0.9.1 quirks
are worked around: ``SSV.add_parameter`` writes a Real only with a unit (``unit=None`` fails in
lxml), so every parameter carries one; ``SSV.name = ...`` does not set the name (its property
setter binds the wrong field), so the name is set on ``SSV.ssv_elem``; and it writes an SSD's
``Units`` after ``DefaultExperiment``, which its own schema check rejects, so the connectors
carry no units (the units stay in the FMUs and the .ssv files).

libcosim's SSP reader (``CosimExecution.from_ssp_file``) reads the .ssp archive, components,
connections, ParameterBindings from .ssv files and that annotation (matching element names with
their prefixes ``ssd:``, ``ssc:``, ``ssv:``, ``osp:`` literally, as written here); it skips a start value it
cannot apply with only a log warning, so :func:`run_ssp` reads every start value back after the
run and fails if one differs; the stepping (shared with the script example) checks the master's
clock against the step at every sample.

    python examples/ssp_attitude_loop.py [--stop-time 8] [--yaw 0.05] [--step 0.05] [--ssp AttitudeLoop.ssp]

Needs ``pip install libcosimpy pyssp-standard``.  Both FMUs are built into a temporary directory;
the .ssp too unless ``--ssp`` names where to keep it.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # the script-wired example, whose functions this one shares
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing

from libcosim_attitude_loop import (  # noqa: E402
    build_controller,
    connections,
    loop_options,
    parameters,
    print_rows,
    run_execution,
    variable_references,
)

OSP_NAMESPACE = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OMS_NAMESPACE = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
# Units of the controller's parameters (its FMU declares none; attitude_controller.py documents
# them), with their SI base units; CMSR's parameters take the unit its modelDescription.xml declares.
CONTROLLER_UNITS = {"Kp": ("N.m/rad", {"kg": 1, "m": 2, "s": -2, "rad": -1}),
                    "Kd": ("N.m.s/rad", {"kg": 1, "m": 2, "s": -1, "rad": -1}),
                    **{f"command.{c}": ("rad", {"rad": 1}) for c in "xyz"}}


def model_variables(fmu: Path) -> tuple[dict, object]:
    """``({name: pyssp ScalarVariable}, pyssp Units or None)`` of an FMU's modelDescription.xml."""
    from pyssp_standard import FMU

    with FMU(fmu, mode="r") as f:
        description = f.model_description
        return {v.name: v for v in description.variables()}, description.units


def write_ssp(cmsr_fmu: Path, controller_fmu: Path, output: Path, *, yaw: float = 0.05, stop_time: float = 8.0,
              step: float = 0.05, inertia: float = 1300.0, bandwidth: float = 1.6, damping: float = 0.9) -> Path:
    """Write ``output`` (.ssp): the attitude loop with the script example's connections, start
    values (:func:`libcosim_attitude_loop.parameters`) and fixed step ``step`` s."""
    return write_system(output, "AttitudeLoop", {"cmsr": Path(cmsr_fmu), "controller": Path(controller_fmu)},
                        connections(), parameters(yaw=yaw, inertia=inertia, bandwidth=bandwidth, damping=damping),
                        stop_time=stop_time, step=step)


def write_system(output: Path, name: str, fmus: dict[str, Path], wiring: list[tuple[str, str, str, str]],
                 values: dict[str, dict[str, float]], *, stop_time: float, step: float) -> Path:
    """Write ``output`` (.ssp): the system ``name`` of the components ``fmus`` (instance name ->
    FMU), the connections ``wiring`` ``(source, output, target, input)``, the start values
    ``values`` (instance -> variable -> value, each instance's in its .ssv) and the fixed step
    ``step`` s in OSP's and OpenModelica's annotations."""
    from lxml import etree
    from pyssp_standard import SSP, SSV, Annotation, Connection
    from pyssp_standard.common_content_ssc import TypeReal
    from pyssp_standard.ssd import Component, Connector, DefaultExperiment, ParameterBinding, System

    if len({fmu.name for fmu in fmus.values()}) != len(fmus):
        raise ValueError(f"the FMUs need different file names in resources/: {fmus}")
    described = {instance: model_variables(fmu) for instance, fmu in fmus.items()}
    used: dict[str, list[str]] = {instance: [] for instance in fmus}  # connectors per instance, in order
    for source, out, target, in_ in wiring:
        used[source].append(out)
        used[target].append(in_)
    for instance, start in values.items():
        used[instance].extend(v for v in start if v not in used[instance])

    output = Path(output).resolve()
    output.parent.mkdir(parents=True, exist_ok=True)
    output.unlink(missing_ok=True)
    with SSP(output, mode="w") as ssp:
        for fmu in fmus.values():
            ssp.add_resource(fmu)
        with ssp.system_structure as ssd:
            ssd.name, ssd.version = name, "1.0"
            ssd.system = System(name=name)
            for instance in fmus:
                variables, units = described[instance]
                component = Component()
                component.name, component.source = instance, f"resources/{fmus[instance].name}"
                component.component_type, component.implementation = "application/x-fmu-sharedlibrary", "CoSimulation"
                # kinds from the FMU; no units on the connectors: pyssp-standard 0.9.1 writes the
                # SSD's Units after DefaultExperiment, against the schema's order
                component.connectors = [Connector(name=v, kind=variables[v].causality, type_=TypeReal(None))
                                        for v in used[instance]]
                if values.get(instance):
                    with SSV(ssp.ssp_resource_path / f"{instance}.ssv", mode="w") as ssv:
                        ssv.ssv_elem.name = instance
                        for variable, value in values[instance].items():
                            unit = variables[variable].type_.unit
                            if unit is None:
                                unit, base = CONTROLLER_UNITS[variable]
                                ssv.add_unit(unit, base)
                            else:
                                ssv.units.add_unit(units[unit])
                            ssv.add_parameter(variable, "Real", value=value, unit=unit)
                    component.parameter_bindings = [ParameterBinding(source=f"resources/{instance}.ssv")]
                ssd.system.elements.append(component)
            for source, out, target, in_ in wiring:
                ssd.add_connection(Connection(start_element=source, start_connector=out,
                                              end_element=target, end_connector=in_))
            ssc = ssd.namespaces["ssc"]
            # OpenModelica's system annotation (not in pyssp-standard): OMSimulator's SSD reader
            # takes the system's type from it (a weakly coupled, co-simulation system with its
            # fixed-step master) and refuses a system without it; the form OMSimulator's own
            # oms_export writes, matched by the literal prefix "oms"
            oms = etree.Element(etree.QName(ssc, "Annotation"), nsmap={"ssc": ssc, "oms": OMS_NAMESPACE},
                                type="org.openmodelica")
            information = etree.SubElement(etree.SubElement(oms, etree.QName(OMS_NAMESPACE, "Annotations")),
                                           etree.QName(OMS_NAMESPACE, "SimulationInformation"))
            etree.SubElement(information, etree.QName(OMS_NAMESPACE, "FixedStepMaster"), description="oms-ma",
                             stepSize=repr(step))
            ssd.system.annotations.add_annotation(Annotation(oms))
            experiment = DefaultExperiment()
            experiment.start_time, experiment.stop_time = 0.0, stop_time
            # OSP's step-size annotation (not in pyssp-standard): the osp prefix must be literally
            # "osp" and declared on ssc:Annotation, not on osp:Algorithm, whose every child libcosim
            # reads as an algorithm (an xmlns attribute there would be "Unknown algorithm")
            annotation = etree.Element(etree.QName(ssc, "Annotation"), nsmap={"ssc": ssc, "osp": OSP_NAMESPACE},
                                       type="com.opensimulationplatform")
            algorithm = etree.SubElement(annotation, etree.QName(OSP_NAMESPACE, "Algorithm"))
            etree.SubElement(algorithm, etree.QName(OSP_NAMESPACE, "FixedStepAlgorithm"), baseStepSize=repr(step))
            experiment.annotations.add_annotation(Annotation(annotation))
            ssd.default_experiment = experiment
    return output


def check_ssp(path: Path) -> list[str]:
    """What pyssp-standard checks of an .ssp: SystemStructure.ssd and every .ssv against the SSP
    schemas (raises ``xmlschema`` validation errors), the connections' semantics (kinds, one
    source per input, connectors present), and that every file the SSD names is in the archive.
    Returns the problems found (empty: none)."""
    from pyssp_standard import SSP

    with SSP(path, mode="r") as ssp:
        files = set(ssp.files_rel)
        with ssp.system_structure as ssd:
            ssd.__check_compliance__()
            problems = ssd.check_connections(connector_not_in_system=True)
            for component in ssd.system.elements:
                named = [component.source] + [b.source for b in component.parameter_bindings or []]
                problems += [f"{component.name}: {source} is not in the archive" for source in named
                             if source not in files]
        for ssv in ssp.ssv:
            with ssv:
                ssv.__check_compliance__()
    return problems


def run_ssp(ssp: Path, *, yaw: float = 0.05, stop_time: float = 8.0, step: float = 0.05, sample: float = 0.5,
            inertia: float = 1300.0, bandwidth: float = 1.6, damping: float = 0.9) -> list[tuple]:
    """Run an .ssp of :func:`write_ssp` in libcosim (its step size from the package); returns the
    script example's ``(time, yaw angle, attitude error angle)`` rows every ``sample`` s.  ``step``
    is what the package should say (checked at every sample) and the loop parameters what its
    start values should be (checked after the run)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    rows = run_execution(execution, yaw=yaw, stop_time=stop_time, step=step, sample=sample)
    for name, start in parameters(yaw=yaw, inertia=inertia, bandwidth=bandwidth, damping=damping).items():
        ref = variable_references(execution, name)
        got = observer.last_real_values(execution.slave_index_from_instance_name(name), [ref[v] for v in start])
        if got != list(start.values()):
            raise RuntimeError(f"libcosim did not apply the start values of {name}: {got} != {list(start.values())}")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = loop_options(__doc__.splitlines()[0])
    parser.add_argument("--ssp", help="where to keep AttitudeLoop.ssp (default: a temporary directory)")
    args = parser.parse_args(argv)
    from cmsr_fmu.fmu.build import build_fmu

    with tempfile.TemporaryDirectory() as tmp:
        cmsr = build_fmu(args.model, Path(tmp) / "CMSR.fmu")
        controller = build_controller(Path(tmp))
        ssp = write_ssp(cmsr, controller, Path(args.ssp or Path(tmp) / "AttitudeLoop.ssp"), yaw=args.yaw,
                        stop_time=args.stop_time, step=args.step)
        problems = check_ssp(ssp)
        if problems:
            raise SystemExit(f"{ssp}: " + "; ".join(problems))
        rows = run_ssp(ssp, yaw=args.yaw, stop_time=args.stop_time, step=args.step)
    print_rows(rows)
    if args.ssp:
        print(f"wrote {ssp}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
