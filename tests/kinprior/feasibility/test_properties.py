"""A quick subset of the property-based campaign (``validation/fuzz_campaign.py``): the same
properties and strategies, a few dozen generated cases per entry point, derandomised so a run is
reproducible. The full campaign (10,000 cases per entry point) and its figures are in
``docs/validation.md``."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, settings  # noqa: E402

from tests.fuzz import MIN_JUDGED_SHARE, TALLY, build, judged_cases  # noqa: E402

QUICK = {
    "readers": 40,
    "describe": 20,
    "audit": 15,
    "project": 8,
    "audit_api": 60,
    "kinematics": 20,
    "losses": 10,
    "losses_nan_inputs": 10,
}


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("entry", sorted(QUICK))
def test_property_quick_subset(entry, tmp_path):
    before = dict(TALLY.counts.get(entry, {}))
    test = settings(
        max_examples=QUICK[entry],
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )(build(entry, tmp_path))
    test()
    now = TALLY.counts.get(entry, {})
    counts = {k: n - before.get(k, 0) for k, n in now.items()}
    ran = sum(counts.values())
    assert ran >= QUICK[entry] // 2  # the property ran (not every case filtered away)
    # and judged outputs, not only rejected inputs (a reader refusing everything would fail here)
    assert judged_cases(entry, counts) >= MIN_JUDGED_SHARE[entry] * ran, counts


def test_the_judged_share_counts_only_judgments():
    assert judged_cases("readers", {"read": 3, "rejected": 9}) == 3
    assert judged_cases("audit", {"exit 0": 1, "exit 1": 2, "exit 2": 7}) == 3
    assert judged_cases("losses_nan_inputs", {"NaN target rejected": 4}) == 4
    assert judged_cases("readers", {"rejected": 40}) < MIN_JUDGED_SHARE["readers"] * 40


@pytest.mark.parametrize("where", ["target", "history"])
def test_losses_reject_nan_target_and_history(where):
    torch = pytest.importorskip("torch")
    from kinprior.losses import physics_losses

    pred = torch.tensor(np.stack([np.arange(8) * 1.0, np.zeros(8)], -1)[None])
    target, hist = pred + 0.1, pred[:, :3] - 0.3
    (target if where == "target" else hist)[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        physics_losses(pred, target, 0.1, history=hist)
