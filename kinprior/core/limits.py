"""Physical limits per agent class, their sources, TOML loading and dataset class names.

Two tiers: ``hard`` limits are what the auditor calls infeasible (no vehicle of the class can do
it); ``comfort`` limits are what a planner would call aggressive. Each default cites where the
number comes from in :data:`LIMIT_SOURCES`; ``docs/limits.md`` gives the table.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from enum import StrEnum
from pathlib import Path
from typing import Mapping

from kinprior.core.errors import KinpriorInputError

__all__ = [
    "AGENT_CLASSES",
    "AgentClass",
    "AgentLimits",
    "LIMIT_SOURCES",
    "canonical_class",
    "comfort_limits",
    "default_limits",
    "load_limits_toml",
    "resolve_limits",
]


class AgentClass(StrEnum):
    """The canonical agent classes (a ``str`` enum: each member equals its name as a string, so
    ``AgentClass.PEDESTRIAN == "pedestrian"``), in the order used by one-hot encodings."""

    VEHICLE = "vehicle"
    LARGE_VEHICLE = "large_vehicle"
    CYCLIST = "cyclist"
    PEDESTRIAN = "pedestrian"
    OTHER = "other"


#: Canonical agent classes as plain strings, in :class:`AgentClass` order.
AGENT_CLASSES: tuple[str, ...] = tuple(c.value for c in AgentClass)


@dataclass(frozen=True)
class AgentLimits:
    """Kinematic limits of one agent class. All magnitudes are >= 0; ``inf`` disables a check.

    Attributes:
        max_speed_mps: speed bound.
        max_longitudinal_acceleration_mps2: bound on speeding up along the velocity.
        max_longitudinal_deceleration_mps2: bound on slowing down (a positive number).
        max_lateral_acceleration_mps2: bound on |acceleration across the velocity|.
        max_total_acceleration_mps2: friction circle, bound on |a|.
        max_jerk_mps3: bound on |j|.
        max_curvature_1pm: bound on |kappa| (at the reference point, see ``rear_axle_offset_m``).
        max_yaw_rate_radps: bound on |omega|.
        min_speed_for_curvature_mps: curvature and yaw rate are judged only where the speed is at
            least this (a parked car may turn its wheels).
        wheelbase_m: for the kinematic bicycle.
        rear_axle_offset_m: distance from the box centre back to the rear axle, used to move
            tracked box centres to the reference point of the bicycle before judging curvature.
    """

    max_speed_mps: float
    max_longitudinal_acceleration_mps2: float
    max_longitudinal_deceleration_mps2: float
    max_lateral_acceleration_mps2: float
    max_total_acceleration_mps2: float
    max_jerk_mps3: float
    max_curvature_1pm: float
    max_yaw_rate_radps: float
    min_speed_for_curvature_mps: float
    wheelbase_m: float
    rear_axle_offset_m: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise KinpriorInputError(f"limit {f.name} must be a number, got {value!r}", field=f.name)
            if math.isnan(value) or value < 0:
                raise KinpriorInputError(
                    f"limit {f.name} must be >= 0 (inf disables the check), got {value!r}",
                    field=f.name,
                )
            object.__setattr__(self, f.name, float(value))
        if self.wheelbase_m <= 0:
            raise KinpriorInputError(f"wheelbase_m must be > 0 m, got {self.wheelbase_m}", "wheelbase_m")


_INF = math.inf

_HARD: dict[str, AgentLimits] = {
    "vehicle": AgentLimits(
        max_speed_mps=50.0,
        max_longitudinal_acceleration_mps2=11.5,
        max_longitudinal_deceleration_mps2=11.5,
        max_lateral_acceleration_mps2=11.5,
        max_total_acceleration_mps2=11.5,
        max_jerk_mps3=50.0,
        max_curvature_1pm=0.3,
        max_yaw_rate_radps=math.sqrt(11.5 * 0.3),
        min_speed_for_curvature_mps=0.6,
        wheelbase_m=2.7,
        rear_axle_offset_m=1.35,
    ),
    "large_vehicle": AgentLimits(
        max_speed_mps=36.0,
        max_longitudinal_acceleration_mps2=6.0,
        max_longitudinal_deceleration_mps2=9.0,
        max_lateral_acceleration_mps2=7.0,
        max_total_acceleration_mps2=9.0,
        max_jerk_mps3=40.0,
        max_curvature_1pm=0.17,
        max_yaw_rate_radps=math.sqrt(7.0 * 0.17),
        min_speed_for_curvature_mps=0.6,
        wheelbase_m=6.0,
        rear_axle_offset_m=2.5,
    ),
    "cyclist": AgentLimits(
        max_speed_mps=16.7,
        max_longitudinal_acceleration_mps2=5.0,
        max_longitudinal_deceleration_mps2=8.0,
        max_lateral_acceleration_mps2=8.0,
        max_total_acceleration_mps2=8.0,
        max_jerk_mps3=40.0,
        max_curvature_1pm=0.5,
        max_yaw_rate_radps=2.0,
        min_speed_for_curvature_mps=0.6,
        wheelbase_m=1.1,
        rear_axle_offset_m=0.45,
    ),
    "pedestrian": AgentLimits(
        max_speed_mps=12.5,
        max_longitudinal_acceleration_mps2=9.0,
        max_longitudinal_deceleration_mps2=9.0,
        max_lateral_acceleration_mps2=9.0,
        max_total_acceleration_mps2=9.0,
        max_jerk_mps3=_INF,
        max_curvature_1pm=_INF,
        max_yaw_rate_radps=_INF,
        min_speed_for_curvature_mps=0.6,
        wheelbase_m=0.5,
        rear_axle_offset_m=0.0,
    ),
    # Static objects and unclassified tracks: judged with the loosest road-user bounds.
    "other": AgentLimits(
        max_speed_mps=50.0,
        max_longitudinal_acceleration_mps2=11.5,
        max_longitudinal_deceleration_mps2=11.5,
        max_lateral_acceleration_mps2=11.5,
        max_total_acceleration_mps2=11.5,
        max_jerk_mps3=_INF,
        max_curvature_1pm=_INF,
        max_yaw_rate_radps=_INF,
        min_speed_for_curvature_mps=0.6,
        wheelbase_m=2.7,
        rear_axle_offset_m=0.0,
    ),
}

_COMFORT_VEHICLE = replace(
    _HARD["vehicle"],
    max_longitudinal_acceleration_mps2=2.40,
    max_longitudinal_deceleration_mps2=4.05,
    max_lateral_acceleration_mps2=4.89,
    max_total_acceleration_mps2=4.89,
    max_jerk_mps3=8.37,
    max_yaw_rate_radps=0.95,
)

#: Where each default comes from, per (class, field). ``docs/limits.md`` renders this table.
LIMIT_SOURCES: dict[str, dict[str, str]] = {
    "vehicle": {
        "max_speed_mps": "CommonRoad vehicle models, parameter sets 1-3 (v_max 45.8-50.8 m/s)",
        "max_longitudinal_acceleration_mps2": "CommonRoad vehicle parameters, a_max = 11.5 m/s^2",
        "max_longitudinal_deceleration_mps2": "CommonRoad vehicle parameters, a_max = 11.5 m/s^2",
        "max_lateral_acceleration_mps2": "friction circle, CommonRoad a_max = 11.5 m/s^2",
        "max_total_acceleration_mps2": "CommonRoad a_max = 11.5 m/s^2 (tyre friction ~1.17 g); "
        "waymax KinematicsInfeasibilityMetric uses 10.4",
        "max_jerk_mps3": "engineering estimate: full braking (11.5 m/s^2) built up in 0.23 s; "
        "no standard gives a hard jerk bound",
        "max_curvature_1pm": "waymax KinematicsInfeasibilityMetric and its bicycle (0.3 1/m); "
        "AASHTO design passenger car min turning radius 7.3 m is 0.14 1/m",
        "max_yaw_rate_radps": "derived: max over v of min(kappa_max v, a_lat_max / v) = sqrt(a_lat_max kappa_max)",
        "min_speed_for_curvature_mps": "waymax ignores steering below 0.6 m/s",
        "wheelbase_m": "typical passenger car (2.6-2.8 m)",
        "rear_axle_offset_m": "half the wheelbase (box centre near the wheelbase middle)",
    },
    "large_vehicle": {
        "max_speed_mps": "engineering estimate: 130 km/h",
        "max_longitudinal_acceleration_mps2": "engineering estimate (buses, trucks < 0.6 g)",
        "max_longitudinal_deceleration_mps2": "engineering estimate, below passenger-car friction",
        "max_lateral_acceleration_mps2": "engineering estimate above the static rollover "
        "threshold of loaded trucks (0.3-0.5 g); empty trucks reach more",
        "max_total_acceleration_mps2": "engineering estimate",
        "max_jerk_mps3": "engineering estimate, as vehicle",
        "max_curvature_1pm": "CommonRoad truck parameters (0.17 1/m)",
        "max_yaw_rate_radps": "derived: sqrt(a_lat_max kappa_max)",
        "min_speed_for_curvature_mps": "as vehicle",
        "wheelbase_m": "typical city bus / rigid truck",
        "rear_axle_offset_m": "typical city bus / rigid truck",
    },
    "cyclist": {
        "max_speed_mps": "engineering estimate: 60 km/h (fast road cyclist downhill)",
        "max_longitudinal_acceleration_mps2": "engineering estimate (sprint start)",
        "max_longitudinal_deceleration_mps2": "engineering estimate above SUMO's bicycle "
        "emergency deceleration 7.0 m/s^2",
        "max_lateral_acceleration_mps2": "engineering estimate: lean angle ~39 deg",
        "max_total_acceleration_mps2": "engineering estimate",
        "max_jerk_mps3": "engineering estimate",
        "max_curvature_1pm": "engineering estimate: turning radius 2 m",
        "max_yaw_rate_radps": "engineering estimate",
        "min_speed_for_curvature_mps": "as vehicle",
        "wheelbase_m": "typical bicycle",
        "rear_axle_offset_m": "typical bicycle",
    },
    "pedestrian": {
        "max_speed_mps": "sprint world record ~12.4 m/s",
        "max_longitudinal_acceleration_mps2": "engineering estimate (sprint start ~ 5-9 m/s^2)",
        "max_longitudinal_deceleration_mps2": "engineering estimate",
        "max_lateral_acceleration_mps2": "engineering estimate (cutting manoeuvres)",
        "max_total_acceleration_mps2": "engineering estimate",
        "max_jerk_mps3": "not judged: pedestrians change gait abruptly",
        "max_curvature_1pm": "not judged: pedestrians turn on the spot",
        "max_yaw_rate_radps": "not judged",
        "min_speed_for_curvature_mps": "as vehicle",
        "wheelbase_m": "not used (no bicycle model)",
        "rear_axle_offset_m": "not used",
    },
    "other": {
        name: "loosest road-user bound (vehicle), turning not judged"
        for name in (
            "max_speed_mps",
            "max_longitudinal_acceleration_mps2",
            "max_longitudinal_deceleration_mps2",
            "max_lateral_acceleration_mps2",
            "max_total_acceleration_mps2",
            "max_jerk_mps3",
            "max_curvature_1pm",
            "max_yaw_rate_radps",
            "min_speed_for_curvature_mps",
            "wheelbase_m",
            "rear_axle_offset_m",
        )
    },
}

COMFORT_SOURCE = (
    "nuPlan comfort metrics (ego_is_comfortable): lon accel 2.40, lon decel 4.05, lat accel "
    "4.89, jerk magnitude 8.37, yaw rate 0.95"
)


def _check_class(agent_class: str) -> str:
    if agent_class not in _HARD:
        raise KinpriorInputError(
            f"unknown agent class {agent_class!r}; expected one of {', '.join(AGENT_CLASSES)} "
            "(map dataset names with kinprior.core.limits.canonical_class)",
            field="object_class",
        )
    return agent_class


def default_limits(agent_class: str) -> AgentLimits:
    """Hard (infeasibility) limits of a canonical class."""
    return _HARD[_check_class(agent_class)]


def comfort_limits(agent_class: str) -> AgentLimits:
    """Comfort limits: nuPlan's comfort bounds for vehicles, the hard ones elsewhere."""
    _check_class(agent_class)
    return _COMFORT_VEHICLE if agent_class == "vehicle" else _HARD[agent_class]


