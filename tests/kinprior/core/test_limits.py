import math
from dataclasses import fields

import pytest

from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import (
    AGENT_CLASSES,
    LIMIT_SOURCES,
    AgentLimits,
    canonical_class,
    comfort_limits,
    default_limits,
    load_limits_toml,
)


@pytest.mark.parametrize(
    "name,expected",
    [
        ("REGULAR_VEHICLE", "vehicle"),
        ("BOX_TRUCK", "large_vehicle"),
        ("PEDESTRIAN", "pedestrian"),
        ("BICYCLIST", "cyclist"),
        ("BOLLARD", "other"),  # AV2 sensor
        ("vehicle", "vehicle"),
        ("bus", "large_vehicle"),
        ("motorcyclist", "cyclist"),
        ("static", "other"),  # AV2 MF
        ("vehicle.car", "vehicle"),
        ("human.pedestrian.adult", "pedestrian"),
        ("vehicle.bus.rigid", "large_vehicle"),
        ("movable_object.trafficcone", "other"),
        ("car", "vehicle"),  # nuScenes
        ("TYPE_VEHICLE", "vehicle"),
        ("TYPE_CYCLIST", "cyclist"),
        ("TYPE_PEDESTRIAN", "pedestrian"),  # Waymo
        ("Car", "vehicle"),
        ("Van", "vehicle"),
        ("Truck", "large_vehicle"),
        ("Person_sitting", "pedestrian"),
        ("Cyclist", "cyclist"),
        ("Tram", "large_vehicle"),
        ("Misc", "other"),  # KITTI
    ],
)
def test_dataset_class_names(name, expected):
    assert canonical_class(name) == expected


@pytest.mark.parametrize("name", ["spaceship", "", "vehicle_x"])
def test_unknown_class_is_an_error(name):
    with pytest.raises(KinpriorInputError, match="object_class"):
        canonical_class(name)


def test_every_default_has_a_source_and_units_in_names():
    for cls in AGENT_CLASSES:
        lim = default_limits(cls)
        for f in fields(AgentLimits):
            assert f.name.endswith(("_mps", "_mps2", "_mps3", "_1pm", "_radps", "_m")), f.name
            assert LIMIT_SOURCES[cls][f.name], (cls, f.name)
            assert getattr(lim, f.name) >= 0


def test_comfort_is_tighter_than_hard():
    hard, comfort = default_limits("vehicle"), comfort_limits("vehicle")
    assert comfort.max_lateral_acceleration_mps2 < hard.max_lateral_acceleration_mps2
    assert comfort.max_jerk_mps3 < hard.max_jerk_mps3


def test_yaw_rate_default_is_derived():
    lim = default_limits("vehicle")
    assert lim.max_yaw_rate_radps == pytest.approx(math.sqrt(lim.max_lateral_acceleration_mps2 * lim.max_curvature_1pm))


def test_toml_overrides(tmp_path):
    f = tmp_path / "limits.toml"
    f.write_text("[vehicle]\nmax_speed_mps = 40.0\n[pedestrian]\nmax_speed_mps = 8\n")
    lim = load_limits_toml(f)
    assert lim["vehicle"].max_speed_mps == 40.0
    assert lim["vehicle"].max_curvature_1pm == default_limits("vehicle").max_curvature_1pm
    assert lim["pedestrian"].max_speed_mps == 8.0


@pytest.mark.parametrize(
    "text,match",
    [
        ("[vehicle]\nmax_sped_mps = 40.0\n", "unknown field"),
        ("[boat]\nmax_speed_mps = 4.0\n", "unknown agent class"),
        ("[vehicle]\nmax_speed_mps = -4.0\n", "max_speed_mps must be >= 0"),
        ("[vehicle]\nmax_speed_mps = 'fast'\n", "must be a number"),
        ("[vehicle\n", "not valid TOML"),
    ],
)
def test_toml_errors(tmp_path, text, match):
    f = tmp_path / "limits.toml"
    f.write_text(text)
    with pytest.raises(KinpriorInputError, match=match):
        load_limits_toml(f)


def test_missing_toml_file(tmp_path):
    with pytest.raises(KinpriorInputError, match="does not exist"):
        load_limits_toml(tmp_path / "nope.toml")


def test_docs_table_is_in_sync():
    from pathlib import Path

    from kinprior.core.limits import limits_markdown

    doc = (Path(__file__).resolve().parents[3] / "docs" / "limits.md").read_text()
    assert limits_markdown() in doc, "regenerate docs/limits.md from kinprior.core.limits.limits_markdown()"
