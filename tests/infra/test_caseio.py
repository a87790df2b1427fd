"""Case-file validation: every bad input names its key."""

import enum
from dataclasses import dataclass, field

import pytest

from runtime.caseio import as_dict, build, load_toml, require
from runtime.errors import CaseError


class Collision(enum.Enum):
    BGK = "bgk"
    TRT = "trt"


@dataclass(frozen=True)
class Flow:
    tau: float
    collision: Collision = Collision.BGK
    shape: tuple[int, int, int] = (8, 8, 8)
    force: tuple[float, ...] = (0.0, 0.0, 0.0)
    label: str | None = None

    def __post_init__(self):
        require(self.tau > 0.5, "tau", f"must be > 1/2 for a positive viscosity, got {self.tau}")
        require(all(n > 0 for n in self.shape), "shape", f"must be positive, got {self.shape}")


@dataclass(frozen=True)
class Case:
    flow: Flow
    steps: int = 10
    verbose: bool = False
    extra: dict = field(default_factory=dict)


def test_valid_case_builds_with_defaults_and_enum():
    case = build(Case, {"flow": {"tau": 0.8, "collision": "trt"}}, "")
    assert case.flow.tau == 0.8 and case.flow.collision is Collision.TRT
    assert case.flow.shape == (8, 8, 8) and case.steps == 10
    assert as_dict(case)["flow"]["collision"] == "trt"


@pytest.mark.parametrize("data, message", [
    ({"flow": {"tau": 0.8, "tua": 1}}, "flow.tua: unknown key"),
    ({"flow": {}}, "flow.tau: missing required key"),
    ({}, "flow: missing required key"),
    ({"flow": {"tau": "big"}}, "flow.tau: expected a number"),
    ({"flow": {"tau": 0.5}}, "flow.tau: must be > 1/2"),
    ({"flow": {"tau": 0.8, "shape": [8, -1, 8]}}, "flow.shape: must be positive"),
    ({"flow": {"tau": 0.8, "shape": [8, 8]}}, "flow.shape: expected 3 values"),
    ({"flow": {"tau": 0.8, "collision": "mrt"}}, "flow.collision: 'mrt' is not one of"),
    ({"flow": {"tau": 0.8}, "steps": 1.5}, "steps: expected an integer"),
    ({"flow": {"tau": 0.8}, "verbose": 1}, "verbose: expected true or false"),
])
def test_bad_input_names_the_key(data, message):
    with pytest.raises(CaseError) as info:
        build(Case, data, "")
    assert str(info.value).startswith(message), str(info.value)


def test_load_toml_errors(tmp_path):
    with pytest.raises(CaseError, match="not found"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[flow\ntau = 1\n")
    with pytest.raises(CaseError, match="not valid TOML"):
        load_toml(bad)


@pytest.mark.parametrize("value, ok", [(2, 2), (2.0, 2), (2.5, None), ("2", None),
                                       (True, None), (float("inf"), None)])
def test_integer_keys_take_exact_integers_only(value, ok):
    """2.0 is the integer 2; 2.5, "2", true and inf are refused naming the key, never
    truncated."""
    if ok is None:
        with pytest.raises(CaseError, match=r"^steps: expected an integer, got"):
            build(Case, {"flow": {"tau": 0.8}, "steps": value}, "")
    else:
        case = build(Case, {"flow": {"tau": 0.8}, "steps": value}, "")
        assert case.steps == ok and type(case.steps) is int


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_numbers_are_refused(value):
    with pytest.raises(CaseError, match=r"^flow\.tau: expected a finite number"):
        build(Case, {"flow": {"tau": value}}, "")


def test_take_checks_an_adapter_key_and_removes_it():
    from runtime.caseio import take

    table = {"output_every": 3.0, "G_s": 1.0}
    assert take(table, "output_every", int, 0, "membrane") == 3 and table == {"G_s": 1.0}
    assert take(table, "diagnostics_every", int, 1, "membrane") == 1
    with pytest.raises(CaseError, match=r"^membrane\.every: expected an integer, got 'x'"):
        take({"every": "x"}, "every", int, 1, "membrane")
