import math

import pytest

from cisopt.errors import CisoptError, InvalidParameterError
from cisopt.model import VSCParams


def test_defaults_are_the_papers_table():
    p = VSCParams()
    # Table I of the paper.
    assert (p.Vdc, p.f_sw, p.f_s, p.f0) == (500.0, 10e3, 10e3, 50.0)
    assert (p.Lf, p.Lg, p.v_base) == (3e-3, 20e-3, 110.0)
    assert (p.kp_i, p.ki_i, p.kp_pll, p.ki_pll) == (13.09, 3426.0, 5.63, 2591.0)
    assert math.isclose(p.Td, 1.5e-4)
    assert math.isclose(p.w0, 2 * math.pi * 50)


@pytest.mark.parametrize(
    "field,value,needle",
    [
        ("Lf", -1e-3, "Lf must be a finite number > 0"),
        ("Lg", float("nan"), "Lg must be a finite number >= 0"),
        ("f0", 0.0, "f0 must be a finite number > 0"),
        ("pade_order", 7, "pade_order must be an integer in [0, 4]"),
        ("feedforward", "idael", "did you mean 'ideal'"),
        ("pll_input", "volt", "did you mean 'volts'"),
    ],
)
def test_bad_values_name_field_and_range(field, value, needle):
    with pytest.raises(InvalidParameterError) as exc:
        VSCParams().replace(**{field: value})
    assert needle in str(exc.value)
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, CisoptError)


def test_unknown_name_suggests_nearest():
    with pytest.raises(InvalidParameterError, match="did you mean 'Lg'"):
        VSCParams().replace(Lgg=0.01)


def test_overrides_are_typed():
    p = VSCParams().with_overrides(
        ["Lg=0.01", "pade_order=1", "decoupling=false", "feedforward=filtered"]
    )
    assert p.Lg == 0.01 and p.pade_order == 1 and p.decoupling is False
    assert p.feedforward == "filtered"
    with pytest.raises(InvalidParameterError, match="NAME=VALUE"):
        VSCParams().with_overrides(["Lg"])
    with pytest.raises(InvalidParameterError, match="kp_pll must be a number"):
        VSCParams().with_overrides(["kp_pll=fast"])


def test_round_trip_dict():
    p = VSCParams(Lg=0.015, pll_input="normalized")
    assert VSCParams.from_dict(p.to_dict()) == p
