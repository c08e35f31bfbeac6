"""Every scenario's config fields: declared, valid by default, refused out of range, listed by the CLI."""

import dataclasses
import json
import math

import pytest

from manipercept.cli import main
from manipercept.core.config import ConfigField, apply_overrides, config_fields, validate
from manipercept.errors import InputError
from manipercept.experiments import registry
from manipercept.experiments.base import run

EXPERIMENTS = registry()
SCENARIOS = list(EXPERIMENTS)


def bad_values(field: ConfigField) -> list[str]:
    """``--set`` texts that the field's declaration refuses: wrong type, NaN, infinities, out of range."""
    kind = field.type.removesuffix(" | None")
    if field.choices:
        return ["banana"] if kind == "choice" else ['["banana"]', "1"]
    if kind == "bool":
        return ["2", "maybe", "[true]"]
    if kind == "str":
        return []
    if kind.startswith("dict"):
        return ["[1]", "red", '{"red": "x"}']
    if kind.startswith("tuple"):
        if kind == "tuple[str, ...]":
            return ["[1]", '{"a": 1}']
        sample = list(field.default or [0.5] * (kind.count(",") + 1))
        values = ["0.5", "[NaN]" if "..." in kind else json.dumps([*sample, sample[0]]), '["x"]']
        if field.minimum is not None:
            values.append(json.dumps([field.minimum - 1] * len(sample)))
        if field.maximum is not None and field.maximum != math.inf:
            values.append(json.dumps([field.maximum + 1] * len(sample)))
        return values
    values = ["x", "[1]", "true", "nan"]
    values += ["-inf"] if field.maximum == math.inf else ["inf", "1e999"]
    if kind == "int":
        values.append("1.5")
    if field.minimum is not None:
        values.append(repr(field.minimum - 1))
    if field.maximum is not None and field.maximum != math.inf:
        values.append(repr(field.maximum + 1))
    return values


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_default_config_of_every_scenario_is_valid(name):
    experiment = EXPERIMENTS[name]
    validate(experiment.default_config())
    validate(experiment.resolve_config(experiment.default_config()))
    assert apply_overrides(experiment.default_config(), []) == experiment.default_config()


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_count_and_size_declares_a_range(name):
    fields = config_fields(EXPERIMENTS[name].default_config())
    undeclared = [f.key for f in fields if f.type in ("int", "tuple[int, int]") and f.minimum is None]
    assert undeclared == []
    # Ranges hold their defaults (a default outside its range would fail validate too).
    for f in fields:
        if f.type in ("int", "float") and f.minimum is not None:
            assert f.minimum <= f.default <= (math.inf if f.maximum is None else f.maximum), f.key


@pytest.mark.parametrize("name", SCENARIOS)
def test_an_override_outside_any_field_s_declaration_is_an_input_error_naming_the_key(name):
    experiment = EXPERIMENTS[name]
    default = experiment.default_config()
    cases = accepted = 0
    for field in config_fields(default):
        for text in bad_values(field):
            cases += 1
            try:
                apply_overrides(default, [f"{field.key}={text}"], experiment.derived_keys)
            except InputError as error:
                assert error.source.startswith(f"--set {field.key}"), (field.key, text, error.source)
                assert "\n" not in str(error)
            else:
                accepted += 1
                print("accepted:", field.key, text)
    assert accepted == 0 and cases > 5 * len(config_fields(default))


@pytest.mark.parametrize(("name", "overrides", "message"), [
    ("tabletop", ["scene.num_objects_min=6"],
     "--set scene.num_objects_min, scene.num_objects_max: num_objects_min (6) must not exceed num_objects_max (5)"),
    ("tabletop", ["scene.area=[0.5, 0.1]"], "--set scene.area, scene.table_half_extents: the drop area (0.5, 0.1) "
                                            "must lie on the table (0.4, 0.3) (both half extents)"),
    ("rail-block", ["scene.near_m=4"], "--set scene.near_m, scene.far_m: near_m (4.0) must not exceed far_m (3.0)"),
    ("rail-block", ["depth_noise.edge_dropout_prob=0.9"], "--set depth_noise.edge_dropout_prob, "
     "depth_noise.flying_pixel_prob: edge_dropout_prob + flying_pixel_prob (0.9 + 0.2) must be at most 1"),
    ("rail-block", ["pipeline.tracker.label_gates=cylinder:wide"], "--set pipeline.tracker.label_gates: "
     "item 'cylinder:wide': expected 'label:metres', metres finite and >= 0"),
    ("conveyor-stereo", ["scene.sensor_height=0.04"], "--set scene.sensor_height, scene.cube_edges: sensor_height "
     "(0.04) must lie below the smallest cube's top (cube_edges (0.03, 0.05))"),
    ("conveyor-stereo", ["pipeline.locate.sgbm.block_size=4"],
     "--set pipeline.locate.sgbm.block_size: block_size must be odd, got 4"),
    ("conveyor-stereo", ['pipeline.palette={"red": [1, 0, 0], "pink": [1, 0.5, 0.5]}'], "--set pipeline.palette, "
     "scene.bins: every class of pipeline.palette needs a bin in scene.bins, got red, pink and red, green, blue"),
    ("pellet-bin", ["scene.pellet_height=[0.02, 0.01]"],
     "--set scene.pellet_height: pellet_height is (min, max): 0.02 must not exceed 0.01"),
    ("pellet-bin", ["pipeline.toward_sensor=0,0,0.5"],
     "--set pipeline.toward_sensor: toward_sensor must be a unit vector, got (0.0, 0.0, 0.5)"),
])
def test_rules_between_fields_name_both_keys(name, overrides, message):
    experiment = EXPERIMENTS[name]
    with pytest.raises(InputError) as error:
        apply_overrides(experiment.default_config(), overrides, experiment.derived_keys)
    assert str(error.value) == message


