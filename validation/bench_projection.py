"""Projection benchmark: kinprior's cached solver against Opti + IPOPT built anew, same run.

Trajectories: 60 steps at 10 Hz, a straight drive with a sinusoidal weave and a speed change,
drawn so that most exceed the vehicle limits (lateral / total acceleration, jerk, curvature).

Compared on the infeasible ones:
* ``kinprior ipm``: :func:`kinprior.projection.project.project` with the default solver, the batched
  interior point (whatever it leaves goes to IPOPT), with 1 and with 2 worker processes; a
  trajectory's time is the wall time of the interior-point phase over the number of
  trajectories, plus its IPOPT time if it was handed on (``ProjectionResult.solve_time_s``; with
  2 workers the phase runs on both cores, so this is the time per trajectory of the batch mode);
  the wall time of the whole call over the number of trajectories is printed too; each of these
  two rows is run ``--repeat`` times (the same results; this machine's speed varies by 10-20 %
  from one second to the next) and the run of median wall time is reported;
* ``kinprior ipopt``: the same function with ``solver="ipopt"`` (nlpsol from SX built once per
  (T, H, dt, limits) and cached, warm-started from the input);
* ``Opti + IPOPT anew``: CasADi ``Opti`` built for every trajectory with the *round* bounds
  (``|v|^2 <= v_max^2`` ...), the kinematic definitions as they are (curvature and yaw rate with
  their division) and kinprior's bound margin, so the same feasible set: the baseline of the
  issue, and IPOPT's optimum of the same problem.

Reports the median (and mean) time per trajectory, success, the share that passes the strict
audit, and the distance to the input relative to the baseline's optimum (median, max, and the
share within 1 %, over the trajectories both solved). The problem is not convex: two local
solvers can stop at different local optima, either way.

With ``--families N``: N trajectories of each family of :mod:`tests.families` (the
hard corners the solvers were not tuned on), projected in one call each with two workers.

Run: ``.venv/bin/python -m validation.bench_projection [--n 100] [--repeat 3]`` or ``--families 100``
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from kinprior import kinematics as K
from kinprior.core.limits import default_limits
from kinprior.feasibility.audit import AUDIT_CURVATURE_EPS_MPS, is_feasible
from kinprior.projection.bounds import BOUND_MARGIN
from kinprior.projection.project import project

DT, T = 0.1, 60


def make(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    out = []
    for _ in range(n):
        v0, dv = rng.uniform(5, 20), rng.uniform(-8, 8)
        s = v0 * t + 0.5 * dv / 6.0 * t**2
        amp, period = rng.uniform(0.5, 3.0), rng.uniform(1.5, 4.0)
        lat = amp * np.sin(2 * np.pi * t / period + rng.uniform(0, 6.28))
        th = rng.uniform(-np.pi, np.pi)
        u, nrm = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
        out.append(s[:, None] * u + lat[:, None] * nrm + rng.uniform(-100, 100, 2))
    return np.stack(out)


def opti_anew(y: np.ndarray, lim) -> tuple[np.ndarray, bool]:
    import casadi as ca

    opti = ca.Opti()
    P = opti.variable(T, 2)
    k = K.trajectory_kinematics(P, DT, curvature_eps_mps=AUDIT_CURVATURE_EPS_MPS)
    sq = lambda e: e[:, 0] ** 2 + e[:, 1] ** 2  # noqa: E731
    m = 1.0 - BOUND_MARGIN
    opti.minimize(ca.sumsqr(P - y))
    opti.subject_to(sq(k.velocity_mps) <= (m * lim.max_speed_mps) ** 2)
    opti.subject_to(sq(k.acceleration_mps2) <= (m * lim.max_total_acceleration_mps2) ** 2)
    opti.subject_to(sq(k.jerk_mps3) <= (m * lim.max_jerk_mps3) ** 2)
    opti.subject_to(
        opti.bounded(
            -m * lim.max_longitudinal_deceleration_mps2,
            k.longitudinal_acceleration_mps2,
            m * lim.max_longitudinal_acceleration_mps2,
        )
    )
    opti.subject_to(
        opti.bounded(
            -m * lim.max_lateral_acceleration_mps2, k.lateral_acceleration_mps2, m * lim.max_lateral_acceleration_mps2
        )
    )
    c = K.speed(K.trajectory_kinematics(y, DT).central_velocity_mps)
    gate = np.flatnonzero(c >= lim.min_speed_for_curvature_mps)
    if gate.size:
        opti.subject_to(
            opti.bounded(-m * lim.max_curvature_1pm, k.curvature_1pm[gate.tolist()], m * lim.max_curvature_1pm)
        )
        opti.subject_to(
            opti.bounded(-m * lim.max_yaw_rate_radps, k.yaw_rate_radps[gate.tolist()], m * lim.max_yaw_rate_radps)
        )
    opti.set_initial(P, y)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "max_iter": 500})
    try:
        sol = opti.solve()
        return np.array(sol.value(P)), True
    except RuntimeError:
        return np.array(opti.debug.value(P)), False


def families(n: int, lim) -> int:
    """Per family: share feasible after, hand-offs, per-trajectory time (median, mean, p90, max of
    ``solve_time_s``) and the whole call's wall time per trajectory, solvers built beforehand."""
    from tests.families import make_families

    fams = make_families(n, seed=1)
    for y in fams.values():  # build and cache each (T, limits) solver, as a user's first call does
        project(y[:2], DT, lim)
    print(f"{n} trajectories per family, vehicle limits, project(..., workers=2)")
    print(
        f"{'family':<18} {'T':>4} {'infeasible in':>13} {'feasible after':>14} {'hand-offs':>9} {'median ms':>9} "
        f"{'mean ms':>8} {'p90 ms':>8} {'max ms':>8} {'wall ms/traj':>12}"
    )
    walls, counts = 0.0, 0
    for name, y in fams.items():
        bad_in = ~is_feasible(y, DT, lim, dtype=np.float64)
        t0 = time.perf_counter()
        r = project(y, DT, lim, workers=2)
        wall = time.perf_counter() - t0
        walls, counts = walls + wall, counts + len(y)
        ok = is_feasible(r.trajectories_m, DT, lim, dtype=np.float64)
        t = r.solve_time_s[bad_in] if bad_in.any() else np.zeros(1)
        print(
            f"{name:<18} {y.shape[1]:>4} {100 * bad_in.mean():>12.1f}% {100 * ok.mean():>13.1f}% "
            f"{r.solver.count('ipopt'):>9d} {1e3 * np.median(t):>9.1f} {1e3 * t.mean():>8.1f} "
            f"{1e3 * np.percentile(t, 90):>8.1f} {1e3 * t.max():>8.1f} {1e3 * wall / len(y):>12.1f}"
        )
    print(f"all families: {1e3 * walls / counts:.1f} ms wall per trajectory")
    cli_families(fams)
    return 0


