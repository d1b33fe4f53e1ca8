import numpy as np
import pytest

pytest.importorskip("casadi")

from kinprior.core.errors import KinpriorInputError
from kinprior.feasibility.audit import audit
from kinprior.feasibility.tolerance import MEASURED
from kinprior.projection.project import project
from kinprior.projection.result import ProjectionStatus
from tests.helpers import circle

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


def _weave(rng, n=40):
    """Straight drive with a lateral weave: exceeds the vehicle's lateral acceleration and jerk."""
    t = np.arange(n) * DT
    lat = rng.uniform(1.5, 2.5) * np.sin(2 * np.pi * t / rng.uniform(1.5, 2.5))
    return np.stack([rng.uniform(8, 15) * t, lat], -1)


def test_interior_point_constraints_are_the_audits_quantities(rng):
    """The batched solver's stencil functions give the audit's values (one set of definitions)."""
    from kinprior.core.limits import default_limits
    from kinprior.projection.stencil import stencil_quantities

    lim = default_limits("vehicle")
    for H in (0, 1, 2, 5):
        x = _weave(rng)[None] + rng.normal(0, 0.05, (1, 40, 2))
        h = None if H == 0 else x[:, :1] - np.arange(H, 0, -1)[None, :, None] * np.array([1.2, 0.1])
        q = stencil_quantities(x, h, DT, lim)
        vals = audit(x[0], DT, "vehicle", history_m=None if h is None else h[0]).values
        np.testing.assert_allclose(np.sqrt(q["speed"][0]), vals["speed"], rtol=1e-10)
        np.testing.assert_allclose(np.sqrt(q["total_acceleration"][0]), vals["total_acceleration"], rtol=1e-10)
        np.testing.assert_allclose(np.sqrt(q["jerk"][0]), vals["jerk"], rtol=1e-10)
        assert "lateral_acceleration" not in q  # implied by the total acceleration for a vehicle: dropped
        q_c = stencil_quantities(x, h, DT, default_limits("cyclist"))  # 5 m/s^2 < 8 m/s^2: kept
        np.testing.assert_allclose(
            q_c["longitudinal_acceleration"][0], vals["longitudinal_acceleration"], rtol=1e-10, atol=1e-12
        )
        for name in ("curvature", "yaw_rate"):  # the forms without the division, read back
            np.testing.assert_allclose(q[name][0], vals[name], rtol=1e-8, atol=1e-12)


def test_interior_point_and_ipopt_find_the_same_projection(rng):
    """Same problem, two solvers: the batched interior point agrees with IPOPT, with and without
    a history, and what either returns passes the strict audit."""
    ys = np.stack([_weave(rng) for _ in range(6)])
    hist = ys[:, :1] - np.arange(4, 0, -1)[None, :, None] * np.array([1.2, 0.0])
    for h in (None, hist):
        a = project(ys, DT, "vehicle", history_m=h, solver="ipm")
        b = project(ys, DT, "vehicle", history_m=h, solver="ipopt")
        assert a.success.all(), a.status
        assert set(a.solver) <= {"ipm", "ipopt"} and "ipm" in a.solver  # none was feasible as given
        assert audit(a.trajectories_m, DT, "vehicle", history_m=h).strictly_feasible.all()
        assert b.success.all() and set(b.solver) == {"ipopt"}, b.status  # IPOPT's optimum is the reference
        d_a = np.sqrt(((a.trajectories_m - ys) ** 2).sum(axis=(1, 2)))
        d_b = np.sqrt(((b.trajectories_m - ys) ** 2).sum(axis=(1, 2)))
        assert (d_b > 0.1).all()  # they had to move
        assert (d_a <= 1.01 * d_b).all(), (d_a, d_b)  # the nearest, within 1 % of IPOPT's


def test_unknown_solver_is_refused():
    with pytest.raises(ValueError, match="solver"):
        project(straight(), DT, solver="snopt")


def test_vectorised_sx_matches_casadi_and_names_unsupported_operations(rng):
    import casadi as ca

    from kinprior.projection.sxvec import VectorisedSX

    u = ca.SX.sym("u", 3)
    f = ca.Function("f", [u], [ca.vertcat(ca.sqrt(u[0] ** 2 + u[1] ** 2) / u[2] - 2.0 * u[0], u[1] * u[1])])
    X = rng.uniform(0.5, 2.0, (3, 50))
    np.testing.assert_allclose(VectorisedSX(f)(X)[0], np.array(f.map(50)(X)), rtol=1e-14)
    g = ca.Function("g", [u], [ca.erf(u[0])])
    with pytest.raises(ValueError, match="not supported"):
        VectorisedSX(g)
    with pytest.raises(ValueError, match=r"must be \(3, 50\)"):
        VectorisedSX(f)(X[:2])


