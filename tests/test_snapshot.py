"""The outputs of every public entry point are those recorded in ``tests/fixtures/snapshot.json``
before the restructuring of issue 25 (``tests/snapshot.py`` says what is run). On the machine that
wrote the record they agree bit for bit (``python -m validation.snapshot --against
tests/fixtures/snapshot.json``); here floating values are allowed a relative 1e-5, for a
machine whose kernels round differently."""

from __future__ import annotations

import json
from pathlib import Path

from tests import snapshot

RECORD = Path(__file__).resolve().parent / "fixtures" / "snapshot.json"


def test_every_output_is_the_recorded_one(tmp_path):
    before = json.loads(RECORD.read_text())
    now = snapshot.fingerprints(snapshot.compute_snapshot(tmp_path))
    bad = snapshot.differences(before, now, rtol=1e-5)
    assert not bad, f"{len(bad)} of {len(before)} outputs changed:\n" + "\n".join(bad[:40])


def test_the_comparison_sees_a_one_bit_change():
    import numpy as np

    a = np.linspace(0.0, 1.0, 11)
    b = a.copy()
    b[3] = np.nextafter(b[3], 2.0)
    fa, fb = snapshot.fingerprint(a), snapshot.fingerprint(b)
    assert snapshot.differences({"x": fa}, {"x": fb}) == ["x: differs"]
    assert snapshot.differences({"x": fa}, {"x": fb}, rtol=1e-5) == []
    b[0] = 0.5
    assert snapshot.differences({"x": fa}, {"x": snapshot.fingerprint(b)}, rtol=1e-5)
    assert snapshot.differences({"x": fa}, {}) == ["x: missing"]
    assert snapshot.differences({"x": fa}, {"x": snapshot.fingerprint(a.astype(np.float32))})
