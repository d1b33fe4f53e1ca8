"""kinprior.track_rollout and the rollout / LQR reading the feasible set."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import kinprior
from kinprior.constraints import FEASIBLE_SET, Constraint, velocity_vector
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import AGENT_CLASSES, default_limits
from kinprior.dynamics.lqr import LQRPathTracker
from kinprior.dynamics.rollout import bounded_rollout, rollout_bounds, track_rollout
from kinprior.feasibility.audit import audit
from kinprior.kinematics import state_prefix

DT = 0.1


def _state(n, speed, heading, acc=None):
    st = {
        "position_m": torch.zeros(n, 2, dtype=torch.float64),
        "speed_mps": torch.as_tensor(speed, dtype=torch.float64),
        "heading_rad": torch.as_tensor(heading, dtype=torch.float64),
    }
    if acc is not None:
        st["acceleration_mps2"] = torch.as_tensor(acc, dtype=torch.float64)
    return st


def test_feasible_targets_are_reproduced_exactly():
    torch.manual_seed(1)
    st = _state(40, torch.rand(40) * 20, torch.rand(40) * 6)
    target = bounded_rollout(torch.randn(40, 30, 2, dtype=torch.float64), st, DT, "vehicle")
    out = track_rollout(target, st, DT, "vehicle")
    assert (out - target).abs().max().item() < 1e-9


@pytest.mark.parametrize("agent_class", AGENT_CLASSES)
def test_any_targets_give_trajectories_feasible_alone_and_after_the_state(agent_class):
    rng = np.random.default_rng(3)
    n, T = 60, 30
    speed = rng.uniform(0, 25, n)
    # targets far outside the limits: noise, jumps, reversals, sharp turns
    t = np.arange(1, T + 1) * DT
    base = np.stack([speed[:, None] * t, rng.normal(0, 3, (n, 1)) * t**2], -1)
    targets = base + rng.normal(0, rng.uniform(0.01, 2.0, (n, 1, 1)), (n, T, 2))
    targets[::7, 15:] += 5.0
    acc = rng.normal(0, 1.0, (n, 2))
    st = _state(n, speed, np.zeros(n), acc)
    out = track_rollout(torch.tensor(targets), st, DT, agent_class).numpy()
    assert np.isfinite(out).all()
    pre = kinprior.dynamics.rollout.rollout_prefix(st, DT, agent_class, batch_shape=(n,)).numpy()
    assert audit(out, DT, agent_class).strictly_feasible.all()
    assert audit(out, DT, agent_class, history_m=pre).strictly_feasible.all()


def test_a_small_infeasible_kink_is_repaired_nearby():
    # a straight drive at 10 m/s with one point 5 cm off: the jerk there is far over 50 m/s^3
    T = 30
    t = np.arange(1, T + 1) * DT
    y = np.stack([10.0 * t, np.zeros(T)], -1)
    y[12, 1] += 0.05
    st = _state(1, [10.0], [0.0])
    pre = state_prefix(np.zeros(2), np.array([10.0, 0.0]), np.zeros(2), DT)
    assert not audit(y, DT, "vehicle", history_m=pre).strictly_feasible
    out = track_rollout(torch.tensor(y[None]), st, DT, "vehicle")[0].numpy()
    assert audit(out, DT, "vehicle", history_m=pre).strictly_feasible
    dev = np.linalg.norm(out - y, axis=-1)
    assert dev.max() < 0.1  # within 10 cm everywhere
    assert dev[:10].max() < 1e-9  # untouched before the kink


def test_track_rollout_input_errors_name_the_field():
    st = _state(1, [5.0], [0.0])
    with pytest.raises(KinpriorInputError, match="targets_m") as e:
        track_rollout(np.zeros((1, 5, 2)), st, DT)
    assert e.value.field == "targets_m"
    with pytest.raises(KinpriorInputError, match="targets_m"):
        track_rollout(torch.full((1, 5, 2), float("nan")), st, DT)
    with pytest.raises(KinpriorInputError, match="targets_m"):
        track_rollout(torch.zeros(1, 5, 3), st, DT)
    with pytest.raises(KinpriorInputError, match="dt_s"):
        track_rollout(torch.zeros(1, 5, 2), st, -0.1)


def test_the_rollout_refuses_a_constraint_it_cannot_keep():
    extra = Constraint("slow_speed", "norm", 1, "max_speed_mps", vector=velocity_vector, loss_group="velocity")
    fs = FEASIBLE_SET.with_constraint(extra)
    with pytest.raises(KinpriorInputError, match="slow_speed") as e:
        rollout_bounds("vehicle", DT, feasible_set=fs)
    assert e.value.field == "feasible_set"
    with pytest.raises(KinpriorInputError, match="slow_speed"):
        bounded_rollout(torch.zeros(1, 5, 2), _state(1, [5.0], [0.0]), DT, "vehicle", feasible_set=fs)
    with pytest.raises(KinpriorInputError, match="slow_speed"):
        LQRPathTracker(default_limits("vehicle"), DT, feasible_set=fs)
    # a constraint under a known name but with another definition is refused too
    redefined = FEASIBLE_SET.without("speed").with_constraint(
        Constraint("speed", "norm", 1, "max_curvature_1pm", vector=velocity_vector, loss_group="velocity")
    )
    with pytest.raises(KinpriorInputError, match="'speed'"):
        rollout_bounds("vehicle", DT, feasible_set=redefined)


def test_removing_a_constraint_relaxes_the_rollout_and_the_tracker():
    lim = default_limits("vehicle")
    st = _state(1, [45.0], [0.0])
    push = torch.full((1, 60, 2), 0.0, dtype=torch.float64)
    push[..., 0] = 10.0  # full throttle
    with_speed = bounded_rollout(push, st, DT, "vehicle")
    without = bounded_rollout(push, st, DT, "vehicle", feasible_set=FEASIBLE_SET.without("speed"))
    v_with = np.linalg.norm(np.diff(with_speed[0].numpy(), axis=0), axis=-1) / DT
    v_without = np.linalg.norm(np.diff(without[0].numpy(), axis=0), axis=-1) / DT
    assert v_with.max() <= lim.max_speed_mps
    assert v_without.max() > lim.max_speed_mps + 5.0
    # without the jerk limit the acceleration is no longer capped at 0.98 j_max dt = 4.9 m/s^2
    b = rollout_bounds("vehicle", DT)
    b_free = rollout_bounds("vehicle", DT, feasible_set=FEASIBLE_SET.without("jerk"))
    assert b.jerk_step_mps2 == pytest.approx(0.98 * 50.0 * DT)
    assert b_free.jerk_step_mps2 == float("inf")
    slow = _state(1, [5.0], [0.0])
    a_capped = np.diff(bounded_rollout(push, slow, DT, "vehicle")[0].numpy(), 2, axis=0) / DT**2
    a_free = (
        np.diff(
            bounded_rollout(push, slow, DT, "vehicle", feasible_set=FEASIBLE_SET.without("jerk"))[0].numpy(), 2, axis=0
        )
        / DT**2
    )
    assert np.abs(a_capped[:, 0]).max() <= 4.9 + 1e-9
    assert np.abs(a_free[:, 0]).max() > 10.0
    # the LQR tracker: the speed cap at 0.9 V holds with the set, and is gone without it
    path = np.stack([np.linspace(0, 400, 801), np.zeros(801)], -1)[None]
    s0 = np.array([[0.0, 0.0, 0.0, 44.0]])
    v_ref = np.full(1, 60.0)
    capped = LQRPathTracker(lim, DT).track(path, v_ref, s0, 60)
    free = LQRPathTracker(lim, DT, feasible_set=FEASIBLE_SET.without("speed")).track(path, v_ref, s0, 60)
    assert capped.states[0, :, 3].max() <= 0.9 * lim.max_speed_mps + 1e-9
    assert free.states[0, :, 3].max() > lim.max_speed_mps


@pytest.mark.parametrize("pole", [0.3, 0.7])
def test_a_constant_velocity_target_from_its_own_state_is_followed_exactly_for_any_pole(pole):
    """The tracker's errors start at zero when the target continues the state (its quadratic
    back-extrapolation ``y_-1 = 3 y_0 - 3 y_1 + y_2`` is then the state's position), so every pole
    reproduces the target: the extrapolation is what a pole > 0 reads at the first step."""
    speed = torch.tensor([0.0, 4.0, 12.5, 20.0], dtype=torch.float64)
    heading = torch.tensor([0.0, 0.4, -2.0, 3.0], dtype=torch.float64)
    st = _state(4, speed, heading)
    st["position_m"] = torch.tensor([[1.0, -2.0], [5.0, 5.0], [-30.0, 7.5], [0.0, 100.0]], dtype=torch.float64)
    t = DT * torch.arange(1, 31, dtype=torch.float64)  # p_0 .. p_29: one step after the state onwards
    v = torch.stack((speed * torch.cos(heading), speed * torch.sin(heading)), -1)
    target = st["position_m"][:, None, :] + v[:, None, :] * t[None, :, None]
    out = track_rollout(target, st, DT, "vehicle", pole=pole)
    assert (out - target).abs().max().item() < 1e-9


def test_batched_targets_with_nan_are_refused_naming_them():
    st = _state(3, torch.full((3,), 5.0), torch.zeros(3))
    target = torch.cumsum(torch.ones(3, 10, 2, dtype=torch.float64), -2)
    target[1, 4, 0] = float("nan")
    with pytest.raises(KinpriorInputError, match="targets_m contains NaN"):
        track_rollout(target, st, DT, "vehicle")
