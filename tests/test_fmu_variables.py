"""The FMU variable table (cmsr_fmu/variables.py) against the config schema, the output names
and the committed docs/variables.md; the model description generated from it."""

from __future__ import annotations

from pathlib import Path
from xml.etree.ElementTree import tostring

import pytest

from cmsr_fmu import config, variables
from cmsr_fmu.fmu import model_description
from cmsr_fmu.fmu.slave import CMSRSlave
from cmsr_fmu.outputs import output_names

from .conftest import MODELS

DOCS = Path(__file__).resolve().parent.parent / "docs" / "variables.md"
MODEL_FILES = sorted(MODELS.glob("*.toml"))


@pytest.fixture(params=MODEL_FILES, ids=lambda p: p.stem)
def model(request) -> Path:
    return request.param


@pytest.fixture
def cfg(model):
    return config.load(model)


def test_docs_variables_md_is_generated_from_the_paper_case():
    cfg = config.load(MODELS / "paper_case.toml")
    assert DOCS.read_text() == variables.markdown(cfg, variables.DOCS_MODEL), (
        "docs/variables.md is stale: python -m cmsr_fmu.variables models/paper_case.toml --output docs/variables.md")


def test_names_unique_and_every_unit_defined(cfg):
    rows = variables.table(cfg)
    names = [v.name for v in rows]
    assert len(names) == len(set(names))
    assert all(v.unit in variables.UNITS and v.description for v in rows)


def test_inputs_are_every_cable_tension_and_the_base_wrench(cfg):
    inputs = [v for v in variables.table(cfg) if v.causality == "input"]
    tensions = [f"arm[{i}].cable[{j}].tension" for i in range(1, cfg.arm.count + 1)
                for j in range(1, cfg.cables_per_arm + 1)]
    wrench = [f"base.{w}.{c}" for w in ("force", "torque") for c in "xyz"]
    assert [v.name for v in inputs] == tensions + wrench
    assert all(v.variability == "continuous" and v.start == 0.0 for v in inputs)
    assert {v.unit for v in inputs if v.source == "base_torque"} == {"N.m"}


def test_outputs_are_the_simulation_outputs_in_order(cfg):
    outputs = [v for v in variables.table(cfg) if v.causality == "output"]
    assert [v.name for v in outputs] == output_names(cfg)
    assert [v.index[0] for v in outputs] == list(range(len(outputs)))
    units = {v.name: v.unit for v in outputs}
    assert units["base.angular_velocity.x"] == "rad/s"
    assert units["energy.total"] == "J"
    assert units["momentum.angular.z"] == "N.m.s"


def test_every_output_has_a_unit_and_a_description(cfg):
    from cmsr_fmu.outputs import output_table

    table = output_table(cfg)
    assert len({o.name for o in table}) == len(table)
    assert all(o.unit and o.description and "{" not in o.description for o in table)


def test_parameters_are_the_numeric_config_leaves_under_their_dotted_keys(cfg):
    params = {v.name: v for v in variables.table(cfg) if v.causality == "parameter"}
    leaves = {key: (value, f) for key, value, f in config.iter_parameters(cfg)}
    for name, v in params.items():
        value, f = leaves[v.source]
        assert v.unit == (f.metadata["unit"] or "1")
        assert v.start == (value[v.index[0]] if v.index else value)
        assert name == v.source + (f".{'xyz'[v.index[0]]}" if v.index else "")
    for key in ("arm.backbone.E", "arm.backbone.nu", "array.E", "arm.module_length", "arm.backbone.diameter",
                "arm.routing_radius", "array.length", "array.thickness", "base.mass", "base.inertia.x",
                "arm.tip.mass", "array.damping_ratio", "arm.initial_tip_velocity.z", "base.initial_velocity.x",
                "solver.step", "solver.rho_inf", "solver.tolerance"):
        assert key in params, key
    assert all(v.variability == "fixed" and v.initial == "exact" for v in params.values())


def test_structural_settings_stay_in_the_model_file(cfg):
    only = {key for key, _, _ in variables.model_file_only(cfg)}
    assert {"arm.count", "arm.modules", "arm.cables_per_module", "array.count", "base.fixed", "inputs.tensions",
            "solver.max_iterations", "name"} <= only
    params = {v.source for v in variables.table(cfg) if v.causality == "parameter"}
    assert not only & params
    assert only | params == {key for key, _, _ in config.iter_parameters(cfg)}


