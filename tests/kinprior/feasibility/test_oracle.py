"""The audit, the strict check, the loss hinges and the bounded rollout against the plain oracle
(``tests/oracle.py``: loops in Python floats, sharing no code with kinprior), on random and
near-limit trajectories of every class, with and without a history."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from kinprior.core.limits import resolve_limits
from kinprior.dynamics.rollout import bounded_rollout, rollout_prefix
from kinprior.feasibility.audit import audit
from kinprior.feasibility.strict import is_feasible
from kinprior.losses import feasibility_hinge
from tests import oracle

CLASSES = list(oracle.LIMITS)


def random_trajectory(rng: np.random.Generator, cls: str, dt: float, n: int, scale: float) -> np.ndarray:
    """(n, 2) positions: speed, longitudinal and lateral accelerations drawn around the class's
    limits (``scale`` times them at most), integrated in the velocity's frame."""
    lim = oracle.LIMITS[cls]
    speed = rng.uniform(0.0, 0.8 * lim["speed"])
    head = rng.uniform(-math.pi, math.pi)
    v = np.array([math.cos(head), math.sin(head)]) * speed
    p = rng.uniform(-50, 50, 2)
    out = []
    for _ in range(n):
        s = np.linalg.norm(v)
        e = v / s if s > 1e-9 else np.array([math.cos(head), math.sin(head)])
        nrm = np.array([-e[1], e[0]])
        lon = rng.uniform(-scale * lim["dec"], scale * lim["acc"])
        lat = rng.uniform(-scale * lim["lat"], scale * lim["lat"]) * min(1.0, s / 3.0)
        v = v + (lon * e + lat * nrm) * dt
        if np.dot(v, e) < 0:  # no reversing
            v = np.zeros(2)
        p = p + v * dt
        out.append(p.copy())
    return np.array(out)


def cases(seed: int, count: int):
    rng = np.random.default_rng(seed)
    for i in range(count):
        cls = CLASSES[i % len(CLASSES)]
        dt = [0.1, 0.2, 0.5][i % 3]
        n = int(rng.integers(6, 24))
        scale = [0.3, 0.9, 1.02, 1.5][i % 4]
        full = random_trajectory(rng, cls, dt, n + 3, scale)
        with_history = i % 2 == 0
        yield cls, dt, full[3:], (full[:3] if with_history else None)


@pytest.mark.parametrize("seed", [0, 1])
def test_audit_excess_equals_the_oracle_entry_by_entry(seed):
    n_infeasible = 0
    for cls, dt, p, h in cases(seed, 120):
        ref = oracle.excess(p, dt, cls, () if h is None else h)
        rep = audit(p, dt, cls, history_m=h)
        for q in oracle.QUANTITIES:
            got = rep.excess[q]
            want = np.array(ref[q])
            assert got.shape == want.shape, (cls, q, got.shape, want.shape)
            tol = 1e-7 * max(1.0, float(np.abs(rep.values[q]).max(initial=0.0)))
            np.testing.assert_allclose(got, want, atol=tol, err_msg=f"{cls} {q} dt={dt}")
        n_infeasible += not oracle.feasible(p, dt, cls, () if h is None else h)
    assert 20 < n_infeasible < 110  # both verdicts occur


@pytest.mark.parametrize("seed", [2, 3])
def test_strict_check_verdicts_equal_the_oracles(seed):
    judged = agree = 0
    for cls, dt, p, h in cases(seed, 160):
        hh = () if h is None else h
        if oracle.margin(p, dt, cls, hh) < 1e-7:  # rounding may flip these; skipped, counted
            continue
        judged += 1
        ok = bool(is_feasible(p, dt, cls, history_m=h, dtype=np.float64))
        assert ok == oracle.feasible(p, dt, cls, hh), (cls, dt)
        agree += 1
    assert judged >= 150 and agree == judged


def test_loss_hinges_equal_the_oracle_sums():
    groups = {
        "velocity": ("speed",),
        "acceleration": ("longitudinal_acceleration", "lateral_acceleration", "total_acceleration"),
        "jerk": ("jerk",),
        "curvature": ("curvature", "yaw_rate"),
    }
    for cls, dt, p, h in cases(5, 80):
        ref = oracle.excess(p, dt, cls, () if h is None else h)
        lim = resolve_limits(cls)
        th = None if h is None else torch.tensor(h)
        for group, names in groups.items():
            want = np.sum([ref[q] for q in names], axis=0)
            valid = torch.ones(len(want), dtype=torch.bool)
            got = feasibility_hinge(group, torch.tensor(p), dt, lim, valid, th).numpy()
            np.testing.assert_allclose(got, want, atol=1e-6 * max(1.0, float(np.max(want, initial=0))), err_msg=group)


@pytest.mark.parametrize("cls", CLASSES)
def test_bounded_rollout_is_feasible_by_the_oracle_after_its_prefix(cls):
    rng = np.random.default_rng(7)
    for dt in (0.1, 0.5):
        u = torch.tensor(rng.normal(0, 3.0, (12, 20, 2)))
        speed = torch.tensor(rng.uniform(0, 0.9 * oracle.LIMITS[cls]["speed"], 12))
        state = {
            "position_m": torch.zeros(12, 2, dtype=torch.float64),
            "speed_mps": speed,
            "heading_rad": torch.tensor(rng.uniform(-3, 3, 12)),
        }
        traj = bounded_rollout(u, state, dt, cls).numpy()
        prefix = rollout_prefix(state, dt, cls, batch_shape=(12,)).numpy()
        for b in range(12):
            assert oracle.feasible(traj[b], dt, cls, prefix[b]), (cls, dt, b)