def load_limits_toml(path: str | Path, base: Mapping[str, AgentLimits] | None = None) -> dict[str, AgentLimits]:
    """Read limits overrides from TOML, one table per class::

        [vehicle]
        max_speed_mps = 40.0

    Fields not given keep the ``base`` (default: hard) values. Unknown classes or fields raise a
    :class:`KinpriorInputError` naming them.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise KinpriorInputError(f"limits file {path} does not exist", field=str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise KinpriorInputError(f"limits file {path} is not valid TOML: {exc}", field=str(path)) from None
    result = dict(base if base is not None else _HARD)
    names = {f.name for f in fields(AgentLimits)}
    for agent_class, table in data.items():
        _check_class(agent_class)
        if not isinstance(table, dict):
            raise KinpriorInputError(f"{path}: [{agent_class}] must be a table of limits", agent_class)
        unknown = sorted(set(table) - names)
        if unknown:
            raise KinpriorInputError(
                f"{path}: [{agent_class}] has unknown field(s) {', '.join(unknown)}; "
                f"expected some of {', '.join(sorted(names))}",
                field=unknown[0],
            )
        result[agent_class] = replace(result[agent_class], **table)
    return result


# Dataset class names -> canonical class. Keys are lower-case.
_CLASS_MAP: dict[str, str] = {}


def _register(dataset_names: Mapping[str, tuple[str, ...]]) -> None:
    for canonical, names in dataset_names.items():
        for name in names:
            _CLASS_MAP[name.lower()] = canonical


_register(
    {  # canonical names themselves
        c: (c,) for c in AGENT_CLASSES
    }
)
_register(
    {  # Argoverse 2 motion forecasting (10 object types)
        "vehicle": ("vehicle",),
        "large_vehicle": ("bus",),
        "cyclist": ("cyclist", "motorcyclist", "riderless_bicycle"),
        "pedestrian": ("pedestrian",),
        "other": ("static", "background", "construction", "unknown"),
    }
)
_register(
    {  # Argoverse 2 sensor dataset (3D annotation categories; EGO_VEHICLE in annotations_with_ego.feather)
        "vehicle": ("regular_vehicle", "railed_vehicle", "ego_vehicle"),
        "large_vehicle": (
            "large_vehicle",
            "box_truck",
            "truck",
            "truck_cab",
            "vehicular_trailer",
            "school_bus",
            "articulated_bus",
            "message_board_trailer",
            "traffic_light_trailer",
        ),
        "cyclist": ("bicycle", "bicyclist", "motorcycle", "wheeled_rider", "wheeled_device"),
        "pedestrian": ("stroller", "wheelchair", "official_signaler", "dog", "animal"),
        "other": (
            "bollard",
            "construction_cone",
            "construction_barrel",
            "stop_sign",
            "sign",
            "mobile_pedestrian_sign",
            "mobile_pedestrian_crossing_sign",
        ),
    }
)
_register(
    {  # nuScenes detection / prediction classes (also matched as category prefixes)
        "vehicle": ("car", "vehicle.car", "vehicle.emergency.police", "vehicle.emergency.ambulance", "emergency"),
        "large_vehicle": (
            "truck",
            "bus",
            "trailer",
            "construction_vehicle",
            "vehicle.truck",
            "vehicle.bus.bendy",
            "vehicle.bus.rigid",
            "vehicle.trailer",
            "vehicle.construction",
        ),
        "cyclist": ("bicycle", "vehicle.bicycle", "vehicle.motorcycle"),
        "pedestrian": (
            "human.pedestrian.adult",
            "human.pedestrian.child",
            "human.pedestrian.construction_worker",
            "human.pedestrian.police_officer",
            "human.pedestrian.stroller",
            "human.pedestrian.wheelchair",
            "human.pedestrian.personal_mobility",
            "animal",
        ),
        "other": (
            "traffic_cone",
            "barrier",
            "movable_object.barrier",
            "movable_object.trafficcone",
            "movable_object.pushable_pullable",
            "movable_object.debris",
            "static_object.bicycle_rack",
        ),
    }
)
_register(
    {  # Waymo Open Dataset object types (5)
        "vehicle": ("type_vehicle",),
        "cyclist": ("type_cyclist",),
        "pedestrian": ("type_pedestrian",),
        "other": ("type_sign", "type_unset", "type_other"),
    }
)
_register(
    {  # KITTI tracking / object types
        "vehicle": ("van",),
        "large_vehicle": ("tram",),
        "pedestrian": ("person_sitting", "person"),
        "other": ("misc",),
    }
)
_CLASS_MAP["motorcycle"] = "cyclist"


def canonical_class(name: str) -> str:
    """Map a dataset's class name (AV2, nuScenes, Waymo, KITTI, or canonical) to a canonical class.

    Matching is case-insensitive; nuScenes category paths match by their longest known prefix
    (``human.pedestrian.adult`` -> pedestrian). Raises :class:`KinpriorInputError` for names that
    no table knows: classes are never guessed.
    """
    if not isinstance(name, str) or not name.strip():
        raise KinpriorInputError(f"object_class must be a non-empty string, got {name!r}", "object_class")
    key = name.strip().lower()
    if key in _CLASS_MAP:
        return _CLASS_MAP[key]
    parts = key.split(".")
    for n in range(len(parts) - 1, 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in _CLASS_MAP:
            return _CLASS_MAP[prefix]
    raise KinpriorInputError(
        f"unknown object_class {name!r}: not a class of AV2, nuScenes, Waymo, KITTI or one of "
        f"{', '.join(AGENT_CLASSES)}",
        field="object_class",
    )


def limits_markdown() -> str:
    """The default limits and their sources as a markdown table (rendered into docs/limits.md)."""
    lines = []
    for cls in AGENT_CLASSES:
        lim = _HARD[cls]
        lines += [f"### {cls}", "", "| field | hard default | source |", "| --- | ---: | --- |"]
        for f in fields(AgentLimits):
            value = getattr(lim, f.name)
            text = "not judged (inf)" if math.isinf(value) else f"{value:.4g}"
            lines.append(f"| `{f.name}` | {text} | {LIMIT_SOURCES[cls][f.name]} |")
        lines.append("")
    lines += ["### comfort tier (vehicle)", "", COMFORT_SOURCE + "; other classes use their hard limits.", ""]
    return "\n".join(lines)


def resolve_limits(limits: AgentLimits | str) -> AgentLimits:
    """An :class:`AgentLimits` or a (dataset or canonical) class name."""
    if isinstance(limits, AgentLimits):
        return limits
    if isinstance(limits, str):
        return default_limits(canonical_class(limits))
    raise KinpriorInputError(f"limits must be AgentLimits or a class name, got {type(limits).__name__}", "limits")
