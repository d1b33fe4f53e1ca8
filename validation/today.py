"""The network as it computed before the issue on training speed (#22): every benchmark's ``today``.

:func:`todays_model` switches a :class:`siptraj.SIPTraj` back to the former computation of each
change made for speed, the same weights and the same function up to float rounding (each change
is tested equal to its former path):

* every deformable attention samples the BEV by ``grid_sample`` and the adapter hands the map out
  in its input layout (``gather_min_channels``, ``channels_last``); the benchmarks also give
  ``today`` its batches in the loader's former layout (``Split.batch(rows, channels_last=False)``),
  which a network switch cannot undo;
* the conv adapter's 1x1 layer runs on the whole map (``defer_pointwise``), and each deformable
  attention has its own dense gradient of the BEV rows (``share_row_gradient``);
* every dense attention runs the fused ``scaled_dot_product_attention`` (``explicit_max_keys = 0``);
* gathered keys and values are projected one by one (``fold_gathered``);
* PCAR's coupling and the pre-encoder's ``poly_mid`` act on the concatenation (``factored``).

What the step does besides the network (the NaN fill of new tensors, the physics losses'
composition, the allocator) is :mod:`validation.step_time`'s.
"""

from __future__ import annotations

from torch import nn

from siptraj.model.layers.attention import MultiHeadAttention
from siptraj.model.layers.deformable import DeformableBEVAttention
from siptraj.model.modules.pcar import PCAR
from siptraj.model.modules.pre_encoder import PreEncoder


def todays_model(model: nn.Module) -> nn.Module:
    """``model`` (a :class:`siptraj.SIPTraj`) switched to the former computation, in place; returned."""
    adapter = getattr(model, "bev_adapter", None)
    if adapter is not None:
        adapter.defer_pointwise = False
        adapter.channels_last = False
        adapter.share_row_gradient = False
    for m in model.modules():
        if isinstance(m, DeformableBEVAttention):
            m.gather_min_channels = 10**9
        elif isinstance(m, MultiHeadAttention):
            m.explicit_max_keys = 0
            m.fold_gathered = False
        elif isinstance(m, (PCAR, PreEncoder)):
            m.factored = False
    return model