def test_rules_see_the_final_values_of_all_overrides():
    config = apply_overrides(EXPERIMENTS["tabletop"].default_config(),
                             ["scene.num_objects_min=7", "scene.num_objects_max=9"])
    assert (config.scene.num_objects_min, config.scene.num_objects_max) == (7, 9)
    config = apply_overrides(EXPERIMENTS["conveyor-stereo"].default_config(),
                             ["scene.cube_edges=[0.06, 0.08]", "scene.sensor_height=0.04"])
    assert config.scene.sensor_height == 0.04


@pytest.mark.parametrize(("overrides", "message"), [
    (["scene.views=0"], "--set scene.views: expected a value in [1, 64], got 0"),
    (["scene.width=-640"], "--set scene.width: expected a value in [16, 8192], got -640"),
    (["scene.fov_y_deg=nan"], "--set scene.fov_y_deg: expected a finite number, got nan"),
    (["scene.area=0.3"], "--set scene.area: expected a list (tuple[float, float]), got 0.3"),
    (["pipeline.centroid_method=banana"], "--set pipeline.centroid_method: expected one of mean, obb, got 'banana'"),
])
def test_eval_refuses_a_bad_override_before_it_creates_the_run_folder(tmp_path, capsys, overrides, message):
    out = tmp_path / "run"
    argv = ["eval", "tabletop", "--episodes", "1", "--no-record", "--out", str(out)]
    assert main([*argv, *(arg for override in overrides for arg in ("--set", override))]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.splitlines() == [f"manipercept: error: {message}"]
    assert not out.exists()


def test_run_validates_a_config_built_in_code_before_writing(tmp_path):
    experiment = EXPERIMENTS["tabletop"]
    default = experiment.default_config()
    config = dataclasses.replace(default, scene=dataclasses.replace(default.scene, views=0))
    with pytest.raises(InputError) as error:
        run(experiment, config, 1, 0, tmp_path / "run", record=False)
    assert str(error.value) == "config scene.views: expected a value in [1, 64], got 0"
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("name", SCENARIOS)
def test_print_config_is_still_json_and_fields_lists_every_key(capsys, name):
    override = {"pellet-bin": "policy.min_confidence=0.5", "turntable-occlusion": "pipeline.ba_points=300"}
    assert main(["eval", name, "--print-config", "--set", override.get(name, "oracle.miss_probability=0.5")]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert isinstance(printed, dict) and "scene" in printed
    assert main(["eval", name, "--fields"]) == 0
    lines = capsys.readouterr().out.splitlines()
    fields = config_fields(EXPERIMENTS[name].default_config())
    assert lines[0].split() == ["key", "type", "default", "allowed"] and len(lines) == len(fields) + 1
    assert [line.split()[0] for line in lines[1:]] == [f.key for f in fields]


def test_fields_shows_type_default_range_choices_and_derived_keys(capsys):
    assert main(["eval", "tabletop", "--print-config", "--fields", "--set", "scene.views=7"]) == 0
    rows = {line.split()[0]: line.split(maxsplit=3)[1:] for line in capsys.readouterr().out.splitlines()[1:]}
    assert rows["scene.views"] == ["int", "7", "in [1, 64]"]
    assert rows["pipeline.centroid_method"] == ["choice", '"obb"', "one of mean, obb"]
    assert rows["scene.area"][0] == "tuple[float," and rows["scene.background_walls"][-1].endswith("true or false")
    assert main(["eval", "pellet-bin", "--fields"]) == 0
    rows = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[1:]}
    assert rows["pipeline.bin_geometry.floor_z"].endswith("cannot be set")
    assert "derived from scene." in rows["disturbance.grow_px"]
