"""The projection's guards: a solver's claim is never the verdict.

The solvers are replaced by liars (an interior point that reports convergence on an iterate the
strict audit rejects, or a feasible iterate it did not converge to; an IPOPT that reports
success on an infeasible point), and ``project`` must still report failure. The positive control
runs the real solvers on the same input.
"""

from __future__ import annotations

import numpy as np
import pytest

import kinprior.projection.ipopt as ipopt
import kinprior.projection.loop as loop
from kinprior.feasibility.strict import is_feasible
from kinprior.projection.project import project
from kinprior.projection.result import ProjectionStatus

DT = 0.1


def _teleport() -> np.ndarray:
    """(1, 30, 2): 10 m/s along x with a 3 m sideways jump at step 15 (strictly infeasible)."""
    t = np.arange(1, 31) * DT
    y = np.stack([10.0 * t, np.where(np.arange(30) >= 15, 3.0, 0.0)], -1)
    return y[None]


def _fake_ipm(x_of, converged: bool):
    def solve(y, h, dt_s, lim, w, gate, margin, options, feasible_set, x0):
        n = len(y)
        return loop.IPMResult(x_of(y), np.full(n, converged), np.ones(n, np.int64), np.zeros(n))

    return solve


class _LyingIpopt:
    """Stands in for the CasADi solver: returns ``x`` whatever the problem and claims ``success``."""

    def __init__(self, x: np.ndarray, success: bool) -> None:
        self.x, self.success = x, success

    def __call__(self, x0, p, lbg, ubg):
        return {"x": self.x.T.ravel()}

    def stats(self) -> dict:
        status = "Solve_Succeeded" if self.success else "Maximum_Iterations_Exceeded"
        return {"success": self.success, "return_status": status, "iter_count": 3}


def _lie_ipopt(monkeypatch, x: np.ndarray, success: bool) -> None:
    real = ipopt.ipopt_solver

    def fake_solver(T, H, dt_s, lim, variant, feasible_set):
        _, rows, sizes = real(T, H, dt_s, lim, variant, feasible_set)
        return _LyingIpopt(x, success), rows, sizes

    monkeypatch.setattr(ipopt, "ipopt_solver", fake_solver)


def test_real_solvers_project_the_teleport_positive_control():
    y = _teleport()
    res = project(y, DT, "vehicle")
    assert res.success[0] and is_feasible(res.trajectories_m, DT, "vehicle", dtype=np.float64)[0]


def test_a_converged_claim_on_an_audit_failing_iterate_is_not_success(monkeypatch):
    y = _teleport()
    monkeypatch.setattr(loop, "solve", _fake_ipm(lambda yy: yy.copy(), converged=True))  # returns the input
    _lie_ipopt(monkeypatch, y[0], success=True)  # IPOPT too: "Solve_Succeeded" on the input
    res = project(y, DT, "vehicle")
    assert not res.success[0]
    assert res.status[0] == ProjectionStatus.FAILED
    assert "audit_failed_after_solve" in res.message[0]


def test_a_feasible_iterate_that_did_not_converge_is_not_success(monkeypatch):
    y = _teleport()
    t = np.arange(1, 31) * DT
    straight = np.stack([10.0 * t, np.zeros(30)], -1)  # feasible, but no solver converged to it
    assert is_feasible(straight, DT, "vehicle", dtype=np.float64)
    monkeypatch.setattr(loop, "solve", _fake_ipm(lambda yy: np.repeat(straight[None], len(yy), 0), converged=False))
    _lie_ipopt(monkeypatch, straight, success=False)
    res = project(y, DT, "vehicle")
    assert not res.success[0] and res.status[0] == ProjectionStatus.FAILED


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_iterate_is_never_handed_on(monkeypatch, bad):
    y = _teleport()
    monkeypatch.setattr(loop, "solve", _fake_ipm(lambda yy: np.full_like(yy, bad), converged=True))
    _lie_ipopt(monkeypatch, y[0], success=False)
    res = project(y, DT, "vehicle")
    assert not res.success[0]
    assert np.isfinite(res.trajectories_m).all()
