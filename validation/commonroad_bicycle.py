"""Cross-check kinprior's kinematic bicycle against CommonRoad's kinematic single-track model.

``vehiclemodels.vehicle_dynamics_ks`` (rear-axle reference, states x, y, steering angle, speed,
yaw; inputs steering rate and acceleration) is integrated with scipy's ``solve_ivp`` (RK45,
rtol 1e-10) under piecewise-constant acceleration and a steering angle held per segment (steering
rate 0, steering state reset between segments), for random cases within the model's constraints;
kinprior's :func:`kinprior.dynamics.models.rollout_bicycle` gets the same controls. Reports the maximum
position difference over 6 s.

Needs ``pip install commonroad-vehicle-models`` (for this script only; not a dependency).
Run: ``.venv/bin/python -m validation.commonroad_bicycle [--cases 50]``
"""

from __future__ import annotations

import argparse

import numpy as np

from kinprior.dynamics.models import rollout_bicycle


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=50)
    parser.add_argument("--substeps", type=int, default=4)
    args = parser.parse_args(argv)
    try:
        from scipy.integrate import solve_ivp
        from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
        from vehiclemodels.vehicle_dynamics_ks import vehicle_dynamics_ks
    except ImportError:
        print("needs: .venv/bin/pip install commonroad-vehicle-models")
        return 2
    p = parameters_vehicle2()
    L = p.a + p.b
    rng = np.random.default_rng(0)
    dt, steps, seg = 0.1, 60, 10
    worst = []
    for _ in range(args.cases):
        v0 = rng.uniform(3, 25)
        yaw0 = rng.uniform(-3, 3)
        x = np.array([0.0, 0.0, 0.0, v0, yaw0])  # x, y, steering, v, yaw
        controls = np.zeros((steps, 2))
        ref = []
        for s in range(steps // seg):
            delta = rng.uniform(-0.25, 0.25) * min(1.0, 8.0 / max(x[3], 1.0))
            accel = rng.uniform(-3.0, 2.0)
            x[2] = delta
            controls[s * seg : (s + 1) * seg] = [accel, delta]
            for _k in range(seg):
                sol = solve_ivp(
                    lambda t, z, accel=accel: vehicle_dynamics_ks(z, [0.0, accel], p),
                    (0, dt),
                    x,
                    rtol=1e-10,
                    atol=1e-10,
                )
                x = sol.y[:, -1]
                ref.append(x.copy())
        ref = np.array(ref)
        ours = rollout_bicycle(np.array([0.0, 0.0, yaw0, v0]), controls, dt, L, substeps=args.substeps)[1:]
        worst.append(np.linalg.norm(ours[:, :2] - ref[:, :2], axis=1).max())
    worst = np.array(worst)
    print(f"{args.cases} cases, 6 s, L = {L:.3f} m (CommonRoad vehicle 2), RK4 with {args.substeps} substeps per 0.1 s")
    print(f"max position difference: median {np.median(worst):.2e} m, max {worst.max():.2e} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
