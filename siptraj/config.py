"""SIPTraj configuration: one frozen dataclass, two presets, TOML loading, field validation.

Use ``SIPTrajConfig.preset("paper")`` or ``preset("cpu")`` and ``dataclasses.replace`` for the
ablation switches of the paper's tables::

    A1 = replace(cfg, s2a_rel=False, gsf=False)    # A2S only, scene memory pooled onto agents
    A2 = replace(cfg, gsf=False)                   # + scene-to-agent grounding and relations
    A3 = cfg                                       # + global scene-context fusion (full HASE)
    B1 = replace(cfg, physics_query=False)         # no physics descriptor in the decoder
    B2 = replace(cfg, physics_losses=False)        # trained without kinprior's losses
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "SIPTrajConfig", "AGENT_FEATURES", "N_AGENT_FEATURES"]

#: Per-step agent features of ``agent_hist`` in this order (see docs/siptraj.md).
AGENT_FEATURES: tuple[str, ...] = (
    "x_m",
    "y_m",
    "vx_mps",
    "vy_mps",
    "ax_mps2",
    "ay_mps2",
    "sin_heading",
    "cos_heading",
    "length_m",
    "width_m",
    "is_vehicle",
    "is_large_vehicle",
    "is_cyclist",
    "is_pedestrian",
    "is_other",
    "is_target",
    "is_ego",
    "time_s",
)
N_AGENT_FEATURES = len(AGENT_FEATURES)


class ConfigError(ValueError):
    """A configuration field has a wrong value or type; the message names the field."""


@dataclass(frozen=True)
class SIPTrajConfig:
    """Every choice of the model, its data contract, its losses and its ablations.

    Data contract: ``dt_s`` step, ``history_steps`` T_h (current step included),
    ``future_steps`` T_f, ``max_agents`` N, BEV ``bev_channels`` x ``bev_height`` x ``bev_width``
    at ``bev_resolution_m`` per cell.
    """

    name: str = "cpu"
    # data contract
    dt_s: float = 0.2
    history_steps: int = 11
    future_steps: int = 20
    max_agents: int = 16
    bev_channels: int = 6
    bev_height: int = 64
    bev_width: int = 64
    bev_resolution_m: float = 1.25
    # sizes
    hidden_dim: int = 64
    n_heads: int = 4
    temporal_layers: int = 1
    social_layers: int = 1
    n_scene_queries: int = 64  # M, a square grid
    scene_extent_m: float = 40.0  # the grid of scene references spans +-extent around the target
    scene_layers: int = 1
    k_scene: int = 8  # K_s
    k_neighbours: int = 4  # K_n
    relation_sigma_m: float = 20.0  # sigma_d of the distance decay
    relation_alpha: float = 1.0  # initial value of the learnable residual scale alpha
    n_modes: int = 10  # K
    n_anchors: int = 32  # P
    decoder_layers: int = 2  # N_dec
    deform_points: int = 4
    deform_offset_m: float = 4.0
    dropout: float = 0.0
    trajectory_init: str = "linear"  # "linear" (paper) or "kinematic" (bicycle + LQR toward I)
    bev_adapter: str = "conv"  # "conv" (raw sensor-like channels) or "linear" (backbone features)
    pcar_dim: int = 64  # width of PCAR's trajectory tokens
    trajectory_basis: int = 8  # 0: per-step residuals (paper); n: projected onto n cubic B-splines
    output_head: str = "positions"  # "positions" (paper) or "bounded_rollout" (controls integrated by kinprior)
    # what predict() makes of the modes (docs/argoverse1.md, "feasible output"): "none"; "project":
    # every mode strictly infeasible after the target's state projected onto the class's feasible
    # set after it (kinprior.project), a mode the solver leaves tracked by kinprior.track_rollout;
    # "track": every mode tracked by kinprior.track_rollout from the state, in forward (eval mode)
    feasible_output: str = "none"
    # ablation switches
    a2s: bool = True
    s2a_rel: bool = True
    gsf: bool = True
    physics_query: bool = True
    physics_losses: bool = True
    use_bev: bool = True
    dense_future: bool = True
    # loss weights
    w_nll: float = 1.0
    w_cls: float = 1.0
    w_pcar: float = 1.0
    w_intention: float = 1.0
    w_dense: float = 0.5
    lambda_a: float = 0.05
    lambda_j: float = 0.005
    lambda_c: float = 1.0
    physics_feasibility_weight: float = 1.0
    w_feasibility_all: float = 1.0  # limits' hinges on every mode (0: the paper's selected mode only)
    physics_history_steps: int = 3

    # ------------------------------------------------------------------ construction
    @classmethod
    def preset(cls, name: str) -> "SIPTrajConfig":
        """``"paper"`` (the paper's sizes), ``"cpu"`` (trains on 2 cores in minutes) or ``"av1"``
        (Argoverse 1 forecasting: 0.1 s, 20 / 30 steps, K = 6)."""
        if name == "cpu":
            return cls(output_head="bounded_rollout")
        if name == "paper":
            return cls(
                name="paper",
                dt_s=0.1,
                history_steps=21,
                future_steps=60,
                max_agents=32,
                bev_channels=256,
                bev_height=128,
                bev_width=128,
                bev_resolution_m=0.8,
                hidden_dim=256,
                n_heads=8,
                temporal_layers=1,
                social_layers=2,
                n_scene_queries=256,
                scene_extent_m=51.2,
                scene_layers=3,
                k_scene=16,
                k_neighbours=8,
                n_modes=10,
                n_anchors=64,
                decoder_layers=6,
                deform_points=4,
                deform_offset_m=4.0,
                bev_adapter="linear",
                pcar_dim=128,
                trajectory_basis=0,
                output_head="positions",
            )
        if name == "av1":
            # Argoverse 1 forecasting (docs/argoverse1.md): 10 Hz, 20 observed + 30 future frames,
            # K = 6 (the benchmark's), sized to train on 2 cores within a time budget. The data
            # carries a track-derived BEV 64 x 48 cells of 1.25 m (80 m along the target's heading,
            # 60 m across), but use_bev is off: a step costs 0.41 s without the BEV branch against
            # 0.67 s with it, and with the same 25-minute budget the BEV-free network reached
            # minADE6 1.255 / minFDE6 2.380 on the validation split against 1.390 / 2.780 with the
            # BEV (docs/argoverse1.md, with its caveat on the machine's speed). feasible_output
            # "project": every mode strictly feasible alone and after the target's state for
            # +0.007 m of minADE6 (three seeds, paired; the bounded head is 0.09 m behind,
            # docs/argoverse1.md, Physics on real motion).
            return cls(
                name="av1",
                dt_s=0.1,
                history_steps=20,
                future_steps=30,
                max_agents=16,
                bev_channels=6,
                bev_height=48,
                bev_width=64,
                bev_resolution_m=1.25,
                hidden_dim=48,
                n_heads=4,
                n_scene_queries=25,
                scene_extent_m=36.0,
                n_modes=6,
                n_anchors=36,
                decoder_layers=2,
                trajectory_basis=8,
                pcar_dim=32,
                physics_history_steps=3,
                use_bev=False,
                feasible_output="project",
            )
        raise ConfigError(f"preset: unknown preset {name!r}; expected one of 'paper', 'cpu', 'av1'")

    @classmethod
    def from_dict(cls, values: dict[str, Any], base: "SIPTrajConfig | None" = None) -> "SIPTrajConfig":
        """Override ``base`` (or the preset named by ``values['preset']``, default ``cpu``)."""
        values = dict(values)
        if base is None:
            base = cls.preset(str(values.pop("preset", "cpu")))
        else:
            values.pop("preset", None)
        known = {f.name: f for f in fields(cls)}
        for key in values:
            if key not in known:
                raise ConfigError(f"{key}: unknown config field; expected one of {sorted(known)}")
        return dataclasses.replace(base, **values)

    @classmethod
    def from_toml(cls, path: str | Path) -> "SIPTrajConfig":
        """Load ``preset = "..."`` plus field overrides (a ``[model]`` table or top-level keys)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read config: {exc}") from exc
        if "model" in data:
            data = {**{k: v for k, v in data.items() if k != "model"}, **data["model"]}
        try:
            return cls.from_dict(data)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc

    def to_dict(self) -> dict[str, Any]:
        """The config as a JSON-serialisable dict (field name -> value)."""
        return dataclasses.asdict(self)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            kind = f.type if isinstance(f.type, str) else f.type.__name__
            if kind == "bool" and not isinstance(value, bool):
                raise ConfigError(f"{f.name}: expected true or false, got {value!r}")
            if kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
                raise ConfigError(f"{f.name}: expected an integer, got {value!r}")
            if kind == "float":
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                    raise ConfigError(f"{f.name}: expected a finite number, got {value!r}")
                object.__setattr__(self, f.name, float(value))
            if kind == "str" and not isinstance(value, str):
                raise ConfigError(f"{f.name}: expected a string, got {value!r}")
        positive = ("dt_s", "bev_resolution_m", "scene_extent_m", "relation_sigma_m", "deform_offset_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        at_least_one = (
            "history_steps",
            "future_steps",
            "max_agents",
            "bev_channels",
            "bev_height",
            "bev_width",
            "hidden_dim",
            "n_heads",
            "temporal_layers",
            "social_layers",
            "n_scene_queries",
            "scene_layers",
            "k_scene",
            "k_neighbours",
            "n_modes",
            "n_anchors",
            "decoder_layers",
            "deform_points",
            "physics_history_steps",
            "pcar_dim",
        )
        for name in at_least_one:
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: expected >= 1, got {getattr(self, name)!r}")
        if self.history_steps < 3:
            raise ConfigError(f"history_steps: expected >= 3 (acceleration needs 3 points), got {self.history_steps}")
        if self.future_steps < 3:
            raise ConfigError(
                f"future_steps: expected >= 3 (jerk needs 4 points with the origin), got {self.future_steps}"
            )
        if self.physics_history_steps > self.history_steps:
            raise ConfigError(
                f"physics_history_steps: expected <= history_steps ({self.history_steps}), "
                f"got {self.physics_history_steps}"
            )
        if self.hidden_dim % self.n_heads:
            raise ConfigError(f"hidden_dim: {self.hidden_dim} is not divisible by n_heads {self.n_heads}")
        g = math.isqrt(self.n_scene_queries)
        if g * g != self.n_scene_queries:
            raise ConfigError(f"n_scene_queries: expected a perfect square (a g x g grid), got {self.n_scene_queries}")
        if self.n_anchors < self.n_modes:
            raise ConfigError(f"n_anchors: expected >= n_modes ({self.n_modes}), got {self.n_anchors}")
        if self.trajectory_init not in ("linear", "kinematic"):
            raise ConfigError(f"trajectory_init: expected 'linear' or 'kinematic', got {self.trajectory_init!r}")
        if self.trajectory_basis != 0 and not 4 <= self.trajectory_basis:
            raise ConfigError(
                f"trajectory_basis: expected 0 (per step) or >= 4 cubic B-spline control points, "
                f"got {self.trajectory_basis}"
            )
        if self.output_head not in ("positions", "bounded_rollout"):
            raise ConfigError(f"output_head: expected 'positions' or 'bounded_rollout', got {self.output_head!r}")
        if self.feasible_output not in ("none", "project", "track"):
            raise ConfigError(f"feasible_output: expected 'none', 'project' or 'track', got {self.feasible_output!r}")
        if self.bev_adapter not in ("conv", "linear"):
            raise ConfigError(f"bev_adapter: expected 'conv' or 'linear', got {self.bev_adapter!r}")
        if self.pcar_dim % self.n_heads:
            raise ConfigError(f"pcar_dim: {self.pcar_dim} is not divisible by n_heads {self.n_heads}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout: expected in [0, 1), got {self.dropout!r}")
        for name in (
            "w_nll",
            "w_cls",
            "w_pcar",
            "w_intention",
            "w_dense",
            "lambda_a",
            "lambda_j",
            "lambda_c",
            "physics_feasibility_weight",
            "w_feasibility_all",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: expected >= 0, got {getattr(self, name)!r}")

    # ------------------------------------------------------------------ derived
    @property
    def scene_grid(self) -> int:
        """Scene queries per side of the fixed reference grid (M = scene_grid^2)."""
        return math.isqrt(self.n_scene_queries)

    @property
    def bev_half_extent_m(self) -> tuple[float, float]:
        """(x, y) half extents of the BEV in its own frame (x along the width)."""
        return 0.5 * self.bev_width * self.bev_resolution_m, 0.5 * self.bev_height * self.bev_resolution_m
