"""What pythonfmu 0.7 and pythonfmu3 leave out of ``modelDescription.xml``, added from the variable table.

pythonfmu's ``Real`` has no unit and writes start values with 16 significant digits, and its
``ModelStructure`` lists the outputs but no ``InitialUnknowns`` (so ``fmpy validate`` fails for
calculated outputs).  :func:`decorate` fixes the element tree its ``to_xml`` returns:

- ``UnitDefinitions`` for every unit used (with its ``DisplayUnit``s), a ``unit`` on every
  ``Real`` and a ``displayUnit`` where the table gives one (mm, deg/s, MPa);
- start values written with ``repr`` (round-trips every double exactly), ``min``/``max`` where
  the table gives them (the ranges of the model file's validity rules);
- ``ModelStructure``: ``Outputs`` with ``dependencies=""`` (no direct feedthrough: an input acts
  only through the next ``fmi2DoStep``) and ``InitialUnknowns`` listing every output with the
  knowns it depends on in initialization mode (:func:`initial_dependencies`): the parameters,
  not the inputs (the tension inputs too where the model file starts from the equilibrium under
  them).  Masters build their dependency graphs from both: OMSimulator, with CMSR.fmu and a
  controller wired in a loop, reports an algebraic loop from ``InitialUnknowns`` without
  ``dependencies`` (= every known, the inputs included) as it does from ``Outputs``.

:func:`decorate_fmi3` does the same for pythonfmu3's FMI 3.0 tree (typed elements ``Float64`` /
``Int32`` directly under ``ModelVariables``; ``ModelStructure`` of ``Output`` and
``InitialUnknown`` elements by ``valueReference``).
"""

from __future__ import annotations

from collections.abc import Sequence
from xml.etree.ElementTree import Element, SubElement

from ..variables import DISPLAY_FACTORS, UNITS, Variable

# schema order of the children of fmiModelDescription: FMI 2.0, FMI 3.0
_ORDER = ("ModelExchange", "CoSimulation", "UnitDefinitions", "TypeDefinitions", "LogCategories",
          "DefaultExperiment", "VendorAnnotations", "ModelVariables", "ModelStructure")
_ORDER_FMI3 = ("ModelExchange", "CoSimulation", "ScheduledExecution", "UnitDefinitions", "TypeDefinitions",
               "LogCategories", "DefaultExperiment", "ModelVariables", "ModelStructure", "Annotations")
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32"}  # variables.Variable.type -> FMI 3.0 element


def unit_definitions(table: Sequence[Variable]) -> Element:
    """Every unit of a Real in ``table``, with the display units its variables name."""
    node = Element("UnitDefinitions")
    reals = [v for v in table if v.type == "Real"]
    for name in dict.fromkeys(v.unit for v in reals):
        unit = SubElement(node, "Unit", {"name": name})
        SubElement(unit, "BaseUnit", {k: str(v) for k, v in UNITS[name].items()})
        for display in dict.fromkeys(v.display_unit for v in reals if v.unit == name and v.display_unit):
            SubElement(unit, "DisplayUnit", {"name": display, "factor": repr(DISPLAY_FACTORS[display])})
    return node


def initial_dependencies(table: Sequence[Variable], equilibrium: bool = False) -> list[int]:
    """Table positions of the knowns the outputs depend on in initialization mode: every parameter
    (the model is built from them on leaving initialization mode; a superset, as the solver
    settings do not move the initial outputs), and, with ``equilibrium`` (the model file's
    ``simulation.initial_equilibrium``: the start is the static equilibrium under the tensions),
    the tension inputs.  Otherwise no input: the start is the model file's configuration, and
    an input acts only through the next step."""
    return [vr for vr, v in enumerate(table)
            if v.causality == "parameter" or (equilibrium and v.causality == "input" and v.source == "tensions")]


