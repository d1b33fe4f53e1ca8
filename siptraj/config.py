"""SIPTraj configuration: one frozen :class:`SIPTrajConfig` composed of five small frozen sections,
four presets, TOML loading, field validation.

* ``data``, :class:`DataConfig`: the data contract (step, horizons, agents, BEV grid);
* ``encoder``, :class:`EncoderConfig`: the width D, heads and dropout (the decoder shares them),
  HASE's sizes, the deformable BEV sampling, the BEV adapter;
* ``decoder``, :class:`DecoderConfig`: modes, anchors, PGID's layers, the output head and what
  ``predict`` makes of the modes;
* ``losses``, :class:`LossConfig`: the loss weights and kinprior's lambdas;
* ``ablations``, :class:`AblationConfig`: the switches of the paper's tables.

Every field has one name across the sections, so a flat override reaches it without naming its
section: ``SIPTrajConfig.preset("paper")`` or ``preset("cpu")``, then :meth:`SIPTrajConfig.replace`
for the ablation switches of the paper's tables::

    A1 = cfg.replace(s2a_rel=False, gsf=False)    # A2S only, scene memory pooled onto agents
    A2 = cfg.replace(gsf=False)                   # + scene-to-agent grounding and relations
    A3 = cfg                                      # + global scene-context fusion (full HASE)
    B1 = cfg.replace(physics_query=False)         # no physics descriptor in the decoder
    B2 = cfg.replace(physics_losses=False)        # trained without kinprior's losses

Reading names the section (``cfg.data.dt_s``, ``cfg.ablations.use_bev``). On disk (TOML, the
``config.json`` of a model folder, checkpoints) a config is flat: :meth:`SIPTrajConfig.to_dict`
and :meth:`SIPTrajConfig.from_dict`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

__all__ = [
    "AGENT_FEATURES",
    "AblationConfig",
    "ConfigError",
    "DataConfig",
    "DecoderConfig",
    "EncoderConfig",
    "FLAT_FIELDS",
    "LossConfig",
    "N_AGENT_FEATURES",
    "PRESETS",
    "SECTIONS",
    "SIPTrajConfig",
]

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
#: BEV maps of this many channels or more are gathered channels-last (model.layers.deformable, data.dataset.bev_tensor).
GATHER_MIN_CHANNELS = 16


class ConfigError(ValueError):
    """A configuration field has a wrong value or type; the message names the field."""


def check_field_types(section: Any) -> None:
    """Raise :class:`ConfigError` naming the first field of the dataclass ``section`` whose value
    is not of its declared type (``bool``, ``int``, ``float`` finite, ``str``); an integer given for
    a ``float`` field is stored as a float."""
    for f in fields(section):
        value = getattr(section, f.name)
        kind = f.type if isinstance(f.type, str) else f.type.__name__
        if kind == "bool" and not isinstance(value, bool):
            raise ConfigError(f"{f.name}: expected true or false, got {value!r}")
        if kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
            raise ConfigError(f"{f.name}: expected an integer, got {value!r}")
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{f.name}: expected a finite number, got {value!r}")
            object.__setattr__(section, f.name, float(value))
        if kind == "str" and not isinstance(value, str):
            raise ConfigError(f"{f.name}: expected a string, got {value!r}")


def require_positive(section: Any, names: tuple[str, ...]) -> None:
    """Raise :class:`ConfigError` naming the first of ``names`` that is not > 0."""
    for name in names:
        if not getattr(section, name) > 0:
            raise ConfigError(f"{name}: expected > 0, got {getattr(section, name)!r}")


def require_at_least(section: Any, names: tuple[str, ...], low: float) -> None:
    """Raise :class:`ConfigError` naming the first of ``names`` that is below ``low``."""
    for name in names:
        if getattr(section, name) < low:
            raise ConfigError(f"{name}: expected >= {low}, got {getattr(section, name)!r}")


def require_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    """Raise :class:`ConfigError` naming ``name`` when ``value`` is not one of ``choices``."""
    if value not in choices:
        quoted = [repr(c) for c in choices]
        expected = ", ".join(quoted[:-1]) + f" or {quoted[-1]}"
        raise ConfigError(f"{name}: expected {expected}, got {value!r}")


@dataclass(frozen=True)
class DataConfig:
    """The data contract: ``dt_s`` step, ``history_steps`` T_h (current step included),
    ``future_steps`` T_f, ``max_agents`` N, BEV ``bev_channels`` x ``bev_height`` x ``bev_width``
    at ``bev_resolution_m`` per cell. A split on disk records these fields and loads only with them."""

    dt_s: float = 0.2
    history_steps: int = 11
    future_steps: int = 20
    max_agents: int = 16
    bev_channels: int = 6
    bev_height: int = 64
    bev_width: int = 64
    bev_resolution_m: float = 1.25

    def __post_init__(self) -> None:
        check_field_types(self)
        require_positive(self, ("dt_s", "bev_resolution_m"))
        require_at_least(self, ("history_steps", "future_steps", "max_agents", "bev_channels"), 1)
        require_at_least(self, ("bev_height", "bev_width"), 1)
        if self.history_steps < 3:
            raise ConfigError(f"history_steps: expected >= 3 (acceleration needs 3 points), got {self.history_steps}")
        if self.future_steps < 3:
            raise ConfigError(
                f"future_steps: expected >= 3 (jerk needs 4 points with the origin), got {self.future_steps}"
            )

    @property
    def bev_half_extent_m(self) -> tuple[float, float]:
        """(x, y) half extents of the BEV in its own frame (x along the width)."""
        return 0.5 * self.bev_width * self.bev_resolution_m, 0.5 * self.bev_height * self.bev_resolution_m


@dataclass(frozen=True)
class EncoderConfig:
    """The hierarchical agent-scene encoder (HASE) and the width the whole network shares.

    ``hidden_dim`` D, ``n_heads`` and ``dropout`` of every attention, encoder and decoder; the
    deformable BEV attention's ``deform_points`` and ``deform_offset_m`` (encoder and decoder);
    the pre-encoder's ``temporal_layers`` and ``social_layers``; ``n_scene_queries`` M scene tokens
    on a square grid spanning ``+-scene_extent_m`` around the target, ``scene_layers`` of scene
    update; S2A's ``k_scene`` K_s and ``k_neighbours`` K_n, the relation decay ``relation_sigma_m``
    and the residual scale's initial ``relation_alpha``; ``bev_adapter`` ``"conv"`` (raw
    sensor-like channels) or ``"linear"`` (backbone features).
    """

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
    deform_points: int = 4
    deform_offset_m: float = 4.0
    dropout: float = 0.0
    bev_adapter: str = "conv"  # "conv" (raw sensor-like channels) or "linear" (backbone features)

    def __post_init__(self) -> None:
        check_field_types(self)
        require_positive(self, ("scene_extent_m", "relation_sigma_m", "deform_offset_m"))
        require_at_least(
            self,
            (
                "hidden_dim",
                "n_heads",
                "temporal_layers",
                "social_layers",
                "n_scene_queries",
                "scene_layers",
                "k_scene",
                "k_neighbours",
                "deform_points",
            ),
            1,
        )
        if self.hidden_dim % self.n_heads:
            raise ConfigError(f"hidden_dim: {self.hidden_dim} is not divisible by n_heads {self.n_heads}")
        g = math.isqrt(self.n_scene_queries)
        if g * g != self.n_scene_queries:
            raise ConfigError(f"n_scene_queries: expected a perfect square (a g x g grid), got {self.n_scene_queries}")
        require_choice("bev_adapter", self.bev_adapter, ("conv", "linear"))
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout: expected in [0, 1), got {self.dropout!r}")

    @property
    def scene_grid(self) -> int:
        """Scene queries per side of the fixed reference grid (M = scene_grid^2)."""
        return math.isqrt(self.n_scene_queries)


@dataclass(frozen=True)
class DecoderConfig:
    """The physics-guided iterative decoder (PGID) and its output.

    ``n_modes`` K from ``n_anchors`` P goal anchors, ``decoder_layers`` N_dec, PCAR's token width
    ``pcar_dim``; ``trajectory_init`` ``"linear"`` (paper) or ``"kinematic"`` (bicycle + LQR toward
    I); ``trajectory_basis`` 0 (per-step residuals, paper) or n (projected onto n cubic B-splines);
    ``output_head`` ``"positions"`` (paper) or ``"bounded_rollout"`` (controls integrated by
    kinprior). ``feasible_output``, what ``predict`` makes of the modes (docs/argoverse1.md,
    "feasible output"): ``"none"``; ``"project"``: every mode strictly infeasible after the target's
    state projected onto the class's feasible set after it (``kinprior.project``), a mode the solver
    leaves tracked by ``kinprior.track_rollout``; ``"track"``: every mode tracked by
    ``kinprior.track_rollout`` from the state, in forward (eval mode).
    """

    n_modes: int = 10  # K
    n_anchors: int = 32  # P
    decoder_layers: int = 2  # N_dec
    trajectory_init: str = "linear"  # "linear" (paper) or "kinematic" (bicycle + LQR toward I)
    pcar_dim: int = 64  # width of PCAR's trajectory tokens
    trajectory_basis: int = 8  # 0: per-step residuals (paper); n: projected onto n cubic B-splines
    output_head: str = "positions"  # "positions" (paper) or "bounded_rollout" (controls integrated by kinprior)
    feasible_output: str = "none"  # "none", "project" or "track" (class docstring)

    def __post_init__(self) -> None:
        check_field_types(self)
        require_at_least(self, ("n_modes", "n_anchors", "decoder_layers", "pcar_dim"), 1)
        if self.n_anchors < self.n_modes:
            raise ConfigError(f"n_anchors: expected >= n_modes ({self.n_modes}), got {self.n_anchors}")
        require_choice("trajectory_init", self.trajectory_init, ("linear", "kinematic"))
        if self.trajectory_basis != 0 and not 4 <= self.trajectory_basis:
            raise ConfigError(
                f"trajectory_basis: expected 0 (per step) or >= 4 cubic B-spline control points, "
                f"got {self.trajectory_basis}"
            )
        require_choice("output_head", self.output_head, ("positions", "bounded_rollout"))
        require_choice("feasible_output", self.feasible_output, ("none", "project", "track"))


@dataclass(frozen=True)
class LossConfig:
    """The weights of the training objective's terms (:mod:`siptraj.training.losses`) and of
    kinprior's losses: ``lambda_a``, ``lambda_j``, ``lambda_c`` (acceleration, jerk, curvature),
    ``physics_feasibility_weight`` (their hinges against the limits), ``w_feasibility_all`` (the
    hinges on every mode; 0: the paper's selected mode only) and ``physics_history_steps``, the
    target's observed points before the modes that kinprior's losses see."""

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

    def __post_init__(self) -> None:
        check_field_types(self)
        require_at_least(self, ("physics_history_steps",), 1)
        weights = tuple(f.name for f in fields(self) if f.name != "physics_history_steps")
        require_at_least(self, weights, 0)


@dataclass(frozen=True)
class AblationConfig:
    """The switches of the paper's ablations: ``a2s`` (agent-conditioned scene queries),
    ``s2a_rel`` (scene-to-agent grounding and relations), ``gsf`` (global scene-context fusion),
    ``physics_query`` (the physics descriptor in the decoder), ``physics_losses`` (kinprior's
    losses in training), ``use_bev`` (the BEV branch) and ``dense_future`` (every agent's coarse
    future, encoded back into its token)."""

    a2s: bool = True
    s2a_rel: bool = True
    gsf: bool = True
    physics_query: bool = True
    physics_losses: bool = True
    use_bev: bool = True
    dense_future: bool = True

    def __post_init__(self) -> None:
        check_field_types(self)


#: Section name -> its class, in the order of :class:`SIPTrajConfig`.
SECTIONS: dict[str, type] = {
    "data": DataConfig,
    "encoder": EncoderConfig,
    "decoder": DecoderConfig,
    "losses": LossConfig,
    "ablations": AblationConfig,
}
#: Flat field name -> its section (``name`` is the config's own).
FIELD_SECTION: dict[str, str] = {f.name: s for s, cls in SECTIONS.items() for f in fields(cls)}
#: Every flat field in the order of :meth:`SIPTrajConfig.to_dict` (that of the ``config.json``
#: files written before the sections existed, so the files stay the same byte for byte).
FLAT_FIELDS: tuple[str, ...] = (
    "name",
    *(f.name for f in fields(DataConfig)),
    *("hidden_dim", "n_heads", "temporal_layers", "social_layers", "n_scene_queries", "scene_extent_m"),
    *("scene_layers", "k_scene", "k_neighbours", "relation_sigma_m", "relation_alpha"),
    *("n_modes", "n_anchors", "decoder_layers", "deform_points", "deform_offset_m", "dropout"),
    *("trajectory_init", "bev_adapter", "pcar_dim", "trajectory_basis", "output_head", "feasible_output"),
    *(f.name for f in fields(AblationConfig)),
    *(f.name for f in fields(LossConfig)),
)

#: The presets: name -> flat overrides of the defaults (:meth:`SIPTrajConfig.preset`).
PRESETS: dict[str, dict[str, Any]] = {
    # trains on 2 cores in minutes
    "cpu": {"output_head": "bounded_rollout"},
    # the paper's sizes
    "paper": {
        "name": "paper",
        "dt_s": 0.1,
        "history_steps": 21,
        "future_steps": 60,
        "max_agents": 32,
        "bev_channels": 256,
        "bev_height": 128,
        "bev_width": 128,
        "bev_resolution_m": 0.8,
        "hidden_dim": 256,
        "n_heads": 8,
        "temporal_layers": 1,
        "social_layers": 2,
        "n_scene_queries": 256,
        "scene_extent_m": 51.2,
        "scene_layers": 3,
        "k_scene": 16,
        "k_neighbours": 8,
        "n_modes": 10,
        "n_anchors": 64,
        "decoder_layers": 6,
        "deform_points": 4,
        "deform_offset_m": 4.0,
        "bev_adapter": "linear",
        "pcar_dim": 128,
        "trajectory_basis": 0,
        "output_head": "positions",
    },
    # Argoverse 1 forecasting (docs/argoverse1.md): 10 Hz, 20 observed + 30 future frames,
    # K = 6 (the benchmark's), sized to train on 2 cores within a time budget. The data
    # carries a track-derived BEV 64 x 48 cells of 1.25 m (80 m along the target's heading,
    # 60 m across), but use_bev is off: a step costs 0.41 s without the BEV branch against
    # 0.67 s with it, and with the same 25-minute budget the BEV-free network reached
    # minADE6 1.255 / minFDE6 2.380 on the validation split against 1.390 / 2.780 with the
    # BEV (docs/argoverse1.md, with its caveat on the machine's speed). feasible_output
    # "project": every mode strictly feasible alone and after the target's state for
    # +0.007 m of minADE6 (three seeds, paired; the bounded head is 0.09 m behind,
    # docs/argoverse1.md, Physics on real motion). S2A with its relations, GSF and the physics
    # losses are off since 2026-12-21: with three seeds of 15 minutes on one core, each off alone
    # scored lower minADE6 at every seed, and all three off (A1_B2) scored 0.078 +- 0.035 m lower
    # than the full model, paired by seed (-0.058, -0.146, -0.032), with 28 % more steps;
    # the projection keeps every output mode feasible either way (docs/results.md).
    "av1": {
        "name": "av1",
        "dt_s": 0.1,
        "history_steps": 20,
        "future_steps": 30,
        "max_agents": 16,
        "bev_channels": 6,
        "bev_height": 48,
        "bev_width": 64,
        "bev_resolution_m": 1.25,
        "hidden_dim": 48,
        "n_heads": 4,
        "n_scene_queries": 25,
        "scene_extent_m": 36.0,
        "n_modes": 6,
        "n_anchors": 36,
        "decoder_layers": 2,
        "trajectory_basis": 8,
        "pcar_dim": 32,
        "physics_history_steps": 3,
        "use_bev": False,
        "s2a_rel": False,
        "gsf": False,
        "physics_losses": False,
        "feasible_output": "project",
    },
}
# Argoverse 2 motion forecasting (siptraj import av2, docs/own_data.md): the av1 preset's model
# with AV2's data contract, 10 Hz, 50 observed frames (5 s, the current frame 49 included) and
# 60 future frames (6 s), K = 6 (the challenge's).
PRESETS["av2"] = {**PRESETS["av1"], "name": "av2", "history_steps": 50, "future_steps": 60}


def group_overrides(values: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Flat overrides ``{field: value}`` -> ``{section or "": {field: value}}`` (``""``: the
    config's own ``name``); a section name with a dict value (a TOML table such as ``[decoder]``)
    contributes its fields. Raises :class:`ConfigError` naming an unknown field."""
    out: dict[str, dict[str, Any]] = {"": {}, **{s: {} for s in SECTIONS}}
    for key, value in values.items():
        if key in SECTIONS and isinstance(value, dict):
            for inner, v in value.items():
                if FIELD_SECTION.get(inner) != key:
                    raise ConfigError(f"{key}.{inner}: unknown field of the {key} section")
                out[key][inner] = v
        elif key == "name":
            out[""][key] = value
        elif key in FIELD_SECTION:
            out[FIELD_SECTION[key]][key] = value
        else:
            raise ConfigError(f"{key}: unknown config field; expected one of {sorted(FLAT_FIELDS)}")
    return out


@dataclass(frozen=True)
class SIPTrajConfig:
    """Every choice of the model, its data contract, its losses and its ablations, in five sections
    (the module docstring's list): ``data``, ``encoder``, ``decoder``, ``losses``, ``ablations``."""

    name: str = "cpu"
    data: DataConfig = field(default_factory=DataConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    losses: LossConfig = field(default_factory=LossConfig)
    ablations: AblationConfig = field(default_factory=AblationConfig)

    # ------------------------------------------------------------------ construction
    @classmethod
    def preset(cls, name: str) -> "SIPTrajConfig":
        """``"paper"`` (the paper's sizes), ``"cpu"`` (trains on 2 cores in minutes), ``"av1"``
        (Argoverse 1 forecasting: 0.1 s, 20 / 30 steps, K = 6) or ``"av2"`` (the av1 model with
        Argoverse 2's 0.1 s, 50 / 60 steps); :data:`PRESETS` lists them."""
        if name not in PRESETS:
            raise ConfigError(f"preset: unknown preset {name!r}; expected one of 'paper', 'cpu', 'av1', 'av2'")
        return cls().replace(**PRESETS[name])

    def replace(self, **overrides: Any) -> "SIPTrajConfig":
        """A copy with flat field overrides, whatever their section:
        ``cfg.replace(use_bev=False, output_head="bounded_rollout")``. A section name with a dict
        overrides that section's fields. Raises :class:`ConfigError` naming an unknown or invalid field."""
        groups = group_overrides(overrides)
        sections = {s: dataclasses.replace(getattr(self, s), **groups[s]) for s in SECTIONS if groups[s]}
        return dataclasses.replace(self, **groups[""], **sections)

    @classmethod
    def from_dict(cls, values: dict[str, Any], base: "SIPTrajConfig | None" = None) -> "SIPTrajConfig":
        """Flat overrides (the form of :meth:`to_dict`, of ``config.json`` and of TOML files) of
        ``base``, or of the preset named by ``values['preset']`` (default ``cpu``)."""
        values = dict(values)
        if base is None:
            base = cls.preset(str(values.pop("preset", "cpu")))
        else:
            values.pop("preset", None)
        return base.replace(**values)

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
        """The config as a flat JSON-serialisable dict (field name -> value, :data:`FLAT_FIELDS` order)."""
        return {k: self.name if k == "name" else getattr(getattr(self, FIELD_SECTION[k]), k) for k in FLAT_FIELDS}

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ConfigError(f"name: expected a string, got {self.name!r}")
        for s, kind in SECTIONS.items():
            if not isinstance(getattr(self, s), kind):
                raise ConfigError(f"{s}: expected a {kind.__name__}, got {getattr(self, s)!r}")
        if self.losses.physics_history_steps > self.data.history_steps:
            raise ConfigError(
                f"physics_history_steps: expected <= history_steps ({self.data.history_steps}), "
                f"got {self.losses.physics_history_steps}"
            )
        if self.decoder.pcar_dim % self.encoder.n_heads:
            raise ConfigError(f"pcar_dim: {self.decoder.pcar_dim} is not divisible by n_heads {self.encoder.n_heads}")
