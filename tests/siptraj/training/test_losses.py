"""SIPTraj's loss terms on hand-made cases."""

from __future__ import annotations

import math

import torch

from siptraj.training.losses import gaussian_nll, last_valid, positive_mode


def test_gaussian_nll_hand_values():
    g = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0]])
    assert torch.allclose(gaussian_nll(g, torch.zeros(1, 2)), torch.tensor([math.log(2 * math.pi)]))
    # sx = e, sy = 1, rho = 0, error (e, 1): log(2 pi) + 1 + 0 + (1 + 1) / 2
    g = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0]])
    assert torch.allclose(gaussian_nll(g, torch.tensor([[math.e, 1.0]])), torch.tensor([math.log(2 * math.pi) + 2.0]))
    # rho = 0.5 with unit scales, error (1, 1): 0.5 log(0.75) + (1 + 1 - 1) / 1.5
    g = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.5]])
    want = math.log(2 * math.pi) + 0.5 * math.log(0.75) + 1.0 / 1.5
    assert torch.allclose(gaussian_nll(g, torch.tensor([[1.0, 1.0]])), torch.tensor([want]))


def test_positive_mode_and_last_valid():
    fut = torch.tensor([[[1.0, 0.0], [2.0, 0.0], [9.0, 9.0]]])
    mask = torch.tensor([[True, True, False]])
    assert torch.equal(last_valid(fut, mask), torch.tensor([[2.0, 0.0]]))
    intention = torch.tensor([[[10.0, 0.0], [2.5, 0.5], [-3.0, 0.0]]])
    assert positive_mode(intention, fut, mask).tolist() == [1]