def test_interior_point_handles_disabled_limits_and_short_horizons(rng):
    """Pedestrians have no jerk / curvature limit (inf): those constraints drop out; 4 points is
    the shortest horizon without a history."""
    walk = np.stack([1.5 * np.arange(20) * DT, np.zeros(20)], -1)
    walk[10:, 1] += 1.0  # a 1 m side-step in one step: 100 m/s^2
    r = project(walk, DT, "pedestrian")
    assert r.success[0] and r.solver == ["ipm"], r.status
    assert audit(r.trajectories_m, DT, "pedestrian").strictly_feasible.all()
    short = np.array([[0.0, 0.0], [1.5, 0.0], [3.0, 1.0], [4.5, 0.0]])
    r = project(short, DT, "vehicle")
    assert r.success[0] and audit(r.trajectories_m, DT, "vehicle").strictly_feasible.all()


def test_large_inputs_are_solved_batch_by_batch_with_the_same_result(rng, monkeypatch):
    import kinprior.projection.project as P

    ys = np.stack([_weave(rng) for _ in range(7)])
    whole = project(ys, DT, "vehicle")
    monkeypatch.setattr(P, "IPM_BATCH", 3)
    for workers in (1, 2):
        parts = project(ys, DT, "vehicle", workers=workers)
        assert parts.success.all() and parts.solver == whole.solver
        np.testing.assert_allclose(parts.trajectories_m, whole.trajectories_m, atol=1e-9)


def test_band_assembly_matches_dense_assembly_and_inertia_correction_regularises(rng):
    """The Newton matrix assembled into LAPACK band storage equals the dense ``D^T C D`` of the
    stencil blocks (C summed over the padded positions' differences, D the difference operator,
    history and padding points dropped), with nothing above the matrix (so trajectories stack);
    an indefinite one gets delta > 0 and the returned step solves (A + delta I) dx = b."""
    from kinprior.projection import band

    for T, H in ((6, 0), (6, 2), (7, 5)):
        L = band.BandLayout(T, H)
        n = 2
        Bf = rng.normal(size=(n, L.K, 6, 6))
        Bf = Bf + Bf.transpose(0, 1, 3, 2)
        tri = np.stack([Bf[:, :, i, j] for i in range(6) for j in range(i + 1)])  # (21, n, K)
        diag = rng.uniform(1, 2, (n, 2 * T))
        ab = band.assemble_band(tri, L, diag)
        n_pts = L.K + 3  # padded positions
        m = 2 * (n_pts - 1)
        C = np.zeros((n, m, m))
        for k in range(L.K):
            C[:, 2 * k : 2 * k + 6, 2 * k : 2 * k + 6] += Bf[:, k]
        D = np.zeros((m, 2 * n_pts))
        for j in range(n_pts - 1):
            for c in range(2):
                D[2 * j + c, 2 * (j + 1) + c], D[2 * j + c, 2 * j + c] = 1.0, -1.0
        v = slice(2 * L.H, 2 * (L.H + T))
        dense = np.einsum("ai,nab,bj->nij", D, C, D)[:, v, v].copy()
        dense[:, np.arange(2 * T), np.arange(2 * T)] += diag
        for j in range(2 * T):
            for i in range(j - band.BAND, j + 1):
                want = dense[:, i, j] if i >= 0 else 0.0
                np.testing.assert_allclose(ab[:, j, band.BAND + i - j], want, atol=1e-12)
        assert np.allclose(np.triu(dense, band.BAND + 1), 0.0)
    b = rng.normal(size=(n, 2 * T))
    x, delta = band.regularised_band_solve(ab, b, np.zeros(n))
    for i in range(n):
        if np.linalg.eigvalsh(dense[i]).min() <= 0:
            assert delta[i] > 0
        np.testing.assert_allclose((dense[i] + delta[i] * np.eye(2 * T)) @ x[i], b[i], atol=1e-8)
    assert (delta > 0).any()  # random symmetric blocks: indefinite


def test_a_history_no_continuation_can_follow_is_reported_infeasible():
    """History accelerating at 200 m/s^2 into its last point: the jerk of the first predicted
    entry is at least (200 - a_max) / dt whatever the prediction. The interior point is left with a
    large elastic violation, IPOPT from the input confirms, and the result says so: failed, with
    status ``INFEASIBLE``, after one IPOPT try instead of three."""
    hist = np.array([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0]])  # 10 m/s, then 30 m/s
    y = (
        hist[-1]
        + np.arange(1, 31)[:, None] * np.array([3.0, 0.0])
        + np.array([0.0, 0.3]) * np.sin(np.arange(30))[:, None]
    )
    r = project(y, DT, "vehicle", history_m=hist)
    assert not r.success[0] and r.status[0] == ProjectionStatus.INFEASIBLE, (r.status, r.message)
    assert "retry" not in r.message[0] and "IPOPT from the input" in r.message[0]
    assert np.isfinite(r.trajectories_m).all()


