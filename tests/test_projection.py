import numpy as np
import pytest

pytest.importorskip("casadi")

from kinprior.audit import MEASURED, audit
from kinprior.errors import KinpriorInputError
from kinprior.projection import project
from tests.conftest import circle

DT = 0.1


def straight(speed=15.0, n=40):
    t = np.arange(n) * DT
    return np.stack([speed * t, np.zeros(n)], -1)


def test_feasible_input_comes_back_unchanged():
    p = np.stack([straight(), circle(25.0, 12.0, DT, 40)])
    r = project(p, DT, "vehicle")
    assert r.success.all() and r.status == ["feasible_input"] * 2
    np.testing.assert_array_equal(r.trajectories_m, p)
    assert (r.max_change_m == 0).all()


def test_infeasible_inputs_are_projected_and_pass_the_audit():
    teleport = straight()
    teleport[20:, 1] += 3.0
    tight = circle(10.0, 15.0, DT, 40)
    r = project(np.stack([teleport, tight]), DT, "vehicle")
    assert r.success.all(), r.status
    assert audit(r.trajectories_m, DT, "vehicle").strictly_feasible.all()
    assert (r.max_change_m > 0.1).all() and (r.iterations > 0).all()


def test_history_is_held_fixed_and_respected():
    hist = straight(15.0, 4) - [15.0 * 0.4, 0.0]
    pred = straight(15.0, 30) + [2.0, 0.0]  # starts 2 m ahead of where the history leads
    assert not audit(pred, DT, history_m=hist).strictly_feasible
    r = project(pred, DT, "vehicle", history_m=hist)
    assert r.success[0]
    assert audit(r.trajectories_m[0], DT, history_m=hist).strictly_feasible


def test_position_tolerance_policy_forgives_centimetre_noise():
    rng = np.random.default_rng(3)
    p = straight(10.0, 30) + rng.normal(0, 0.012, (30, 2))  # 12 mm noise: jerk ~ 54 m/s^3 rms
    strict = audit(p, DT, "vehicle")
    tolerant = audit(p, DT, "vehicle", tolerance=MEASURED)
    assert not strict.strictly_feasible
    assert tolerant.feasible and tolerant.projection_change_m <= 0.02


def test_bad_weights():
    with pytest.raises(ValueError, match="weights"):
        project(straight(), DT, weights=np.ones(3))
    with pytest.raises(KinpriorInputError, match="dt_s"):
        project(straight(), 0.0)