def cli_families(fams: dict[str, np.ndarray]) -> None:
    """The user's path end to end: the families in long tables (one per length: a table holds one
    horizon), ``kinprior project --workers 2`` then ``kinprior audit`` in fresh processes (imports
    and solver builds included), wall time per trajectory of each command over all tables; the
    share feasible afterwards and whether feasible inputs came back unchanged."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    import pyarrow as pa
    import pyarrow.parquet as pq

    lim = default_limits("vehicle")
    by_T: dict[int, list[np.ndarray]] = {}
    for y in fams.values():
        by_T.setdefault(y.shape[1], []).append(y)
    walls = {"project": 0.0, "audit": 0.0}
    inputs, outs = [], []
    for T_, ys in by_T.items():
        Y = np.concatenate(ys)
        n, T_ = Y.shape[:2]
        ids = np.repeat([f"t{i}" for i in range(n)], T_)
        steps = np.tile(np.arange(T_), n)
        with tempfile.TemporaryDirectory() as tmp:
            src, out = Path(tmp) / "families.parquet", Path(tmp) / "projected.parquet"
            cols = {"track_id": ids, "mode": np.zeros(n * T_, np.int64), "step": steps}
            pq.write_table(pa.table(cols | {"x_m": Y[..., 0].ravel(), "y_m": Y[..., 1].ravel()}), src)
            for name, cmd in (
                (
                    "project",
                    ["project", str(src), "--dt", str(DT), "--out", str(out), "--workers", "2", "--no-progress"],
                ),
                ("audit", ["audit", str(out), "--dt", str(DT)]),
            ):
                t0 = time.perf_counter()
                proc = subprocess.run([sys.executable, "-m", "kinprior", *cmd], capture_output=True, text=True)
                walls[name] += time.perf_counter() - t0
                if proc.returncode not in (0, 1) or "Traceback" in proc.stderr:
                    print(f"kinprior {name} exited {proc.returncode}: {proc.stderr.strip()[-400:]}")
                    return
            table = pq.read_table(out).to_pydict()
        got: dict[str, list] = {}
        for tid, step, x, y in zip(table["track_id"], table["step"], table["x_m"], table["y_m"]):
            got.setdefault(tid, []).append((step, x, y))
        outs += [np.array(sorted(got[f"t{i}"]))[:, 1:] for i in range(n)]
        inputs += list(Y)
    n = len(inputs)
    feas_in = np.array([bool(is_feasible(y, DT, lim, dtype=np.float64)) for y in inputs])
    feas_out = np.array([bool(is_feasible(p, DT, lim, dtype=np.float64)) for p in outs])
    untouched = all(np.array_equal(p, y) for p, y, f in zip(outs, inputs, feas_in) if f)
    print(
        f"CLI, {n} trajectories in {len(by_T)} tables: kinprior project --workers 2 "
        f"{1e3 * walls['project'] / n:.1f} ms + kinprior audit {1e3 * walls['audit'] / n:.1f} ms wall per "
        f"trajectory (fresh processes); {100 * feas_out.mean():.2f} % feasible after, "
        f"feasible inputs untouched: {untouched}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument(
        "--repeat", type=int, default=3, help="runs of each interior-point row; the run of median wall time is reported"
    )
    parser.add_argument(
        "--families",
        type=int,
        default=0,
        metavar="N",
        help="instead: N trajectories of each family of tests.families, projected with 2 workers",
    )
    args = parser.parse_args(argv)
    lim = default_limits("vehicle")
    if args.families:
        return families(args.families, lim)
    Y = make(args.n)
    infeasible = ~is_feasible(Y, DT, lim, dtype=np.float64)
    Y = Y[infeasible]
    print(f"{args.n} trajectories, {len(Y)} infeasible (vehicle limits); projecting those")
    project(Y[:2], DT, lim)  # build and cache the solvers once, as a user's first call does
    project(Y[:1], DT, lim, solver="ipopt")
    runs = []
    for name, kw, n_rep in (
        ("kinprior ipm", {}, args.repeat),
        ("kinprior ipm, 2 workers", {"workers": 2}, args.repeat),
        ("kinprior ipopt", {"solver": "ipopt"}, 1),
    ):
        tries = []
        for _ in range(n_rep):  # the same results each time; only the times differ
            t0 = time.perf_counter()
            r = project(Y, DT, lim, **kw)
            tries.append((time.perf_counter() - t0, r))
        tries.sort(key=lambda t: t[0])
        wall, r = tries[len(tries) // 2]  # the run of median wall time
        runs.append((name, r.trajectories_m, r.success, r.solve_time_s, r))
        print(
            f"{name}: wall time {wall:.2f} s for {len(Y)} trajectories = {1e3 * wall / len(Y):.1f} ms each on average"
            + (f" (median of {n_rep} runs: {', '.join(f'{t:.2f}' for t, _ in tries)} s)" if n_rep > 1 else "")
        )
    base, base_ok, base_t = [], [], []
    for y in Y:
        t0 = time.perf_counter()
        P, ok = opti_anew(y, lim)
        base_t.append(time.perf_counter() - t0)
        base.append(P)
        base_ok.append(ok)
    base = np.stack(base)
    base_ok = np.array(base_ok)
    runs.append(("Opti + IPOPT anew", base, base_ok, np.array(base_t), None))

    def dist(P):
        return np.sqrt(((P - Y) ** 2).sum(axis=(1, 2)))

    print(
        f"{'solver':<26} {'median ms':>10} {'mean ms':>8} {'p90 ms':>8} {'success':>8} {'passes audit':>13} "
        f"{'dist / baseline: median':>24} {'max':>8} {'<= 1.01':>8} {'< 0.99':>7}"
    )
    for name, P, ok, times, _ in runs:
        audit_ok = is_feasible(P, DT, lim, dtype=np.float64)
        sel = base_ok & ok
        ratio = dist(P)[sel] / dist(base)[sel]
        print(
            f"{name:<26} {1e3 * np.median(times):>10.1f} {1e3 * np.mean(times):>8.1f} "
            f"{1e3 * np.percentile(times, 90):>8.1f} {100 * ok.mean():>7.1f}% "
            f"{100 * audit_ok.mean():>12.1f}% {np.median(ratio):>24.4f} {ratio.max():>8.4f} "
            f"{100 * (ratio <= 1.01).mean():>7.1f}% "
            f"{100 * (ratio < 0.99).mean():>6.1f}%"
        )
    speedup = [np.median(runs[3][3]) / np.median(runs[k][3]) for k in (0, 1)]
    print(
        f"median time, Opti + IPOPT anew over kinprior ipm: {speedup[0]:.1f}x on one process, "
        f"{speedup[1]:.1f}x with 2 workers"
    )
    r_ipm = runs[0][4]
    by_ipm = np.array([s == "ipm" for s in r_ipm.solver])
    print(
        f"kinprior ipm: {100 * by_ipm.mean():.1f}% solved by the interior point, the rest handed to IPOPT; "
        f"iterations median {int(np.median(r_ipm.iterations[by_ipm]))}"
    )
    print(f"kinprior ipopt: IPOPT iterations median {int(np.median(runs[2][4].iterations))}")
    # the hand-off: IPOPT on what the interior point leaves, from its last iterate or from the input
    from kinprior.projection import loop
    from kinprior.projection.bounds import BOUND_MARGIN, curvature_gate
    from kinprior.projection.ipopt import project_with_ipopt

    gate = curvature_gate(Y, None, DT, lim)
    t0 = time.perf_counter()
    res = loop.solve(Y, None, DT, lim, np.ones(T), gate, BOUND_MARGIN)
    t_one = time.perf_counter() - t0
    halves = np.array_split(np.arange(len(Y)), 2)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=2) as pool:
        list(
            pool.map(
                loop.solve,
                [Y[j] for j in halves],
                [None, None],
                [DT, DT],
                [lim, lim],
                [np.ones(T)] * 2,
                [gate[j] for j in halves],
                [BOUND_MARGIN] * 2,
            )
        )
    t_two = time.perf_counter() - t0
    print(
        f"interior point alone (no hand-off): {1e3 * t_one / len(Y):.1f} ms per trajectory on one process, "
        f"{1e3 * t_two / len(Y):.1f} ms wall per trajectory on two"
    )
    left = np.flatnonzero(~(res.converged & is_feasible(res.x_m, DT, lim, dtype=np.float64)))
    for name, start in (("its last iterate", lambda i: res.x_m[i]), ("the input", lambda i: None)):
        t0 = time.perf_counter()
        solved = sum(project_with_ipopt(Y[i], None, DT, lim, np.ones(T), start(i))[1] for i in left)
        print(
            f"hand-off of the {left.size} inputs the interior point left, IPOPT from {name}: "
            f"{time.perf_counter() - t0:.1f} s, {solved} solved"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