def test_slowing_weave_is_solved_by_the_interior_point_itself():
    """A weave (2 m, 2.5 s) while braking from 6 m/s to a stop and back: the input's curvature is 20x the
    bound where it still moves at 1 m/s, and the projection slows the agent further. With the
    curvature bound as ``kappa <= kappa_max`` (derivatives growing like |c|^-4) the interior point
    stalled there and handed the input on to IPOPT; written as ``cross <= kappa_max D^(3/2)`` it
    converges itself."""
    t = np.arange(60) * DT
    s = 6.1 * t - 0.5 * 7.5 / 6.0 * t**2
    y = np.stack([s, 1.955 * np.sin(2 * np.pi * t / 2.513 + 4.23)], -1)
    r = project(y, DT, "vehicle")
    assert r.success[0] and r.solver == ["ipm"], r.status
    assert audit(r.trajectories_m, DT, "vehicle").strictly_feasible.all()


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("cls", ["pedestrian", "vehicle"])
def test_standstill_then_a_jump_is_projected_without_nan(cls):
    """At standstill the yaw rate kappa |c| has no derivative (CasADi's 0/0); the interior point
    must neither crash nor warn nor hand NaN on."""
    stand = np.zeros((20, 2))
    stand[10:, 0] = np.linspace(0.0, 3.0, 10) + 0.5  # 10 steps still, then a 0.5 m jump and a walk
    r = project(stand, DT, cls)
    assert r.success[0] and r.solver == ["ipm"], r.status
    assert np.isfinite(r.trajectories_m).all()
    assert audit(r.trajectories_m, DT, cls).strictly_feasible.all()


def test_a_parked_cars_jitter_is_projected_by_the_interior_point():
    """A parked car's 2-15 cm jitter (speeds of ~1 m/s by differences, curvature everywhere):
    the turning rows on the gate floor leave standstill inside a slab, not a cusp, so the
    interior point solves it (it stalled before, and IPOPT took 300 iterations three times)."""
    from tests.families import parked_jitter

    y = parked_jitter(np.random.default_rng(5), 6, 60, DT)
    r = project(y, DT, "vehicle")
    assert r.success.all() and r.solver == ["ipm"] * 6, (r.status, r.message)
    assert audit(r.trajectories_m, DT, "vehicle").strictly_feasible.all()


def test_braking_to_a_standstill_gives_no_nan_in_either_solver():
    from tests.families import brake_to_stop

    y = brake_to_stop(np.random.default_rng(2), 4, 40, DT)
    r = project(y, DT, "vehicle")
    assert r.success.all() and np.isfinite(r.trajectories_m).all(), (r.status, r.message)
    # IPOPT alone: no NaN in its Jacobian (the yaw-rate rows have no |c| any more), whether or
    # not it converges within its iterations
    r = project(y[:1], DT, "vehicle", solver="ipopt")
    assert np.isfinite(r.trajectories_m).all()
    assert not any("NaN" in m or "nlp_jac_g" in m or "Invalid_Number" in m for m in r.message), r.message


def test_a_stalled_interior_point_is_restarted_before_ipopt():
    """Two stops of the families bench on which the first interior-point run stalls (its steps
    shrink to 0 at the boundary): the restart from its own iterate converges, so nothing goes to
    IPOPT, and the result is the nearest point IPOPT finds from the stalled iterate, as the hand-off
    did (within 0.5 % in squared distance; IPOPT from the input exceeds its iterations on one)."""
    from kinprior.core.limits import default_limits
    from kinprior.projection import loop
    from kinprior.projection.bounds import BOUND_MARGIN, curvature_gate
    from kinprior.projection.ipopt import project_with_ipopt
    from tests.families import make_families

    lim = default_limits("vehicle")
    y = make_families(100, seed=1)["brake_to_stop"][[81, 98]]
    w = np.ones(y.shape[1])
    first = loop.solve(y, None, DT, lim, w, curvature_gate(y, None, DT, lim), BOUND_MARGIN)
    assert not first.converged.any()  # the case this test is about
    r = project(y, DT, lim)
    assert r.success.all() and r.solver == ["ipm", "ipm"], (r.status, r.message)
    assert audit(r.trajectories_m, DT, lim).strictly_feasible.all()
    for i in range(2):
        ref = project_with_ipopt(y[i], None, DT, lim, w, first.x_m[i], float(first.violation[i]))
        assert ref[1], ref[2:4]  # IPOPT succeeded
        d, d_ref = ((r.trajectories_m[i] - y[i]) ** 2).sum(), ((ref[0] - y[i]) ** 2).sum()
        assert d <= d_ref * 1.005, (i, d, d_ref)
