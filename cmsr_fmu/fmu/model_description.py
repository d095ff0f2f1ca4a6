"""What pythonfmu 0.7 leaves out of ``modelDescription.xml``, added from the variable table.

pythonfmu's ``Real`` has no unit and writes start values with 16 significant digits, and its
``ModelStructure`` lists the outputs but no ``InitialUnknowns`` (so ``fmpy validate`` fails for
calculated outputs).  :func:`decorate` fixes the element tree its ``to_xml`` returns:

- ``UnitDefinitions`` for every unit used, and a ``unit`` on every ``Real``;
- start values written with ``repr`` (round-trips every double exactly), ``min`` where the
  table gives one;
- ``ModelStructure``: ``Outputs`` with ``dependencies=""`` (no direct feedthrough: an input acts
  only through the next ``fmi2DoStep``, so masters see no algebraic loop) and
  ``InitialUnknowns`` listing every output (depending on all knowns).
"""

from __future__ import annotations

from collections.abc import Sequence
from xml.etree.ElementTree import Element, SubElement

from ..variables import UNITS, Variable

# FMI 2.0 schema order of the children of fmiModelDescription
_ORDER = ("ModelExchange", "CoSimulation", "UnitDefinitions", "TypeDefinitions", "LogCategories",
          "DefaultExperiment", "VendorAnnotations", "ModelVariables", "ModelStructure")


def unit_definitions(units: Sequence[str]) -> Element:
    node = Element("UnitDefinitions")
    for name in units:
        unit = SubElement(node, "Unit", {"name": name})
        SubElement(unit, "BaseUnit", {k: str(v) for k, v in UNITS[name].items()})
    return node


def model_structure(table: Sequence[Variable]) -> Element:
    node = Element("ModelStructure")
    outputs = [str(vr + 1) for vr, v in enumerate(table) if v.causality == "output"]
    if outputs:
        out_node = SubElement(node, "Outputs")
        for index in outputs:
            SubElement(out_node, "Unknown", {"index": index, "dependencies": ""})
        init_node = SubElement(node, "InitialUnknowns")
        for index in outputs:
            SubElement(init_node, "Unknown", {"index": index})
    return node


def decorate(root: Element, table: Sequence[Variable]) -> Element:
    """Add units, exact start values and a complete ModelStructure to pythonfmu's tree
    (``ModelVariables`` in table order, value reference = table position)."""
    variables = root.find("ModelVariables")
    scalars = variables.findall("ScalarVariable")
    if len(scalars) != len(table):
        raise ValueError(f"model description has {len(scalars)} variables, the table {len(table)}")
    for node, var in zip(scalars, table, strict=True):
        if node.get("name") != var.name:
            raise ValueError(f"variable order differs: {node.get('name')!r} vs {var.name!r}")
        real = node.find("Real")
        real.set("unit", var.unit)
        if var.start is not None:
            real.set("start", repr(float(var.start)))
        if var.min is not None:
            real.set("min", repr(float(var.min)))
    for old in root.findall("UnitDefinitions") + root.findall("ModelStructure"):
        root.remove(old)
    used = list(dict.fromkeys(v.unit for v in table))
    _insert(root, unit_definitions(used))
    _insert(root, model_structure(table))
    return root


def _insert(root: Element, child: Element) -> None:
    """Insert ``child`` at its schema position among ``root``'s children."""
    rank = _ORDER.index(child.tag)
    position = len(root)
    for i, existing in enumerate(root):
        if existing.tag in _ORDER and _ORDER.index(existing.tag) > rank:
            position = i
            break
    root.insert(position, child)
