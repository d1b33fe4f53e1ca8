"""``siptraj import av2``: Argoverse 2-like scenarios of known motion, checked against the truth in
the focal track's frame at frame 49; targets, context, splits; the reader's scenario columns; the
CLI's one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinprior.io.av2 import read_av2_scenario, read_av2_scenario_file
from siptraj.cli import main
from siptraj.config import SIPTrajConfig
from siptraj.data.av2 import import_av2
from siptraj.data.dataset import load_split
from siptraj.data.scenes import BEV_FORWARD_M, RAW_HISTORY_FILE, assign_splits
from tests.siptraj.av2_scenarios import START_NS, at, target_frame, write_folder, write_scenario

AV2 = SIPTrajConfig.preset("av2").data
SPLITS = {"train": 0.5, "val": 0.5}
HIST_T = np.arange(50) * 0.1
FUT_T = np.arange(50, 110) * 0.1
REAL = Path(__file__).resolve().parents[3] / "../shared/data/av2/motion_forecasting"
FIXTURE = Path(__file__).resolve().parents[2] / "fixtures/av2_scenario/scenario_fixture.parquet"


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Six scenarios (one folder each) imported with the focal track as the only target."""
    root = tmp_path_factory.mktemp("av2")
    truth = write_folder(root / "src", n=6, seed=0)
    import_av2(root / "src", root / "cache", SPLITS, AV2, seed=3, progress=False)
    return truth, {name: load_split(root / "cache", name, AV2) for name in SPLITS}


def test_histories_and_futures_are_the_truth_in_the_focal_frame(imported):
    truth, splits = imported
    err_h, err_f, err_raw = [], [], []
    for split in splits.values():
        hist, mask = np.asarray(split.arrays["agent_hist"])[:, 0], np.asarray(split.arrays["agent_mask"])[:, 0]
        fut, fmask = np.asarray(split.arrays["fut"]), np.asarray(split.arrays["fut_mask"])
        raw = np.load(Path(split.path) / RAW_HISTORY_FILE)
        assert raw.shape == (len(split), 50, 2)
        for n, info in enumerate(split.info):
            tr = truth[info["scenario_id"]]
            focal = tr[tr["_focal"]]
            assert info["track_id"] == tr["_focal"] and info["scenario"] == "focal" and info["agent_class"] == "vehicle"
            assert info["source"] == f"scenario_{info['scenario_id']}.parquet"
            assert info["timestamp_s"] == pytest.approx(START_NS / 1e9 + 4.9, abs=1e-6)
            assert mask[n].all() and fmask[n].all()
            np.testing.assert_allclose(hist[n, -1, :2], 0.0, atol=1e-5)  # the origin: the smoothed frame 49
            h, f = target_frame(at(focal, HIST_T), info), target_frame(at(focal, FUT_T), info)
            err_h.append(np.linalg.norm(hist[n, :, :2] - h, axis=-1))
            err_f.append(np.linalg.norm(fut[n] - f, axis=-1))
            err_raw.append(np.linalg.norm(raw[n] - h, axis=-1))
            # x along the heading at frame 49: the truth's direction of motion there
            step = target_frame(at(focal, np.array([4.9, 5.0])), info)
            assert step[1, 0] - step[0, 0] > 0.9 * np.linalg.norm(step[1] - step[0])
    err_h, err_f, err_raw = map(np.concatenate, (err_h, err_f, err_raw))
    # 2 cm of position noise: the smoothed history and the raw future stay within a few of it
    assert np.median(err_h) < 0.03 and err_h.max() < 0.15, (np.median(err_h), err_h.max())
    assert np.median(err_f) < 0.05 and err_f.max() < 0.15, (np.median(err_f), err_f.max())
    assert np.median(err_raw) < 0.05 and err_raw.max() < 0.15, (np.median(err_raw), err_raw.max())


def test_one_sample_per_scenario_split_by_scenario_id(imported):
    truth, splits = imported
    which = assign_splits(list(truth), SPLITS, seed=3)
    got = {info["scenario_id"]: name for name, split in splits.items() for info in split.info}
    assert got == which and sum(len(s) for s in splits.values()) == len(truth) == 6
    cities = {info["scenario_id"]: info["city"] for split in splits.values() for info in split.info}
    assert cities["sc-0000"] == "austin" and cities["sc-0001"] == "miami"


def test_context_agents_are_the_tracks_observed_now_inside_the_bev(imported):
    """Slots 1.. hold the tracks observed at frame 49 inside the BEV rectangle (those 1 m inside
    it for sure, none 1 m outside it), at their true positions; the AV is flagged is_ego."""
    truth, splits = imported
    hx, hy = AV2.bev_half_extent_m
    n_seen = 0
    for split in splits.values():
        pos, mask = np.asarray(split.arrays["agent_pos"]), np.asarray(split.arrays["agent_mask"])
        ego = np.asarray(split.arrays["agent_hist"])[:, :, -1, 16]
        for n, info in enumerate(split.info):
            tr = truth[info["scenario_id"]]
            now = {tid: target_frame(at(t, np.array([4.9]))[0], info) for tid, t in tr.items() if tid != "_focal"}
            now = {tid: p for tid, p in now.items() if 49 in tr[tid]["steps"] and tid != tr["_focal"]}
            slack = {tid: max(abs(p[0] - BEV_FORWARD_M) - hx, abs(p[1]) - hy) for tid, p in now.items()}
            got = set()
            for slot in np.flatnonzero(mask[n, :, -1])[1:]:
                tid = min(now, key=lambda k: np.linalg.norm(now[k] - pos[n, slot]))
                assert np.linalg.norm(now[tid] - pos[n, slot]) < 0.15, (tid, now[tid], pos[n, slot])
                assert ego[n, slot] == float(tid == "AV")
                got.add(tid)
            assert {t for t, s in slack.items() if s < -1.0} <= got <= {t for t, s in slack.items() if s < 1.0}
            n_seen += len(got)
    assert n_seen >= 12  # the check saw context agents


