"""Per trajectory family of :mod:`tests.families` (the generators live with the tests, which use
them too), the share beyond the vehicle limits.

    python -m validation.families
"""

from __future__ import annotations

from tests.families import make_families


def main() -> int:
    from kinprior.feasibility.strict import is_feasible

    for name, y in make_families(200).items():
        print(f"{name:<20} T={y.shape[1]:<4} beyond the vehicle limits: {100 * (~is_feasible(y, 0.1)).mean():5.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
