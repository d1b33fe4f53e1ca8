"""A tiny array-namespace shim so one function body runs on numpy, torch and CasADi.

The kinematic definitions in :mod:`kinprior.kinematics` work on *components*: a 2-D trajectory
is split into its x and y series, each a "time series" whose **last axis is time**:

* numpy / torch: arrays of shape ``(..., T)`` (any batch shape in front),
* CasADi: column vectors ``SX``/``MX``/``DM`` of shape ``(T, 1)`` (CasADi has no batch axes).

Every operation the definitions need is one method here: slicing along time, concatenation
along time, elementwise arithmetic (the operators work natively on all three), ``sqrt``,
``atan2`` and ``power``. Nothing else may be used inside a definition.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["Backend", "backend_of", "TORCH_SQRT_FLOOR"]

#: torch's sqrt is evaluated as ``sqrt(max(x, floor))``: sqrt has an infinite derivative at 0,
#: which turns into NaN gradients for a trajectory at standstill. 1e-30 changes values by <= 1e-15.
TORCH_SQRT_FLOOR = 1e-30


class Backend:
    """Operations on time series, dispatched on the array library.

    Attributes:
        name: ``"numpy"``, ``"torch"`` or ``"casadi"``.
    """

    def __init__(self, name: str) -> None:
        if name not in ("numpy", "torch", "casadi"):
            raise ValueError(f"backend must be 'numpy', 'torch' or 'casadi', got {name!r}")
        self.name = name

    # --- splitting a (..., T, 2) trajectory into components and back -------------------------
    def components(self, p: Any) -> tuple[Any, Any]:
        """(..., T, 2) -> x (..., T), y (..., T); CasADi (T, 2) -> two (T, 1) columns."""
        if self.name == "casadi":
            return p[:, 0], p[:, 1]
        return p[..., 0], p[..., 1]

    def stack2(self, x: Any, y: Any) -> Any:
        """Inverse of :meth:`components`: x, y (..., T) -> (..., T, 2)."""
        if self.name == "casadi":
            import casadi

            return casadi.horzcat(x, y)
        if self.name == "torch":
            import torch

            return torch.stack((x, y), dim=-1)
        return np.stack((x, y), axis=-1)

    def stack_points(self, points: list[Any]) -> Any:
        """n points (..., 2) -> (..., n, 2) (numpy / torch)."""
        if self.name == "casadi":
            raise TypeError("stack_points: numpy or torch only")
        if self.name == "torch":
            import torch

            return torch.stack(points, dim=-2)
        return np.stack(points, axis=-2)

    # --- time axis ----------------------------------------------------------------------------
    def tslice(self, x: Any, start: int | None, stop: int | None) -> Any:
        """``x[..., start:stop]`` along time."""
        if self.name == "casadi":
            return x[slice(start, stop)]
        return x[..., start:stop]

    def tlen(self, x: Any) -> int:
        """Number of time steps of a series."""
        if self.name == "casadi":
            return int(x.shape[0])
        return int(x.shape[-1])

    def tconcat(self, a: Any, b: Any) -> Any:
        """Concatenate two series along time (batch shapes must broadcast-match exactly)."""
        if self.name == "casadi":
            import casadi

            return casadi.vertcat(a, b)
        if self.name == "torch":
            import torch

            return torch.cat((a, b), dim=-1)
        return np.concatenate((a, b), axis=-1)

    # --- elementwise functions ------------------------------------------------------------------
    def sqrt(self, x: Any) -> Any:
        """Elementwise square root (torch: floored at ``TORCH_SQRT_FLOOR`` for finite gradients at 0)."""
        if self.name == "casadi":
            import casadi

            return casadi.sqrt(x)
        if self.name == "torch":
            import torch

            # clamped so that the gradient at exactly 0 is 0, not NaN (value there: 1e-15)
            return torch.sqrt(torch.clamp(x, min=TORCH_SQRT_FLOOR))
        return np.sqrt(x)

    def atan2(self, y: Any, x: Any) -> Any:
        """Elementwise ``atan2(y, x)`` in rad."""
        if self.name == "casadi":
            import casadi

            return casadi.atan2(y, x)
        if self.name == "torch":
            import torch

            return torch.atan2(y, x)
        return np.arctan2(y, x)


_NUMPY = Backend("numpy")
_TORCH = Backend("torch")
_CASADI = Backend("casadi")


def backend_of(x: Any) -> Backend:
    """The backend for an array: numpy (also lists / scalars), torch tensors, CasADi SX/MX/DM.

    torch and casadi are detected by module name so importing kinprior never imports them.
    """
    module = type(x).__module__.split(".")[0]
    if module == "torch":
        return _TORCH
    if module == "casadi":
        return _CASADI
    return _NUMPY


def prepend_history(xp: Backend, history: Any, series: Any) -> Any:
    """Concatenate a history series before ``series`` along time.

    numpy / torch: the history's batch shape is broadcast to the series' batch shape, so one
    history (H,) can serve a batch of K modes (K, T). CasADi: a numpy history becomes a DM.
    """
    if xp.name == "casadi":
        import casadi

        return casadi.vertcat(casadi.DM(np.asarray(history, dtype=float).ravel()), series)  # a column
    if xp.name == "torch":
        import torch

        history = torch.as_tensor(history, dtype=series.dtype, device=series.device)
        history = history.expand(*series.shape[:-1], history.shape[-1])
        return torch.cat((history, series), dim=-1)
    history = np.asarray(history, dtype=np.result_type(series, np.float64))
    history = np.broadcast_to(history, series.shape[:-1] + history.shape[-1:])
    return np.concatenate((history, series), axis=-1)