def test_moving_targets_in_train_only(tmp_path):
    truth = write_folder(tmp_path / "src", n=4, seed=10)
    import_av2(tmp_path / "src", tmp_path / "c", SPLITS, AV2, seed=1, targets="moving", progress=False)
    tr, va = (load_split(tmp_path / "c", name, AV2) for name in ("train", "val"))
    assert [i["track_id"] for i in va.info] == [truth[i["scenario_id"]]["_focal"] for i in va.info]
    for sid in {i["scenario_id"] for i in tr.info}:
        got = [i["track_id"] for i in tr.info if i["scenario_id"] == sid]
        t = truth[sid]
        moving = [
            tid
            for tid, v in t.items()
            if tid not in ("_focal", t["_focal"])
            and len(v["steps"]) == 110
            and np.linalg.norm(at(v, np.array([10.9]))[0] - at(v, np.array([0.0]))[0]) > 3.5
        ]
        assert got[0] == t["_focal"] and set(moving) <= set(got[1:]) and "AV" in got
        assert all(t[tid]["class"] != "other" for tid in got)  # the static track stays context
    assert np.load(Path(tr.path) / RAW_HISTORY_FILE).shape == (len(tr), 50, 2)


def test_the_reader_gives_the_scenario_columns():
    sc = read_av2_scenario_file(FIXTURE)  # the minimal fixture has no scenario columns
    assert (sc.scenario_id, sc.focal_track_id, sc.city) == (None, None, None)
    assert [t.track_id for t in sc.tracks] == [t.track_id for t in read_av2_scenario(FIXTURE)]
    real = sorted(REAL.rglob("scenario_*.parquet")) if REAL.exists() else []
    if not real:
        pytest.skip("no real AV2 scenario under ../shared/data")
    sc = read_av2_scenario_file(real[0])
    assert real[0].name == f"scenario_{sc.scenario_id}.parquet" and sc.city
    assert sc.focal_track_id in {t.track_id for t in sc.tracks}


def test_the_real_scenario_imports(tmp_path):
    real = sorted(REAL.rglob("scenario_*.parquet")) if REAL.exists() else []
    if not real:
        pytest.skip("no real AV2 scenario under ../shared/data")
    import_av2(real[0], tmp_path, {"test": 1.0}, AV2, progress=False)
    split = load_split(tmp_path, "test", AV2)
    sc = read_av2_scenario_file(real[0])
    focal = next(t for t in sc.tracks if t.track_id == sc.focal_track_id)
    info = split.info[0]
    assert (info["scenario_id"], info["track_id"], info["city"]) == (sc.scenario_id, sc.focal_track_id, sc.city)
    fut = target_frame(focal.positions_m[50:110], info)  # the raw future, frames 50-109
    np.testing.assert_allclose(np.asarray(split.arrays["fut"])[0], fut, atol=1e-4)


def bad_scenario(tmp_path, name, **kwargs):
    """A folder with one good scenario and one made by ``write_scenario(**kwargs)``; returns (folder, file)."""
    write_scenario(tmp_path / "src" / "scenario_good.parquet", "good", 1)
    path = tmp_path / "src" / f"scenario_{name}.parquet"
    write_scenario(path, name, 2, **kwargs)
    return tmp_path / "src", path


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"columns": {"focal_track_id": "nope"}}, "focal_track_id 'nope' is not a track_id of the file"),
        ({"columns": {"focal_track_id": None}}, "no focal_track_id (the column is missing or empty)"),
        ({"focal_steps": range(50)}, "the focal track 'f2' lacks timestep 50 (60 of 0..109 missing)"),
        ({"focal_steps": [k for k in range(110) if k != 7]}, "lacks timestep 7"),
        ({"columns": {"scenario_id": "other"}}, "column scenario_id is 'other', the file name says 'bad'"),
        ({"object_type": "spaceship"}, "unknown object_class 'spaceship'"),
        ({"columns": {"timestep": None}}, "missing column(s) timestep"),
    ],
)
def test_bad_scenarios_exit_2_naming_the_file_and_field(tmp_path, capsys, kwargs, message):
    src, path = bad_scenario(tmp_path, "bad", **kwargs)
    argv = ["import", "av2", str(src), "--out", str(tmp_path / "o"), "--splits", "test=1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and str(path) in err, err


def test_contract_and_option_errors_exit_2(tmp_path, capsys):
    write_scenario(tmp_path / "src" / "scenario_a.parquet", "a", 1)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('preset = "av2"\ndt_s = 0.2\n')
    (tmp_path / "empty").mkdir()
    cases = [
        (
            ["--preset", "av1"],
            "history_steps: the av1 preset's data contract has history_steps = 20, but AV2 scenarios need "
            "history_steps = 50 (5 s of history, frame 49 the current one); use --preset av2",
        ),
        (["--config", str(wrong)], f"dt_s: {wrong}'s data contract has dt_s = 0.2, but AV2 scenarios need dt_s = 0.1"),
        (["--splits", "train=0.5,val=0.5"], "split train: no scenario fell into it (1 scenarios, fraction 0.5)"),
    ]
    for extra, message in cases:
        assert main(["import", "av2", str(tmp_path / "src"), "--out", str(tmp_path / "o"), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    for src, message in ((tmp_path / "missing", "missing: does not exist"), (tmp_path / "empty", "no scenario_<id>")):
        assert main(["import", "av2", str(src), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