def model_structure(table: Sequence[Variable], equilibrium: bool = False) -> Element:
    """FMI 2.0: outputs (without direct feedthrough) and initial unknowns (depending on
    :func:`initial_dependencies`) by 1-based index."""
    node = Element("ModelStructure")
    outputs = [str(vr + 1) for vr, v in enumerate(table) if v.causality == "output"]
    known = " ".join(str(vr + 1) for vr in initial_dependencies(table, equilibrium))
    if outputs:
        out_node = SubElement(node, "Outputs")
        for index in outputs:
            SubElement(out_node, "Unknown", {"index": index, "dependencies": ""})
        init_node = SubElement(node, "InitialUnknowns")
        for index in outputs:
            SubElement(init_node, "Unknown", {"index": index, "dependencies": known})
    return node


def model_structure_fmi3(table: Sequence[Variable], equilibrium: bool = False) -> Element:
    """FMI 3.0: the same structure by value reference (= table position)."""
    node = Element("ModelStructure")
    outputs = [str(vr) for vr, v in enumerate(table) if v.causality == "output"]
    known = " ".join(str(vr) for vr in initial_dependencies(table, equilibrium))
    for vr in outputs:
        SubElement(node, "Output", {"valueReference": vr, "dependencies": ""})
    for vr in outputs:
        SubElement(node, "InitialUnknown", {"valueReference": vr, "dependencies": known})
    return node


def _annotate(typed: Element, var: Variable) -> None:
    """Unit, display unit, exact start value and range of one typed variable element."""
    if var.type == "Real":
        typed.set("unit", var.unit)
        if var.display_unit:
            typed.set("displayUnit", var.display_unit)
    if var.start is not None:
        typed.set("start", repr(float(var.start)))
    for bound in ("min", "max"):
        if getattr(var, bound) is not None:
            typed.set(bound, repr(float(getattr(var, bound))))


def _check_order(names: Sequence[str], table: Sequence[Variable]) -> None:
    if len(names) != len(table):
        raise ValueError(f"model description has {len(names)} variables, the table {len(table)}")
    for name, var in zip(names, table, strict=True):
        if name != var.name:
            raise ValueError(f"variable order differs: {name!r} vs {var.name!r}")


def decorate(root: Element, table: Sequence[Variable], equilibrium: bool = False) -> Element:
    """Add units, exact start values and a complete ModelStructure to pythonfmu's FMI 2.0 tree
    (``ModelVariables`` in table order, value reference = table position); ``equilibrium``: the
    model starts from the equilibrium under the tension inputs (:func:`initial_dependencies`)."""
    scalars = root.find("ModelVariables").findall("ScalarVariable")
    _check_order([node.get("name") for node in scalars], table)
    for node, var in zip(scalars, table, strict=True):
        typed = node.find(var.type)
        if typed is None:
            raise ValueError(f"{var.name}: registered as another type than {var.type}")
        _annotate(typed, var)
    _replace(root, [unit_definitions(table), model_structure(table, equilibrium)], _ORDER)
    return root


def decorate_fmi3(root: Element, table: Sequence[Variable], equilibrium: bool = False) -> Element:
    """The same for pythonfmu3's FMI 3.0 tree; ``table`` lists every registered variable, the
    independent variable ``time`` included."""
    elements = list(root.find("ModelVariables"))
    _check_order([node.get("name") for node in elements], table)
    for typed, var in zip(elements, table, strict=True):
        if typed.tag != FMI3_TYPES[var.type]:
            raise ValueError(f"{var.name}: registered as {typed.tag}, not {FMI3_TYPES[var.type]}")
        _annotate(typed, var)
    _replace(root, [unit_definitions(table), model_structure_fmi3(table, equilibrium)], _ORDER_FMI3)
    return root


def _replace(root: Element, children: Sequence[Element], order: Sequence[str]) -> None:
    """Put ``children`` at their schema positions among ``root``'s children, replacing those of the same tag."""
    for child in children:
        for old in root.findall(child.tag):
            root.remove(old)
        rank = order.index(child.tag)
        position = len(root)
        for i, existing in enumerate(root):
            if existing.tag in order and order.index(existing.tag) > rank:
                position = i
                break
        root.insert(position, child)