def test_model_description_has_units_exact_starts_and_initial_unknowns(model, cfg):
    slave = CMSRSlave(instance_name="xml", model_file=model)
    root = slave.to_xml()
    rows = variables.table(cfg)
    assert {u.get("name") for u in root.find("UnitDefinitions")} == {v.unit for v in rows if v.type == "Real"}
    scalars = root.find("ModelVariables").findall("ScalarVariable")
    for node, v in zip(scalars, rows, strict=True):
        (typed,) = list(node)
        assert typed.tag == v.type
        assert typed.get("unit") == (v.unit if v.type == "Real" else None)
        assert (typed.get("start") is None) == (v.start is None)
        if v.start is not None:
            assert float(typed.get("start")) == v.start
        for bound in ("min", "max"):
            assert typed.get(bound) == (None if getattr(v, bound) is None else repr(getattr(v, bound)))
    structure = root.find("ModelStructure")
    outputs = [str(i + 1) for i, v in enumerate(rows) if v.causality == "output"]
    assert [u.get("index") for u in structure.find("Outputs")] == outputs
    assert all(u.get("dependencies") == "" for u in structure.find("Outputs"))  # no direct feedthrough
    assert [u.get("index") for u in structure.find("InitialUnknowns")] == outputs
    # at initialization: the parameters (and, starting from the equilibrium, the tensions), no other input
    knowns = [str(i + 1) for i, v in enumerate(rows) if v.causality == "parameter"
              or (cfg.simulation.initial_equilibrium and v.source == "tensions")]
    assert knowns and all(u.get("dependencies").split() == knowns for u in structure.find("InitialUnknowns"))
    tags = [child.tag for child in root]
    assert tags == sorted(tags, key=model_description._ORDER.index)
    assert b"CoSimulation" in tostring(root)


def test_initial_unknowns_depend_on_the_tensions_only_from_an_equilibrium(cfg):
    """``simulation.initial_equilibrium`` starts from the equilibrium under the tension inputs: then,
    and only then, the initial outputs depend on them (never on the base force and torque)."""
    rows = variables.table(cfg)
    parameters = [vr for vr, v in enumerate(rows) if v.causality == "parameter"]
    tensions = [vr for vr, v in enumerate(rows) if v.source == "tensions"]
    assert model_description.initial_dependencies(rows) == parameters
    assert model_description.initial_dependencies(rows, equilibrium=True) == sorted(tensions + parameters)
    for structure, first, tags in ((model_description.model_structure(rows, True), 1, ("Unknown",)),
                                   (model_description.model_structure_fmi3(rows, True), 0, ("InitialUnknown",))):
        initial = [u for u in structure.iter() if u.tag in tags and u.get("dependencies")]
        expected = [str(vr + first) for vr in sorted(tensions + parameters)]
        assert initial and all(u.get("dependencies").split() == expected for u in initial)


def test_the_built_fmu_declares_the_structure_fmpy_reads(model):
    """FMPy's reading of a built FMU: every output without direct feedthrough (``dependencies=""``,
    FMPy's ``[]``; absent would be ``None``: every input), every initial unknown on the parameters
    alone (the model files start from their configuration, not an equilibrium)."""
    from fmpy import read_model_description

    from .test_fmu_support import built_fmu

    md = read_model_description(str(built_fmu(model)))
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    parameters = [v for v in md.modelVariables if v.causality == "parameter"]
    assert [u.variable for u in md.outputs] == outputs and all(u.dependencies == [] for u in md.outputs)
    assert [u.variable for u in md.initialUnknowns] == outputs
    assert all(u.dependencies == parameters for u in md.initialUnknowns)


def test_counts_are_integers_and_engineers_units_are_display_units(model):
    from fmpy import read_model_description

    from .test_fmu_support import built_fmu

    md = read_model_description(str(built_fmu(model)))  # FMPy's own parser and schema check
    by_name = {v.name: v for v in md.modelVariables}
    iterations = by_name["solver.iterations"]
    assert (iterations.type, iterations.variability) == ("Integer", "discrete")
    assert all(v.type == "Real" for v in md.modelVariables if v.name != "solver.iterations")
    units = {u.name: {d.name: d.factor for d in u.displayUnits} for u in md.unitDefinitions}
    assert units["Pa"] == {"MPa": 1e-6}
    assert units["rad/s"] == {"deg/s": pytest.approx(57.29577951308232, rel=1e-15)}
    assert units["m"] == {"mm": 1000.0}
    assert by_name["arm.backbone.E"].displayUnit == "MPa"
    assert by_name["arm[1].tip.position.x"].displayUnit == "mm"
    assert by_name["arm.module_length"].displayUnit is None  # geometry parameters stay in m


def test_parameter_ranges_are_those_of_the_validity_rules(cfg):
    """Just outside a parameter's [min, max] the model file is refused naming the key; the range
    is the tightest closed one (an end itself is accepted or excluded by a strict rule)."""
    bounded = [v for v in variables.table(cfg) if v.causality == "parameter" and (v.min, v.max) != (None, None)]
    assert {"arm.backbone.E", "array.nu", "solver.rho_inf", "base.mass", "arm.disk.inertia_axial"} <= {
        v.name for v in bounded}
    data = config.to_dict(cfg)
    for v in bounded:
        for end, outside in ((v.min, -1.0), (v.max, 1.0)):
            if end is None:
                continue
            value = end + outside * 1e-6 * max(1.0, abs(end))
            if v.index:  # one component of a 3-vector
                value = tuple(value if k == v.index[0] else x for k, x in enumerate(getattr_dotted(cfg, v.source)))
            with pytest.raises(config.ConfigError, match=v.source.replace(".", r"\.")):
                config.from_dict(data, {v.source: value})
    unbounded = {v.name for v in variables.table(cfg) if v.causality == "parameter"} - {v.name for v in bounded}
    assert "arm.root_x" in unbounded  # a position: any value


def getattr_dotted(obj, key: str):
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def test_markdown_lists_every_variable(cfg):
    text = variables.markdown(cfg, f"models/{cfg.name}.toml")
    for v in variables.table(cfg):
        assert f"`{v.name}`" in text
