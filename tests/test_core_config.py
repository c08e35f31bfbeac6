import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

import pytest

from manipercept.core.config import (
    ConfigField,
    ConfigRule,
    Range,
    apply_overrides,
    config_fields,
    require_order,
    to_dict,
    valid_keys,
    validate,
)
from manipercept.errors import InputError


@dataclass(frozen=True)
class Inner:
    views: int = 3
    noise: bool = True
    size: tuple[float, float] = (0.1, 0.2)
    method: str = "obb"


@dataclass(frozen=True)
class Outer:
    scene: Inner = field(default_factory=Inner)
    rate: float = 15.0


def test_overrides_parse_each_type():
    config = apply_overrides(Outer(), ["scene.views=5", "scene.noise=false", "scene.size=0.3,0.4", "rate=7.5",
                                       "scene.method=mean"])
    assert config.scene == Inner(5, False, (0.3, 0.4), "mean") and config.rate == 7.5
    assert to_dict(config)["scene"]["views"] == 5


def test_unknown_key_names_the_valid_keys():
    with pytest.raises(InputError) as error:
        apply_overrides(Outer(), ["scene.colour=red"])
    assert "scene.views" in str(error.value) and "rate" in str(error.value)
    assert valid_keys(Outer()) == ["scene.views", "scene.noise", "scene.size", "scene.method", "rate"]


@pytest.mark.parametrize("override", ["scene.views=many", "scene.noise=maybe", "rate", "scene=1"])
def test_bad_values_are_input_errors(override):
    with pytest.raises(InputError):
        apply_overrides(Outer(), [override])


def test_a_derived_key_and_those_under_it_are_refused_naming_the_source():
    derived = {"scene": "the camera file"}
    for override in ("scene=1", "scene.views=5"):
        with pytest.raises(InputError) as error:
            apply_overrides(Outer(), [override], derived)
        assert error.value.source == f"--set {override.split('=')[0]}"
        assert "derived from the camera file" in error.value.problem and "\n" not in str(error.value)
    assert apply_overrides(Outer(), ["rate=1"], derived).rate == 1.0
    # A prefix of a name is not its parent.
    assert apply_overrides(Outer(), ["rate=2"], {"r": "x", "rat": "y"}).rate == 2.0


@dataclass(frozen=True)
class Declared:
    count: Annotated[int, Range(1, 64)] = 3
    sigma: Annotated[float, Range(0.0, 1.0)] = 0.5
    free: float = 2.0
    timeout: Annotated[float, Range(0.0, math.inf)] = math.inf
    method: Literal["mean", "obb"] = "obb"
    pair: Annotated[tuple[float, float], Range(0.0, 10.0)] = (1.0, 2.0)
    names: tuple[str, ...] = ("a",)
    colours: Annotated[dict[str, tuple[float, float, float]], Range(0.0, 1.0)] = field(
        default_factory=lambda: {"red": (1.0, 0.0, 0.0)})
    edge: Annotated[float | None, Range(0.001, 1.0)] = None
    low: int = 1
    high: int = 5

    def __post_init__(self) -> None:
        require_order(self, ("low", "high"), "pair")


@dataclass(frozen=True)
class Root:
    inner: Declared = field(default_factory=Declared)
    flag: bool = False


def error_of(overrides: list[str], config=None) -> InputError:
    with pytest.raises(InputError) as error:
        apply_overrides(config or Root(), overrides)
    assert "\n" not in str(error.value)
    return error.value


