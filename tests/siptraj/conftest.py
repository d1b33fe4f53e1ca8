"""Shared fixtures of the siptraj tests: a tiny config and a small synthetic benchmark generated
once per session (the data, training and command-line tests read it)."""

from __future__ import annotations

import pytest

from siptraj.data.bench.generate import generate_split
from tests.siptraj.helpers import TINY


@pytest.fixture(scope="session")
def tiny_bench(tmp_path_factory):
    """A benchmark cache of TINY's contract: 48 train and 16 val samples, seed 3."""
    root = tmp_path_factory.mktemp("bench")
    generate_split(root, "train", 48, TINY.data, seed=3, workers=1, progress=False)
    generate_split(root, "val", 16, TINY.data, seed=3, workers=1, progress=False)
    return root
