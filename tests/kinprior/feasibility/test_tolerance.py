"""The measured tolerance policy: position tolerance plus its own curvature gate."""

import pytest

from kinprior.core.errors import KinpriorInputError
from kinprior.feasibility.audit import audit
from kinprior.feasibility.tolerance import MEASURED, STRICT, ToleranceName, TolerancePolicy
from tests.helpers import circle

DT = 0.1


def test_curvature_below_the_policys_gate_is_forgiven_without_a_solve():
    slow = circle(2.0, 1.2, DT, 30)  # 0.5 1/m at 1.2 m/s: beyond a car's 0.3, judged above 0.6 m/s
    rep = audit(slow, DT, "vehicle", tolerance=MEASURED)
    assert not rep.strictly_feasible and rep.violated("curvature")
    assert rep.feasible and rep.projection_change_m == 0.0
    # the class gate alone (the earlier policy) does not forgive it: 2 m off a 2 m circle is far
    class_gate = TolerancePolicy(ToleranceName.POSITION, MEASURED.position_tolerance_m, 0.0)
    assert not audit(slow, DT, "vehicle", tolerance=class_gate).feasible


def test_curvature_above_the_policys_gate_is_still_judged():
    fast = circle(2.0, 2.0, DT, 30)  # 0.5 1/m at 2 m/s (above the policy's 1.5 m/s)
    assert not audit(fast, DT, "vehicle", tolerance=MEASURED).feasible
    assert not audit(fast, DT, "vehicle", tolerance=STRICT).feasible


def test_the_policy_rejects_a_bad_gate():
    with pytest.raises(KinpriorInputError, match="gate_speed_mps"):
        TolerancePolicy(ToleranceName.POSITION, 0.05, -1.0)
    with pytest.raises(KinpriorInputError, match="gate_speed_mps"):
        TolerancePolicy(ToleranceName.POSITION, 0.05, float("nan"))


def test_the_policy_name_is_an_enum_and_its_value_is_taken():
    assert TolerancePolicy("position", 0.05, 1.5) == MEASURED and MEASURED.name is ToleranceName.POSITION
    assert STRICT.name == "strict" and f"{STRICT.name}" == "strict"
    with pytest.raises(KinpriorInputError, match="'strict' or 'position'"):
        TolerancePolicy("lenient")


def test_the_default_gate_is_the_class_gate():
    """``gate_speed_mps`` 0 (the default) judges curvature from the class's own gate (0.6 m/s for a
    vehicle) up, not from any higher speed; STRICT always judges from the class gate."""
    above = circle(2.0, 0.8, DT, 30)  # 0.5 1/m at 0.8 m/s: above a car's 0.6 m/s gate
    below = circle(2.0, 0.5, DT, 30)  # the same circle at 0.5 m/s: below it
    for policy in (STRICT, TolerancePolicy(ToleranceName.STRICT), TolerancePolicy(ToleranceName.POSITION)):
        assert policy.gate_speed_mps == 0.0
        assert not audit(above, DT, "vehicle", tolerance=policy).feasible
        assert audit(below, DT, "vehicle", tolerance=policy).feasible
    # the probe: a position policy's gate above 0.8 m/s forgives the same trajectory
    assert audit(above, DT, "vehicle", tolerance=TolerancePolicy(ToleranceName.POSITION, 0.0, 1.0)).feasible
