"""The BEV as a batch hands it to the model: values of the stored maps, laid out channels-last
from 16 channels (what the deformable attentions gather), the former (C, H, W) layout below."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import siptraj
from siptraj.data.dataset import DatasetError, bev_tensor


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_both_layouts_hold_the_same_values_bit_for_bit(dtype):
    rng = np.random.default_rng(0)
    raw = (rng.integers(0, 256, (3, 20, 7, 9)) if dtype == np.uint8 else rng.normal(size=(3, 20, 7, 9))).astype(dtype)
    last, first = bev_tensor(raw), bev_tensor(raw, channels_last=False)
    assert last.shape == first.shape == (3, 20, 7, 9) and last.dtype == first.dtype == torch.float32
    assert last.is_contiguous(memory_format=torch.channels_last) and not last.is_contiguous()
    assert first.is_contiguous()
    assert torch.equal(last, first)
    expected = raw.astype(np.float64) / (255.0 if dtype == np.uint8 else 1.0)  # an oracle of its own
    assert np.allclose(last.numpy(), expected, rtol=1e-6, atol=1e-7)


def test_few_channels_keep_the_stored_layout_and_a_flat_array_is_refused():
    raw = np.zeros((2, 6, 4, 4), np.uint8)
    assert bev_tensor(raw).is_contiguous()
    with pytest.raises(DatasetError, match=r"bev: expected stored maps \(B, C, H, W\)"):
        bev_tensor(np.zeros((6, 4, 4), np.uint8))


@pytest.mark.parametrize("former", [False, True], ids=["gather", "grid_sample"])
def test_a_channels_last_batch_gives_the_same_modes(former):
    """A model whose map has 16 channels (the linear adapter, as the paper preset) gives the same
    outputs from either layout: the gather path (the adapter lays the map out channels-last
    itself otherwise) and the former grid_sample path (validation.today), which reads either."""
    from validation.today import todays_model

    cfg = siptraj.SIPTrajConfig.preset("cpu").replace(bev_channels=16, bev_adapter="linear")
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg).eval()
    if former:
        todays_model(model)
    batch = siptraj.example_batch(cfg, 2, seed=3)
    stored = batch.bev.numpy().copy()
    with torch.inference_mode():
        outs = [
            model(dataclasses.replace(batch, bev=bev_tensor(stored, channels_last=layout))).trajectories
            for layout in (False, True)
        ]
    assert torch.allclose(outs[0], outs[1], atol=1e-6)