@pytest.mark.parametrize(("override", "source", "problem"), [
    ("inner.count=0", "inner.count", "expected a value in [1, 64], got 0"),
    ("inner.count=65", "inner.count", "expected a value in [1, 64], got 65"),
    ("inner.count=true", "inner.count", "expected an integer, got 'true'"),
    ("inner.count=2.5", "inner.count", "expected an integer, got '2.5'"),
    ("inner.count=[1,2]", "inner.count", "expected an integer, got '[1,2]'"),
    ("inner.sigma=nan", "inner.sigma", "expected a finite number, got nan"),
    ("inner.sigma=-0.1", "inner.sigma", "expected a value in [0, 1], got -0.1"),
    ("inner.free=inf", "inner.free", "expected a finite number, got inf"),
    ("inner.free=1e999", "inner.free", "expected a finite number, got inf"),
    ("inner.free=-inf", "inner.free", "expected a finite number, got -inf"),
    ("inner.timeout=-inf", "inner.timeout", "expected a finite number or inf, got -inf"),
    ("inner.timeout=nan", "inner.timeout", "expected a finite number or inf, got nan"),
    ("inner.method=banana", "inner.method", "expected one of mean, obb, got 'banana'"),
    ("inner.pair=0.5", "inner.pair", "expected a list (tuple[float, float]), got 0.5"),
    ("inner.pair=[1,2,3]", "inner.pair", "expected 2 items, got (1.0, 2.0, 3.0)"),
    ("inner.pair=[1,NaN]", "inner.pair[1]", "expected a finite number, got nan"),
    ("inner.pair=[true,1]", "inner.pair[0]", "expected a number, got True"),
    ("inner.pair=1,11", "inner.pair[1]", "expected a value in [0, 10], got 11.0"),
    ("inner.pair=[1,", "inner.pair[0]", "expected a number, got '[1'"),
    ("inner.names=[1]", "inner.names[0]", "expected a string, got 1"),
    ("inner.colours=red", "inner.colours", "expected a JSON object, got 'red'"),
    ('inner.colours={"red": [1, 0]}', "inner.colours['red']", "expected 3 items, got (1.0, 0.0)"),
    ('inner.colours={"red": [2, 0, 0]}', "inner.colours['red'][0]", "expected a value in [0, 1], got 2.0"),
    ("inner.edge=0", "inner.edge", "expected a value in [0.001, 1], got 0.0"),
    ("flag=2", "flag", "expected true or false, got '2'"),
])
def test_a_value_outside_its_declaration_names_the_key_the_value_and_what_is_allowed(override, source, problem):
    error = error_of([override])
    assert (error.source, error.problem) == (f"--set {source}", problem)


def test_declared_values_parse_and_convert():
    config = apply_overrides(Root(), ["inner.count=64", "inner.sigma=0", "inner.timeout=inf", "inner.method=mean",
                                      "inner.pair=[0, 10]", "inner.names=x,y", 'inner.colours={"g": [0, 1, 0]}',
                                      "inner.edge=0.05", "flag=yes"])
    assert config.inner == Declared(64, 0.0, 2.0, math.inf, "mean", (0.0, 10.0), ("x", "y"), {"g": (0.0, 1.0, 0.0)},
                                    0.05)
    assert isinstance(config.inner.sigma, float) and isinstance(config.inner.pair[0], float)
    assert apply_overrides(config, ["inner.edge=none"]).inner.edge is None


def test_rules_between_fields_see_the_final_values_and_name_both_keys():
    # Each dataclass is rebuilt once with all its overrides, so raising both bounds works in either order.
    for overrides in (["inner.low=7", "inner.high=9"], ["inner.high=9", "inner.low=7"]):
        assert (apply_overrides(Root(), overrides).inner.low, apply_overrides(Root(), overrides).inner.high) == (7, 9)
    # A later override of the same key wins.
    assert apply_overrides(Root(), ["inner.low=7", "inner.low=2"]).inner.low == 2
    error = error_of(["inner.low=6"])
    assert (error.source, error.problem) == ("--set inner.low, inner.high", "low (6) must not exceed high (5)")
    error = error_of(["inner.pair=[3, 2]"])
    assert (error.source, error.problem) == ("--set inner.pair", "pair is (min, max): 3.0 must not exceed 2.0")
    with pytest.raises(ConfigRule):
        Declared(low=6)


def test_validate_checks_a_config_built_in_code_and_names_its_origin():
    validate(Root())
    with pytest.raises(InputError) as error:
        validate(Root(Declared(count=0)))
    assert (error.value.source, error.value.problem) == ("config inner.count", "expected a value in [1, 64], got 0")
    with pytest.raises(InputError, match="expected an integer, got True"):
        validate(Root(Declared(count=True)))
    with pytest.raises(InputError, match="expected a number, got 'x'"):
        validate(Root(Declared(free="x")))


def test_config_fields_list_type_default_range_and_choices():
    fields = {f.key: f for f in config_fields(Root())}
    assert list(fields) == valid_keys(Root())
    assert fields["inner.count"] == ConfigField("inner.count", "int", 3, 1, 64, None)
    assert fields["inner.method"] == ConfigField("inner.method", "choice", "obb", None, None, ("mean", "obb"))
    assert fields["inner.edge"].type == "float | None" and fields["inner.pair"].type == "tuple[float, float]"
    assert fields["inner.colours"].type == "dict[str, tuple[float, float, float]]"
    assert fields["inner.timeout"].maximum == math.inf and fields["inner.free"].minimum is None
    assert [fields[key].allowed() for key in ("inner.count", "inner.free", "inner.method", "flag", "inner.names")] == [
        "in [1, 64]", "any finite number", "one of mean, obb", "true or false", "any text"]
