"""SIPTraj: map-free trajectory prediction with a hierarchical agent-scene encoder over a BEV
feature map and a physics-guided iterative decoder, trained with kinprior's losses.

Entry points::

    cfg = siptraj.SIPTrajConfig.preset("cpu")            # or "paper"; dataclasses.replace for switches
    model = siptraj.SIPTraj(cfg)                         # an nn.Module
    out = model(siptraj.example_batch(cfg, batch_size=2, seed=0))
    out.trajectories  # (B, K, T_f, 2)     out.probabilities  # (B, K)
"""

from siptraj import losses, metrics  # noqa: E402  (submodules users reach as siptraj.losses, siptraj.metrics)
from siptraj.batch import Batch, BatchError, collate, example_batch
from siptraj.config import AGENT_FEATURES, ConfigError, SIPTrajConfig
from siptraj.losses import siptraj_loss
from siptraj.model import SIPTraj, SIPTrajOutput

__all__ = [
    "AGENT_FEATURES",
    "Batch",
    "BatchError",
    "ConfigError",
    "SIPTraj",
    "SIPTrajConfig",
    "SIPTrajOutput",
    "collate",
    "example_batch",
    "losses",
    "metrics",
    "siptraj_loss",
]
