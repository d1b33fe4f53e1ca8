"""SIPTraj: map-free trajectory prediction with a hierarchical agent-scene encoder over a BEV
feature map and a physics-guided iterative decoder, trained with kinprior's losses.

Entry points::

    cfg = siptraj.SIPTrajConfig.preset("cpu")            # or "paper"; cfg.replace(use_bev=False) for switches
    model = siptraj.SIPTraj(cfg)                         # an nn.Module
    out = model(siptraj.example_batch(cfg, batch_size=2, seed=0))
    out.trajectories  # (B, K, T_f, 2)     out.probabilities  # (B, K)
"""

from siptraj.config import AGENT_FEATURES, ConfigError, SIPTrajConfig
from siptraj.data.batch import Batch, BatchError, collate
from siptraj.data.example import example_batch
from siptraj.evaluation import metrics  # siptraj.metrics: the metrics module
from siptraj.model.network import SIPTraj, SIPTrajOutput
from siptraj.training import losses  # siptraj.losses: the training objective's module
from siptraj.training.losses import siptraj_loss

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
