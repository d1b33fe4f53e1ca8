"""Argoverse 1 import and its BEV on tiny synthetic scenarios."""

import json

import numpy as np
import pytest

from kinprior.core.errors import KinpriorInputError
from kinprior.io.av1 import read_av1_scenarios
from siptraj.cli import main
from siptraj.data.av1 import AV1_BEV_CHANNELS, assign_splits, import_av1, parse_splits, scenario_samples
from siptraj.data.dataset import load_split
from tests.helpers import av1_csv_text, av1_scenario_rows
from tests.siptraj.helpers import CFG, make_folder, one_csv


def test_parse_and_assign_splits():
    assert parse_splits("train=0.9,val=0.1") == {"train": 0.9, "val": 0.1}
    assert parse_splits("test=1") == {"test": 1.0}
    for bad in ("train=0.5", "train=x,val=1", "foo=1", "train=0.5,train=0.5"):
        with pytest.raises(ValueError):
            parse_splits(bad)
    ids = [str(i) for i in range(100)]
    a = assign_splits(ids, {"train": 0.9, "val": 0.1}, seed=3)
    assert a == assign_splits(list(reversed(ids)), {"train": 0.9, "val": 0.1}, seed=3)  # order-free, reproducible
    assert sum(v == "val" for v in a.values()) == 10
    assert a != assign_splits(ids, {"train": 0.9, "val": 0.1}, seed=4)

def test_samples_do_not_see_the_future(tmp_path):
    rows = av1_scenario_rows(seed=11)
    (sc,) = read_av1_scenarios(one_csv(tmp_path / "x.csv", rows))
    changed = sc.positions_m.copy()
    changed[:, 20:] += 7.0  # move every future
    sc2 = type(sc)(**{**sc.__dict__, "positions_m": changed})
    # training targets: the AGENT, the AV and the OTHERS track present in all frames that moves
    assert [i["object_type"] for _, _, i, _ in scenario_samples(sc, CFG.data, "moving")] == ["AGENT", "AV", "OTHERS"]
    s1, s2 = scenario_samples(sc, CFG.data, "agent"), scenario_samples(sc2, CFG.data, "agent")
    assert len(s1) == len(s2) == 1
    # other-3 (frames 15-39 with gaps, moving) has 4 of 20 history frames and misses future frames;
    # lowering the history requirement does not take a track that misses future frames
    assert len(scenario_samples(sc, CFG.data, "moving", min_history_frames=1)) == 3
    for (a, bev_a, _, raw_a), (b, bev_b, _, raw_b) in zip(s1, s2):
        for name in ("agent_hist", "agent_mask", "phys", "bev_from_target"):
            np.testing.assert_array_equal(a[name], b[name])
        np.testing.assert_array_equal(bev_a, bev_b)
        np.testing.assert_array_equal(raw_a, raw_b)
        assert not np.allclose(a["fut"], b["fut"])
    smp, bev, info, raw = s1[0]
    assert info["object_type"] == "AGENT" and info["agent_class"] == "vehicle" and info["city"] == "PIT"
    assert bev.shape == (len(AV1_BEV_CHANNELS), CFG.data.bev_height, CFG.data.bev_width) and bev.dtype == np.uint8
    assert bev[0].max() > 0 and bev[3].max() > 0  # sweep and occupancy of the others
    # the AGENT drives along +x at 10 m/s: the target frame's x is its heading
    assert smp["agent_hist"][0, -1, 2] == pytest.approx(10.0, abs=1.0)
    assert np.all(np.diff(smp["fut"][:, 0]) > 0.5)
    assert smp["agent_mask"][0].all() and smp["agent_mask"].any(1).sum() >= 3
    assert smp["agent_hist"][1:, :, 16].max() == 1.0  # the AV is flagged as ego
    np.testing.assert_allclose(raw[-1], 0.0, atol=0.3)  # raw last position near the smoothed origin

def test_import_splits_targets_and_reproducibility(tmp_path):
    src = make_folder(tmp_path / "csv", 8)
    import_av1(src, tmp_path / "d1", {"train": 0.75, "val": 0.25}, CFG.data, seed=0, workers=1, progress=False)
    import_av1(src, tmp_path / "d2", {"train": 0.75, "val": 0.25}, CFG.data, seed=0, workers=1, progress=False)
    m1 = json.loads((tmp_path / "d1" / "train" / "manifest.json").read_text())
    m2 = json.loads((tmp_path / "d2" / "train" / "manifest.json").read_text())
    assert m1["files"] == m2["files"]
    tr, va = load_split(tmp_path / "d1", "train", CFG.data), load_split(tmp_path / "d1", "val", CFG.data)
    assert len(va) == 2 and all(i["object_type"] == "AGENT" for i in va.info)  # eval split: the AGENT only
    assert len(tr) == 18 and {i["object_type"] for i in tr.info} == {"AGENT", "AV", "OTHERS"}
    assert not {i["scenario_id"] for i in tr.info} & {i["scenario_id"] for i in va.info}  # split by scenario
    import_av1(src, tmp_path / "d3", {"test": 1.0}, CFG.data, seed=0, workers=1, progress=False)
    te = load_split(tmp_path / "d3", "test", CFG.data)
    assert len(te) == 8 and all(i["object_type"] == "AGENT" for i in te.info)
    import_av1(src, tmp_path / "d4", {"train": 1.0}, CFG.data, seed=0, targets="agent", workers=1, progress=False)
    assert len(load_split(tmp_path / "d4", "train", CFG.data)) == 8

def test_import_cli_bad_input_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "1.csv").write_text(av1_csv_text([r for r in av1_scenario_rows(seed=1) if r[2] != "AGENT"]))
    code = main(["import", "av1", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "AGENT" in err and "1.csv" in err
    good = make_folder(tmp_path / "good", 2)
    code = main(["import", "av1", str(good), "--out", str(tmp_path / "o"), "--splits", "train=0.5"])
    err = capsys.readouterr().err
    assert code == 2 and "--splits" in err and len(err.strip().splitlines()) == 1
    code = main(["import", "av1", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert code == 2 and "does not exist" in capsys.readouterr().err

def test_partial_history_targets(tmp_path):
    """A moving OTHERS track that appears at frame 8 and stays to the end: a training target with
    --min-history-frames 12 or less (its history masked before frame 8), not with the default 20."""
    rows = av1_scenario_rows(seed=4, n_others=2)
    frame8 = sorted({r[0] for r in rows})[8]
    rows = [r for r in rows if not (r[1] == "other-1" and r[0] < frame8)]
    (sc,) = read_av1_scenarios(one_csv(tmp_path / "x.csv", rows))
    ids = lambda m: [i["track_id"] for _, _, i, _ in scenario_samples(sc, CFG.data, "moving", min_history_frames=m)]  # noqa: E731
    assert "other-1" not in ids(20) and "other-1" not in ids(13)
    sample = next(
        s for s, _, i, _ in scenario_samples(sc, CFG.data, "moving", min_history_frames=12) if i["track_id"] == "other-1"
    )
    assert not sample["agent_mask"][0, :8].any() and sample["agent_mask"][0, 8:].all()
    assert sample["fut_mask"].all()
    with pytest.raises(KinpriorInputError, match="min-history-frames"):
        import_av1(one_csv(tmp_path / "y.csv", rows), tmp_path / "d", {"train": 1.0}, CFG.data, min_history_frames=0)
