from dataclasses import dataclass, field

import pytest

from manipercept.core.config import apply_overrides, to_dict, valid_keys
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
