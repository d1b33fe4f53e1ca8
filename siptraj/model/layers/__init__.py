"""Building blocks written once and reused by every module (pure PyTorch, no CUDA-only op)."""

from siptraj.model.layers.attention import (
    AttentionBlock,
    MultiHeadAttention,
    gather_neighbours,
    masked_softmax,
    nearest,
)
from siptraj.model.layers.deformable import DeformableBEVAttention, target_to_grid
from siptraj.model.layers.film import FiLM
from siptraj.model.layers.gate import GatedFusion, GatedResidual
from siptraj.model.layers.mlp import MLP, FeedForward
from siptraj.model.layers.position import SinusoidalPositionEncoder, sinusoidal_encoding

__all__ = [
    "AttentionBlock",
    "DeformableBEVAttention",
    "FeedForward",
    "FiLM",
    "GatedFusion",
    "GatedResidual",
    "MLP",
    "MultiHeadAttention",
    "SinusoidalPositionEncoder",
    "gather_neighbours",
    "masked_softmax",
    "nearest",
    "sinusoidal_encoding",
    "target_to_grid",
]
