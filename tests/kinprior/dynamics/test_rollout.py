"""kinprior.bounded_rollout: feasible by construction, finite gradients, clear input errors."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

import kinprior
from kinprior.core.errors import KinpriorInputError
from kinprior.dynamics.rollout import bounded_rollout, rollout_bounds, rollout_prefix
from kinprior.feasibility.audit import audit, is_feasible
from tests.rollout_cases import CLASSES, check_cases


@pytest.mark.parametrize("agent_class", CLASSES)
@pytest.mark.parametrize("dt_s,steps", [(0.1, 50), (0.2, 30)])
def test_random_controls_pass_the_strict_audit(agent_class, dt_s, steps):
    # the validation family (scales 0.1..1000, speeds 0..30, infeasible initial accelerations), a subset
    r = check_cases(80, 7, agent_class, dt_s, steps)
    assert r == {"n": 80, "infeasible": 0, "infeasible_after_prefix": 0, "nonfinite_grad": 0}


def test_float32_rollouts_pass_too():
    for agent_class in CLASSES:
        r = check_cases(60, 3, agent_class, 0.2, 30, dtype=torch.float32)
        assert r["infeasible"] == r["infeasible_after_prefix"] == r["nonfinite_grad"] == 0, (agent_class, r)


def test_lazy_export_and_no_torch_on_import():
    assert kinprior.bounded_rollout is bounded_rollout
    code = "import sys, kinprior; assert 'torch' not in sys.modules; print('ok')"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "ok"


def test_zero_controls_hold_the_velocity():
    state = {
        "position_m": torch.tensor([1.0, 2.0], dtype=torch.float64),
        "speed_mps": torch.tensor(10.0, dtype=torch.float64),
        "heading_rad": torch.tensor(0.3, dtype=torch.float64),
    }
    p = bounded_rollout(torch.zeros(20, 2, dtype=torch.float64), state, 0.1, "vehicle")
    t = torch.arange(1, 21, dtype=torch.float64)[:, None] * 0.1
    expected = torch.tensor([1.0, 2.0], dtype=torch.float64) + t * 10.0 * torch.tensor(
        [math.cos(0.3), math.sin(0.3)], dtype=torch.float64
    )
    torch.testing.assert_close(p, expected, atol=1e-9, rtol=0)


def test_full_brake_stops_without_reversing_and_full_throttle_reaches_the_speed_limit():
    state = {
        "position_m": torch.zeros(2, 2, dtype=torch.float64),
        "speed_mps": torch.tensor([12.0, 45.0], dtype=torch.float64),
        "heading_rad": torch.zeros(2, dtype=torch.float64),
    }
    c = torch.zeros(2, 80, 2, dtype=torch.float64)
    c[0, :, 0], c[1, :, 0] = -1e3, 1e3
    p = bounded_rollout(c, state, 0.1, "vehicle").numpy()
    v = np.diff(p, axis=1) / 0.1
    b = rollout_bounds("vehicle", 0.1)
    assert (v[0, :, 0] >= -1e-9).all() and abs(v[0, -1, 0]) < 1e-9  # stopped, never backwards
    assert np.abs(p[:, :, 1]).max() < 1e-12  # straight line
    assert v[1, -1, 0] == pytest.approx(b.speed_mps, abs=1e-6)  # at 0.98 of max speed
    assert is_feasible(p, 0.1, "vehicle", dtype=np.float64).all()


def test_turning_hard_respects_curvature_and_yaw_rate():
    state = {
        "position_m": torch.zeros(3, 2, dtype=torch.float64),
        "speed_mps": torch.tensor([0.7, 5.0, 25.0], dtype=torch.float64),
        "heading_rad": torch.zeros(3, dtype=torch.float64),
    }
    c = torch.zeros(3, 60, 2, dtype=torch.float64)
    c[..., 1] = 50.0
    p = bounded_rollout(c, state, 0.1, "vehicle").numpy()
    rep = audit(p, 0.1, "vehicle")
    assert rep.strictly_feasible.all()
    lim = kinprior.default_limits("vehicle")
    kappa = np.abs(rep.values["curvature"][1])
    assert kappa.max() > 0.5 * lim.max_curvature_1pm  # it does turn, near the limit
    assert (p[:, -1, 1] > 0).all()  # to the left


def test_history_state_continues_the_prefix_and_is_feasible_after_it():
    # a smoothed-looking history inside the limits: the rollout's prefix is that history
    h = torch.tensor([[0.0, 0.0], [1.0, 0.02], [2.02, 0.06]], dtype=torch.float64)
    state = {"history_m": h}
    torch.testing.assert_close(rollout_prefix(state, 0.1, "vehicle"), h)
    g = torch.Generator().manual_seed(0)
    c = torch.randn(64, 30, 2, generator=g, dtype=torch.float64) * 3
    p = bounded_rollout(c, state, 0.1, "vehicle").numpy()
    assert is_feasible(p, 0.1, "vehicle", history_m=h.numpy(), dtype=np.float64).all()


def test_infeasible_initial_state_recovers_within_the_predicted_points():
    state = {
        "position_m": torch.zeros(2),
        "speed_mps": torch.tensor(40.0),
        "heading_rad": torch.tensor(0.0),
        "acceleration_mps2": torch.tensor([30.0, -20.0]),
    }
    p = bounded_rollout(torch.randn(4, 30, 2) * 5, state, 0.1, "cyclist").double().numpy()
    assert is_feasible(p, 0.1, "cyclist", dtype=np.float64).all()
    pre = rollout_prefix(state, 0.1, "cyclist", batch_shape=(4,)).numpy()
    assert is_feasible(p, 0.1, "cyclist", history_m=pre, dtype=np.float64).all()
    assert np.linalg.norm(pre[0, 2] - pre[0, 1]) / 0.1 <= 0.98 * 16.7 + 1e-6  # the prefix is clipped


def test_gradients_finite_at_standstill_and_saturation():
    for scale in (0.0, 1.0, 1e3):
        c = (torch.ones(5, 20, 2, dtype=torch.float64) * scale).requires_grad_(True)
        speed = torch.zeros(5, dtype=torch.float64, requires_grad=True)
        state = {
            "position_m": torch.zeros(5, 2, dtype=torch.float64),
            "speed_mps": speed,
            "heading_rad": torch.zeros(5, dtype=torch.float64),
        }
        p = bounded_rollout(c, state, 0.2, "vehicle")
        p.sum().backward()
        assert torch.isfinite(c.grad).all() and torch.isfinite(speed.grad).all()
    assert c.grad.abs().sum() >= 0  # computed


def test_controls_are_a_gradient_path():
    c = torch.zeros(1, 10, 2, dtype=torch.float64, requires_grad=True)
    state = {
        "position_m": torch.zeros(2, dtype=torch.float64),
        "speed_mps": torch.tensor(8.0, dtype=torch.float64),
        "heading_rad": torch.tensor(0.0, dtype=torch.float64),
    }
    p = bounded_rollout(c, state, 0.1, "vehicle")
    p[..., -1, 1].backward()  # lateral end point: steering left moves it
    assert (c.grad[0, :, 1] > 0).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_follows_the_controls(dtype):
    state = {"position_m": np.zeros(2), "speed_mps": 3.0, "heading_rad": 0.0}
    assert bounded_rollout(torch.zeros(3, 2, dtype=dtype), state, 0.1).dtype == dtype


def test_per_row_limits_match_one_class_at_a_time():
    g = torch.Generator().manual_seed(4)
    c = torch.randn(3, 5, 20, 2, generator=g, dtype=torch.float64) * 4
    state = {
        "position_m": torch.zeros(3, 1, 2, dtype=torch.float64),
        "speed_mps": torch.tensor([[12.0], [6.0], [2.0]], dtype=torch.float64),
        "heading_rad": torch.zeros(3, 1, dtype=torch.float64),
    }
    classes = ["vehicle", "cyclist", "pedestrian"]
    mixed = bounded_rollout(c, state, 0.2, classes)
    for i, cls in enumerate(classes):
        one = bounded_rollout(c[i], {k: v[i] for k, v in state.items()}, 0.2, cls)
        torch.testing.assert_close(mixed[i], one, atol=1e-12, rtol=0)
    with pytest.raises(KinpriorInputError) as exc:
        bounded_rollout(c, state, 0.2, classes[:2])
    assert exc.value.field == "limits"


def test_bad_input_names_the_field():
    ok = {"position_m": torch.zeros(2), "speed_mps": torch.tensor(1.0), "heading_rad": torch.tensor(0.0)}
    cases = [
        (torch.zeros(3, 3), ok, 0.1, "controls"),
        (torch.tensor([[float("nan"), 0.0]]), ok, 0.1, "controls"),
        (np.zeros((3, 2)), ok, 0.1, "controls"),
        (torch.zeros(3, 2, dtype=torch.long), ok, 0.1, "controls"),
        (torch.zeros(3, 2), ok, 0.0, "dt_s"),
        (torch.zeros(3, 2), ok, float("inf"), "dt_s"),
        (torch.zeros(3, 2), {**ok, "speed_mps": torch.tensor(-1.0)}, 0.1, "speed_mps"),
        (torch.zeros(3, 2), {**ok, "position_m": torch.zeros(3)}, 0.1, "position_m"),
        (torch.zeros(4, 3, 2), {**ok, "position_m": torch.zeros(5, 2)}, 0.1, "position_m"),
        (torch.zeros(3, 2), {"position_m": torch.zeros(2)}, 0.1, "speed_mps"),
        (torch.zeros(3, 2), {**ok, "heading_rad": torch.tensor(float("inf"))}, 0.1, "heading_rad"),
        (torch.zeros(3, 2), {"history_m": torch.zeros(2, 2)}, 0.1, "history_m"),
        (torch.zeros(3, 2), [1, 2], 0.1, "state"),
    ]
    for controls, state, dt, name in cases:
        with pytest.raises(KinpriorInputError) as exc:
            bounded_rollout(controls, state, dt)
        assert exc.value.field == name, (name, str(exc.value))
    with pytest.raises(KinpriorInputError):
        bounded_rollout(torch.zeros(3, 2), ok, 0.1, "spaceship")


def test_compiled_rollout_step_equals_the_eager_step_values_and_gradients():
    """compile_rollout (torch.compile of one step; used by the demo's training) against the eager
    step: the same trajectories and gradients up to float rounding, every class, near the limits
    (large controls saturate the squash) and from standstill; inference keeps the eager step."""
    from kinprior.dynamics import rollout

    g = torch.Generator().manual_seed(4)
    classes = ["vehicle", "pedestrian", "cyclist", "vehicle"]
    u = (4.0 * torch.randn(4, 3, 12, 2, generator=g)).requires_grad_(True)
    hist = torch.cumsum(torch.randn(4, 1, 3, 2, generator=g), -2)
    hist[3] = 0.0  # standstill
    state = {"history_m": hist, "heading_rad": torch.zeros(4, 1)}
    eager = bounded_rollout(u, state, 0.2, classes)
    (g_eager,) = torch.autograd.grad(eager.square().sum(), u)
    try:
        assert rollout.compile_rollout(True) and rollout.bounded_rollout_is_compiled()
        compiled = bounded_rollout(u, state, 0.2, classes)
        (g_comp,) = torch.autograd.grad(compiled.square().sum(), u)
        with torch.no_grad():  # inference: the eager step, bit for bit
            assert torch.equal(bounded_rollout(u, state, 0.2, classes), eager.detach())
    finally:
        rollout.compile_rollout(False)
    assert not rollout.bounded_rollout_is_compiled()
    assert torch.allclose(compiled, eager, atol=1e-4, rtol=1e-5)
    # float32 reassociation: relative to the gradient's scale (entries up to ~500 near saturation)
    scale = g_eager.abs().max()
    assert (g_comp - g_eager).abs().max() <= 1e-4 * scale, ((g_comp - g_eager).abs().max(), scale)
    for b, cls in enumerate(classes):  # still inside the limits, alone and after the prefix
        prefix = rollout_prefix(state, 0.2, classes, batch_shape=(4, 3))[b].detach().double().numpy()
        traj = compiled[b].detach().double().numpy()
        assert is_feasible(traj, 0.2, cls, history_m=prefix, dtype=np.float64).all(), cls


def test_a_failing_compilation_falls_back_to_the_eager_step(monkeypatch):
    """Where torch.compile cannot build the step (e.g. no C++ compiler), training goes on with
    the eager step, bit for bit, with a warning, and compile_rollout is off afterwards."""
    from kinprior.dynamics import rollout, rollout_step

    def broken(*args, **kwargs):
        raise RuntimeError("no C++ compiler")

    u = torch.randn(3, 2, 8, 2, requires_grad=True)
    state = {"history_m": torch.cumsum(torch.randn(3, 1, 3, 2), -2), "heading_rad": torch.zeros(3, 1)}
    eager = bounded_rollout(u, state, 0.2, "vehicle")
    rollout.compile_rollout(True)
    monkeypatch.setattr(rollout_step, "_COMPILED_STEP", broken)
    try:
        with pytest.warns(UserWarning, match="no C\\+\\+ compiler"):
            got = bounded_rollout(u, state, 0.2, "vehicle")
    finally:
        rollout.compile_rollout(False)
    assert torch.equal(got, eager) and not rollout.bounded_rollout_is_compiled()


def test_a_standstill_history_without_heading_moves_along_x_as_with_heading_zero():
    """At standstill the history names no direction; without ``heading_rad`` the rollout starts
    along +x, exactly as with ``heading_rad = 0`` (a unit direction, not a scaled one)."""
    h = torch.tensor([[[3.0, 4.0]] * 3, [[-1.0, 0.5]] * 3], dtype=torch.float64)  # (2, 3, 2), standing
    u = torch.tensor([[[2.0, 0.0]] * 10, [[0.5, 0.0]] * 10], dtype=torch.float64)  # no lateral demand
    implied = bounded_rollout(u, {"history_m": h}, 0.1, "vehicle")
    named = bounded_rollout(u, {"history_m": h, "heading_rad": torch.zeros(2, dtype=torch.float64)}, 0.1, "vehicle")
    assert torch.equal(implied, named)
    step = implied[:, 0] - h[:, -1]
    assert (step[:, 0] > 0).all() and (step[:, 1].abs() < 1e-12).all()  # the first step: along +x only


@pytest.mark.parametrize("safety", ["0.5", None, 0.0, 1.5, float("nan")])
def test_a_bad_safety_factor_is_refused_naming_it(safety):
    from kinprior.core.errors import KinpriorInputError
    from kinprior.dynamics.rollout import rollout_bounds

    with pytest.raises(KinpriorInputError, match="safety") as info:
        rollout_bounds("vehicle", 0.1, safety=safety)
    assert info.value.field == "safety"


@pytest.mark.parametrize("dt_s", [0.1, 0.5])
@pytest.mark.parametrize("agent_class", ["vehicle", "cyclist", "pedestrian", "large_vehicle"])
def test_saturated_turning_demands_stay_inside_every_turning_limit(agent_class, dt_s):
    """Lateral demands far beyond every bound, at speeds from a walk to the class's maximum, with
    braking, coasting and speeding up: the turn is held by the tightest of the lateral-acceleration,
    yaw-rate and curvature bounds at each step, so the trajectories pass the strict audit alone and
    after the rollout's implied prefix (a looser bound would let one of the three through). At
    0.1 s the one-step jerk invariant (|a| <= 0.98 j_max dt) is below the lateral limit of every
    class with a jerk limit (a pedestrian has none), so for those the lateral bound itself only
    binds at the coarser 0.5 s (nuScenes' 2 Hz)."""
    from kinprior.constraints import FEASIBLE_SET
    from kinprior.core.limits import default_limits
    from kinprior.feasibility.strict import is_feasible

    vmax = min(FEASIBLE_SET["speed"].upper_limit(default_limits(agent_class)), 30.0)
    speeds = torch.linspace(0.3, 0.95 * vmax, 8, dtype=torch.float64).repeat(3)
    n = speeds.numel()
    state = {
        "position_m": torch.zeros(n, 2, dtype=torch.float64),
        "speed_mps": speeds,
        "heading_rad": torch.linspace(-3.0, 3.0, n, dtype=torch.float64),
    }
    u = torch.zeros(n, 40, 2, dtype=torch.float64)
    u[..., 1] = torch.where(torch.arange(n) % 2 == 0, 50.0, -50.0)[:, None]
    u[:8, :, 0], u[16:, :, 0] = -50.0, 50.0  # brake, coast, speed up
    traj = bounded_rollout(u, state, dt_s, agent_class).numpy()
    pre = rollout_prefix(state, dt_s, agent_class, batch_shape=(n,)).numpy()
    assert is_feasible(traj, dt_s, agent_class).all()
    assert is_feasible(traj, dt_s, agent_class, history_m=pre).all()


@pytest.mark.parametrize("history", [False, True], ids=["speed_heading", "history_heading"])
def test_a_two_dimensional_batch_equals_its_flattened_rows(history):
    """Controls (2, 3, T, 2) with a state per (sample, mode), headings included (from a speed, or
    for a standing history): the same trajectories as the six rows rolled out as a (6, T, 2) batch."""
    g = torch.Generator().manual_seed(3)
    u = torch.randn(2, 3, 12, 2, generator=g, dtype=torch.float64) * 2
    heading = torch.rand(2, 3, generator=g, dtype=torch.float64) * 6 - 3
    if history:
        # standing still: the heading alone sets the direction the controls act in
        hist = torch.randn(2, 3, 1, 2, generator=g, dtype=torch.float64).expand(2, 3, 3, 2)
        state = {"history_m": hist, "heading_rad": heading}
        flat = {"history_m": hist.reshape(6, 3, 2), "heading_rad": heading.reshape(6)}
    else:
        speed = torch.rand(2, 3, generator=g, dtype=torch.float64) * 12
        state = {"position_m": torch.zeros(2, 3, 2, dtype=torch.float64), "speed_mps": speed, "heading_rad": heading}
        flat = {
            "position_m": torch.zeros(6, 2, dtype=torch.float64),
            "speed_mps": speed.reshape(6),
            "heading_rad": heading.reshape(6),
        }
    out = bounded_rollout(u, state, 0.1, "vehicle")
    ref = bounded_rollout(u.reshape(6, 12, 2), flat, 0.1, "vehicle")
    assert out.shape == (2, 3, 12, 2)
    torch.testing.assert_close(out.reshape(6, 12, 2), ref, rtol=0, atol=1e-12)
    # the headings matter: turned by pi, the same controls go elsewhere
    turned = dict(state, heading_rad=heading + math.pi)
    assert (bounded_rollout(u, turned, 0.1, "vehicle") - out).abs().max() > 1.0


@pytest.mark.parametrize("heading", [0.0, 2.0])
def test_a_curvature_state_implies_the_centripetal_acceleration(heading):
    """``curvature_1pm`` in the state: ``a = kappa s^2`` along the left normal of the heading
    (10 m/s and 0.02 1/m: 2 m/s^2), read back from the rollout's implied prefix."""
    state = {
        "position_m": torch.zeros(2, dtype=torch.float64),
        "speed_mps": torch.tensor(10.0, dtype=torch.float64),
        "heading_rad": torch.tensor(heading, dtype=torch.float64),
        "curvature_1pm": torch.tensor(0.02, dtype=torch.float64),
    }
    pre = rollout_prefix(state, 0.1, "vehicle", batch_shape=()).numpy()
    acc = (pre[2] - 2 * pre[1] + pre[0]) / 0.1**2
    normal = np.array([-np.sin(heading), np.cos(heading)])
    np.testing.assert_allclose(acc, 2.0 * normal, atol=1e-9)
    np.testing.assert_allclose((pre[2] - pre[1]) / 0.1, 10.0 * np.array([np.cos(heading), np.sin(heading)]), atol=1e-9)


def test_the_eager_step_runs_while_compilation_is_off(monkeypatch):
    """With :func:`compile_rollout` off, a rollout under autograd never calls the compiled step,
    even where one was made earlier in the process (a spy in its place records any call)."""
    from kinprior.dynamics import rollout_step

    calls = []

    def spy(*args):
        calls.append(1)
        raise AssertionError("the compiled step was called while compilation is off")

    monkeypatch.setattr(rollout_step, "_COMPILED_STEP", spy)
    monkeypatch.setattr(rollout_step, "_USE_COMPILED", False)
    u = torch.randn(3, 8, 2, dtype=torch.float64, requires_grad=True)
    state = {
        "position_m": torch.zeros(3, 2, dtype=torch.float64),
        "speed_mps": torch.full((3,), 5.0, dtype=torch.float64),
        "heading_rad": torch.zeros(3, dtype=torch.float64),
    }
    out = bounded_rollout(u, state, 0.1, "vehicle")
    out.sum().backward()
    assert calls == [] and torch.isfinite(u.grad).all()


@pytest.mark.parametrize(
    ("speed", "expected"),
    [(0.3, 0.98 * 0.3 * 0.3**2), (20.0, 0.98 * 50.0 * 0.1)],
    ids=["walking_pace_curvature_bound", "fast_jerk_invariant"],
)
def test_a_full_turn_from_rest_of_acceleration_uses_the_whole_bound(speed, expected):
    """One step of a saturated left turn (u = (0, 50)) from a vehicle coasting straight with no
    acceleration: the lateral acceleration is the tightest turning bound exactly (every limit
    times the rollout's safety factor 0.98), not less. At 0.3 m/s that is the curvature's,
    ``0.98 kappa_max s^2`` (0.3 1/m, with ``w = s``); at 20 m/s the one-step jerk invariant
    ``r = 0.98 j_max dt`` (4.9 m/s^2). Read from the first
    point: ``p_1 = p_0 + (v_0 + a dt) dt``, so ``y_1 = beta dt^2``."""
    state = {
        "position_m": torch.zeros(1, 2, dtype=torch.float64),
        "speed_mps": torch.tensor([speed], dtype=torch.float64),
        "heading_rad": torch.zeros(1, dtype=torch.float64),
    }
    u = torch.zeros(1, 1, 2, dtype=torch.float64)
    u[..., 1] = 50.0
    p1 = bounded_rollout(u, state, 0.1, "vehicle")[0, 0].numpy()
    beta = p1[1] / 0.1**2
    assert beta == pytest.approx(expected * math.tanh(50.0), rel=1e-9)
    assert p1[0] == pytest.approx(speed * 0.1, rel=1e-12)


def test_compilation_is_off_in_a_fresh_process():
    """Nothing is compiled unless asked: a new process starts with the eager step, and a rollout
    under autograd there runs without a warning (no compilation attempted, none failed)."""
    code = (
        "import warnings; warnings.simplefilter('error'); import torch\n"
        "from kinprior.dynamics import rollout\n"
        "assert not rollout.bounded_rollout_is_compiled()\n"
        "u = torch.zeros(2, 4, 2, requires_grad=True)\n"
        "st = {'position_m': torch.zeros(2, 2), 'speed_mps': torch.ones(2), 'heading_rad': torch.zeros(2)}\n"
        "rollout.bounded_rollout(u, st, 0.1, 'vehicle').sum().backward()\n"
        "print('eager', rollout.bounded_rollout_is_compiled())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "eager False"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_scale_to_keeps_the_inside_and_puts_the_outside_on_the_bound(dtype):
    """``scale_to``: a vector inside its bound unchanged, one outside scaled along itself onto
    the bound, the zero vector zero, with finite gradients everywhere."""
    from kinprior.dynamics.rollout_state import scale_to

    vec = torch.tensor([[3.0, 4.0], [0.3, -0.4], [0.0, 0.0], [-6.0, 8.0]], dtype=dtype, requires_grad=True)
    bound = torch.tensor([2.5, 1.0, 1.0, 10.0], dtype=dtype)
    out = scale_to(vec, bound)
    want = torch.tensor([[1.5, 2.0], [0.3, -0.4], [0.0, 0.0], [-6.0, 8.0]], dtype=dtype)
    torch.testing.assert_close(out, want)
    out.sum().backward()
    assert torch.isfinite(vec.grad).all()


def test_compile_rollout_without_an_argument_switches_it_on():
    """``compile_rollout()`` means on (making the compiled step is lazy: nothing compiles until a
    rollout under autograd runs); ``compile_rollout(False)`` off again."""
    from kinprior.dynamics import rollout

    try:
        assert rollout.compile_rollout() is True and rollout.bounded_rollout_is_compiled()
    finally:
        assert rollout.compile_rollout(False) is False
    assert not rollout.bounded_rollout_is_compiled()
