"""Model files: loading, dotted overrides and every validation rule (issue: config)."""

import math
from pathlib import Path

import pytest

from cmsr_fmu import config
from cmsr_fmu.config import ConfigError

MODELS = Path(__file__).resolve().parent.parent / "models"


@pytest.mark.parametrize("name", ["paper_case.toml", "cantilever_arm.toml"])
def test_shipped_models_load(name):
    cfg = config.load(MODELS / name)
    assert cfg.name == name.removesuffix(".toml")


def test_every_field_has_unit_and_meaning():
    for key, _, f in config.iter_parameters():
        assert "unit" in f.metadata and f.metadata["doc"], key


def test_dotted_override_and_round_trip():
    cfg = config.load(MODELS / "paper_case.toml", ["arm.backbone.E=120e6", "arm.initial_velocity_pattern=opposite"])
    assert cfg.arm.backbone.E == 120e6 and cfg.arm.initial_velocity_pattern == "opposite"
    assert config.from_dict(config.to_dict(cfg)) == cfg
    assert config.with_overrides(cfg, {"solver.step": 0.01}).solver.step == 0.01


def test_frozen():
    cfg = config.ModelConfig()
    with pytest.raises(AttributeError):
        cfg.arm.count = 3  # type: ignore[misc]


BAD = [  # (override, words the message must contain)
    ({"arm.backbone.E": -1.0}, ["arm.backbone.E", "-1.0", "> 0"]),
    ({"array.E": 0.0}, ["array.E", "> 0"]),
    ({"arm.backbone.nu": 0.5}, ["arm.backbone.nu", "(-1, 0.5)"]),
    ({"array.nu": -1.0}, ["array.nu", "(-1, 0.5)"]),
    ({"arm.module_length": 0.0}, ["arm.module_length", "> 0"]),
    ({"array.length": -5.0}, ["array.length", "> 0"]),
    ({"arm.backbone.diameter": 0.0}, ["arm.backbone.diameter", "> 0"]),
    ({"base.mass": 0.0}, ["base.mass", "> 0"]),
    ({"arm.disk.mass": -0.5}, ["arm.disk.mass", "> 0"]),
    ({"arm.elements_per_interval": 0}, ["arm.elements_per_interval", "between 1 and"]),
    ({"array.elements_span": 0}, ["array.elements_span", "between 1 and"]),
    ({"arm.routing_radius": 0.1}, ["arm.routing_radius", "inside the disk"]),
    ({"arm.routing_radius": 0.01}, ["arm.routing_radius", "outside the backbone"]),
    ({"array.damping_ratio": -0.1}, ["array.damping_ratio", ">= 0"]),
    ({"solver.step": 0.0}, ["solver.step", "> 0"]),
    ({"solver.rho_inf": 1.5}, ["solver.rho_inf", "[0, 1]"]),
    ({"solver.tolerance": 0.0}, ["solver.tolerance", "> 0"]),
    ({"base.inertia": [1.0, 1.0, 3.0]}, ["base.inertia", "triangle"]),
    ({"base.inertia": [0.0, 1.0, 1.0]}, ["base.inertia", "> 0"]),
    ({"arm.disk.inertia_axial": 1.0}, ["arm.disk.inertia_axial", "triangle"]),
    ({"arm.count": 1.5}, ["arm.count", "integer"]),
    ({"arm.backbone.E": "stiff"}, ["arm.backbone.E", "number"]),
    ({"arm.backbone.E": math.inf}, ["arm.backbone.E", "finite"]),
    ({"base.fixed": 1}, ["base.fixed", "true or false"]),
    ({"arm.initial_tip_velocity": [0.0, 1.0]}, ["arm.initial_tip_velocity", "3 numbers"]),
    ({"arm.initial_velocity_pattern": "sideways"}, ["arm.initial_velocity_pattern", "same, opposite"]),
    ({"arm.backbone.youngs": 1.0}, ["arm.backbone.youngs", "unknown key"]),
    ({"inputs.tensions": [[1.0, -2.0]]}, ["inputs.tensions", "expected 2 rows"]),
]


@pytest.mark.parametrize(("override", "words"), BAD, ids=[next(iter(o)) for o, _ in BAD])
def test_bad_values_are_rejected_with_the_key_named(override, words):
    with pytest.raises(ConfigError) as exc:
        config.load(MODELS / "paper_case.toml", override)
    text = str(exc.value)
    for w in words:
        assert w in text, (w, text)


def test_negative_tension_in_model_file_rejected():
    row = [0.0] * 8
    with pytest.raises(ConfigError, match=r"inputs.tensions\[1\]\[3\] = -1.0.*cannot push"):
        config.load(MODELS / "paper_case.toml", {"inputs.tensions": [row, row[:3] + [-1.0] + row[4:]]})


def test_unknown_section_and_bad_toml(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("[wheels]\ncount = 4\n")
    with pytest.raises(ConfigError, match="wheels: unknown key"):
        config.load(p)
    p.write_text("[arm\ncount = 4\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(p)
    with pytest.raises(ConfigError, match="not found"):
        config.load(tmp_path / "missing.toml")


def test_override_syntax_error():
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        config.parse_override("arm.backbone.E")


def test_to_toml_writes_a_model_file_that_loads_back_exactly(tmp_path):
    for name in ("paper_case.toml", "cantilever_arm.toml"):
        cfg = config.load(MODELS / name, {"inputs.tensions": [[1.5] * 8, [0.0] * 8]} if name == "paper_case.toml"
                          else {"arm.backbone.E": 1.0e8 / 3})
        path = tmp_path / name
        path.write_text(config.to_toml(cfg))
        assert config.load(path) == cfg
