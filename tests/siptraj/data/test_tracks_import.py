"""``siptraj import tracks``: windows of a generated tracker table of known motion, checked against
the truth; the CLI's errors; import -> train -> predict -> ``kinprior audit`` end to end."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from kinprior.cli import main as kinprior_main
from siptraj.cli import main
from siptraj.data.dataset import load_split
from siptraj.data.sample import rotate
from siptraj.data.tracks import import_tracks
from tests.siptraj.helpers import TINY

#: TINY's contract: dt 0.2 s, 11 history frames (2.2 s), 20 future frames (4 s)
H_S, F_S, DT_S = 2.2, 4.0, 0.2
W_S = (TINY.data.history_steps + TINY.data.future_steps - 1) * DT_S  # first to last frame of a window
FINE_S = 0.001
KINDS = {"car": (10.0, "vehicle"), "cyclist": (5.0, "cyclist"), "pedestrian": (1.4, "pedestrian")}


def make_table(path, seed=0, n_tracks=12, duration_s=60.0, noise_m=0.05, names=None):
    """A tracker's CSV of ``n_tracks`` tracks of cars, cyclists and pedestrians on curvy paths
    (heading and speed varying sinusoidally), seen on a shared 10 Hz clock that jitters by up to
    +-20 ms, single frames missed at random (never two in a row), one gap of 1.0-1.5 s in every
    other track, positions with Gaussian noise ``noise_m``; column names ``names`` (standard ones by
    default). Returns ``{track_id: (fine times (n,), fine positions (n, 2), class, observed times)}``."""
    rng = np.random.default_rng(seed)
    clock = np.arange(0.0, duration_s, 0.1) + rng.uniform(-0.02, 0.02, int(round(duration_s / 0.1)))
    clock = clock[rng.random(len(clock)) > 0.03]  # frames the tracker never wrote
    truth, rows = {}, []
    for k in range(n_tracks):
        kind = list(KINDS)[k % 3]
        v0, cls = KINDS[kind][0] * rng.uniform(0.8, 1.2), KINDS[kind][1]
        t_a = rng.uniform(0.0, duration_s / 3)
        t_b = min(duration_s, t_a + rng.uniform(12.0, 40.0))
        fine = np.arange(t_a - 0.1, t_b + 0.1, FINE_S)
        s = fine - t_a
        head = rng.uniform(-np.pi, np.pi) + rng.uniform(0.3, 0.8) * np.sin(
            rng.uniform(0.1, 0.4) * s + rng.uniform(0, 6)
        )
        speed = v0 * (1 + 0.25 * np.sin(rng.uniform(0.2, 0.5) * s))
        xy = np.cumsum(np.stack([speed * np.cos(head), speed * np.sin(head)], -1) * FINE_S, 0) + rng.uniform(-60, 60, 2)
        seen = clock[(clock >= t_a) & (clock <= t_b)]
        miss = rng.random(len(seen)) < 0.1
        miss[1:] &= ~miss[:-1]  # never two in a row
        seen = seen[~miss]
        if k % 2:
            g0 = rng.uniform(t_a + 3, t_b - 3)
            seen = seen[(seen < g0) | (seen > g0 + rng.uniform(1.0, 1.5))]
        truth[f"trk{k}"] = (fine, xy, cls, seen)
        at = truth_at(truth[f"trk{k}"], seen) + rng.normal(0, noise_m, (len(seen), 2))
        rows += [(f"trk{k}", int(round(t * 1000)), x, y, kind) for t, (x, y) in zip(seen, at)]
    rows.sort(key=lambda r: (r[1], r[0]))
    names = names or ["track_id", "timestamp_ms", "x_m", "y_m", "object_class"]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        w.writerows(rows)
    return truth


def truth_at(track, t_s):
    """(n, 2) the true position at the times (n,) (the 1 ms path, interpolated)."""
    fine, xy = track[0], track[1]
    return np.stack([np.interp(t_s, fine, xy[:, 0]), np.interp(t_s, fine, xy[:, 1])], -1)


def target_frame_truth(track, info):
    """The truth at the sample's history (T_h, 2) and future (T_f, 2) frames, in its target frame."""
    x, y, yaw = info["world_from_target"]
    t_now = info["timestamp_s"]
    T_h, T_f = TINY.data.history_steps, TINY.data.future_steps
    hist_t = t_now + (np.arange(T_h) - (T_h - 1)) * DT_S
    fut_t = t_now + np.arange(1, T_f + 1) * DT_S
    return [rotate(truth_at(track, t) - np.array([x, y]), -yaw) for t in (hist_t, fut_t)]


def windows_of(split):
    """{scenario_id: set of target track ids}."""
    out = {}
    for i in split.info:
        out.setdefault(i["scenario_id"], set()).add(i["track_id"])
    return out


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    root = tmp_path_factory.mktemp("tracks")
    truth = make_table(root / "street.csv", seed=4)
    return root / "street.csv", truth


@pytest.fixture(scope="module")
def overlapping(table, tmp_path_factory):
    """The table imported with windows every 1 s (overlapping), split train / val by blocks."""
    out = tmp_path_factory.mktemp("cache")
    import_tracks([table[0]], out, {"train": 0.7, "val": 0.3}, TINY.data, H_S, F_S, DT_S, stride_s=1.0, progress=False)
    return out, load_split(out, "train", TINY.data), load_split(out, "val", TINY.data)


def test_histories_and_futures_are_the_truth_in_the_target_frame(table, overlapping):
    _, truth = table
    _, tr, va = overlapping
    errors_h, errors_f = [], []
    for split in (tr, va):
        hist = np.asarray(split.arrays["agent_hist"])[:, 0, :, :2]
        mask = np.asarray(split.arrays["agent_mask"])[:, 0]
        fut, fmask = np.asarray(split.arrays["fut"]), np.asarray(split.arrays["fut_mask"])
        for n, info in enumerate(split.info):
            track = truth[info["track_id"]]
            assert info["agent_class"] == track[2] and info["source"] == "street.csv"
            assert mask[n].all() and fmask[n].all()  # targets: every history and future frame
            h, f = target_frame_truth(track, info)
            errors_h.append(np.linalg.norm(hist[n] - h, axis=-1))
            errors_f.append(np.linalg.norm(fut[n] - f, axis=-1))
            np.testing.assert_allclose(hist[n, -1], 0.0, atol=1e-5)  # the origin: the current position
    errors_h, errors_f = np.concatenate(errors_h), np.concatenate(errors_f)
    # the position noise is 5 cm: the smoothed positions stay within a few of it
    assert np.median(errors_h) < 0.05 and np.quantile(errors_h, 0.99) < 0.2, (np.median(errors_h), errors_h.max())
    assert np.median(errors_f) < 0.05 and np.quantile(errors_f, 0.99) < 0.2, (np.median(errors_f), errors_f.max())
    # the target frame's x is the heading: the future moves forward
    assert np.mean(np.asarray(tr.arrays["fut"])[:, -1, 0] > 0) > 0.95


def test_no_window_shared_between_splits(overlapping):
    _, tr, va = overlapping
    spans = {
        name: {(i["window_start_s"], i["window_start_s"] + W_S) for i in split.info}
        for name, split in (("train", tr), ("val", va))
    }
    assert spans["train"] and spans["val"]
    for a0, a1 in spans["train"]:
        for b0, b1 in spans["val"]:
            assert a1 < b0 - 1e-6 or b1 < a0 - 1e-6, ((a0, a1), (b0, b1))
    # overlapping windows within a split: a track is a target of several windows
    assert len(tr) > len(windows_of(tr))


def test_the_windows_and_targets_are_those_the_truth_gives(tmp_path, table):
    """Non-overlapping windows (a block per window: none dropped): a track that is observed
    through a window (no gap within 0.3 s of it) is a target there, a track absent for more than
    0.3 s of it is not; every window with such a target is in the cache."""
    path, truth = table
    out = tmp_path / "cache"
    w_s = W_S + DT_S
    import_tracks([path], out, {"train": 0.5, "test": 0.5}, TINY.data, H_S, F_S, DT_S, block_s=w_s, progress=False)
    found = {}
    for name in ("train", "test"):
        found.update(windows_of(load_split(out, name, TINY.data)))
    t0 = min(tr[3][0] for tr in truth.values())
    t_end = max(tr[3][-1] for tr in truth.values())
    n_windows = int(np.floor((t_end - t0) / DT_S + 1e-6) + 1) // round(w_s / DT_S)
    margin = 0.3
    expected = {}
    for k in range(n_windows):
        ws = t0 + k * w_s
        we = ws + W_S
        sure, never = set(), set()
        for tid, (_, _, _, seen) in truth.items():
            steps = np.diff(seen)
            # misses of up to 3 frames in a row (<= 0.34 s) are bridged, the 1-1.5 s gaps are not
            holes = [(seen[g], seen[g + 1]) for g in np.flatnonzero(steps > 0.35)]
            gaps = [(seen[g], seen[g + 1]) for g in np.flatnonzero(steps > 0.9)]
            if seen[0] <= ws and seen[-1] >= we and not any(a < we + margin and b > ws - margin for a, b in holes):
                sure.add(tid)
            frames = ws + np.arange(round(w_s / DT_S)) * DT_S
            absent = (frames < seen[0] - margin) | (frames > seen[-1] + margin)
            absent |= np.any([(frames > a + margin) & (frames < b - margin) for a, b in gaps] or [False], axis=0)
            if absent.any():
                never.add(tid)
        sid = f"street@{ws:.3f}"
        if sure:
            assert sid in found, f"window {sid} with targets {sorted(sure)} is missing"
        got = found.get(sid, set())
        assert sure <= got and not got & never, (sid, sorted(sure), sorted(got), sorted(never))
        expected[sid] = sure
    assert set(found) <= set(expected)  # no window the grid does not have
    assert sum(len(v) for v in expected.values()) >= 20  # the check saw targets


def test_cli_import_with_own_columns_train_predict_audit(tmp_path, capsys):
    """A tracker's own column names (``--columns``) -> import -> train one epoch -> predict ->
    ``kinprior audit --history`` (0 or 1: it read everything)."""
    names = ["obj", "t_ms", "east", "north", "label"]
    truth = make_table(tmp_path / "log.csv", seed=9, n_tracks=9, duration_s=40.0, names=names)
    config = tmp_path / "tiny.toml"
    overrides = {k: v for k, v in TINY.to_dict().items() if k != "name"}
    config.write_text("\n".join(f"{k} = {json.dumps(v)}" for k, v in overrides.items()) + "\n")
    data, run = tmp_path / "data", tmp_path / "run"
    argv = ["import", "tracks", str(tmp_path / "log.csv"), "--out", str(data), "--config", str(config)]
    argv += ["--history-s", "2.2", "--future-s", "4", "--dt-s", "0.2", "--splits", "train=0.6,val=0.4"]
    argv += ["--stride-s", "1", "--block-s", "12.4", "--workers", "1"]
    argv += ["--columns", "track_id=obj,timestamp_ms=t_ms,x_m=east,y_m=north,object_class=label"]
    assert main(argv) == 0, capsys.readouterr().err
    assert "val:" in capsys.readouterr().out
    train = ["train", "--data", str(data), "--out", str(run), "--config", str(config), "--epochs", "1"]
    assert main(train + ["--batch-size", "16"]) == 0, capsys.readouterr().err
    pred, hist = tmp_path / "pred.csv", tmp_path / "hist.csv"
    argv = ["predict", "--model", str(run / "model"), "--data", str(data), "--split", "val"]
    assert main(argv + ["--out", str(pred), "--history-out", str(hist)]) == 0, capsys.readouterr().err
    capsys.readouterr()
    with open(pred) as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["frame"] == "world" and rows[0]["scenario_id"].startswith("log@")
    track_ids = {r["track_id"].rpartition("/")[2] for r in rows}
    assert track_ids <= set(truth)
    code = kinprior_main(["audit", str(pred), "--history", str(hist), "--format", "json"])
    captured = capsys.readouterr()
    assert code in (0, 1), captured.err
    summary = json.loads(captured.out)["summary"]
    assert summary["trajectories"] == TINY.decoder.n_modes * len(load_split(data, "val", TINY.data))
    assert "note:" not in captured.err, captured.err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--dt-s", "0.2"], "--dt-s: 0.2 s, but the av1 preset's data contract has dt_s = 0.1 s; pass --dt-s 0.1"),
        (
            ["--history-s", "3"],
            "--history-s: 3 s is 30 frames of 0.1 s, but the av1 preset's data contract has "
            "history_steps = 20 (--history-s 2)",
        ),
        (["--future-s", "3.05"], "--future-s: 3.05 s is not a positive whole number of --dt-s 0.1 s steps"),
        (["--stride-s", "0"], "--stride-s: 0 s is not a positive whole number"),
        (["--block-s", "4"], "--block-s: 4 s is shorter than a window"),
        (["--splits", "train=0.7"], "--splits: the fractions must sum to 1"),
        (["--columns", "x_m"], "--columns: expected STANDARD=COLUMN pairs"),
        (["--columns", "x_m=nope"], "--columns maps x_m to 'nope', which is not a column"),
        (["--min-history-frames", "21"], "--min-history-frames: expected an integer in 1..20"),
    ],
)
def test_cli_errors_name_the_option(tmp_path, capsys, table, extra, message):
    argv = ["import", "tracks", str(table[0]), "--out", str(tmp_path / "o")]
    base = {"--history-s": "2", "--future-s": "3", "--dt-s": "0.1"}
    for k in range(0, len(extra), 2):
        base[extra[k]] = extra[k + 1]
    for k, v in base.items():
        argv += [k, v]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_cli_errors_on_bad_files_are_one_line(tmp_path, capsys, table):
    short = tmp_path / "short.csv"
    short.write_text("track_id,timestamp_s,x_m,y_m\n" + "".join(f"a,{0.1 * k:.1f},{k},0\n" for k in range(30)))
    bad = tmp_path / "bad.csv"
    bad.write_text("track_id,timestamp_s,x_m,y_m\na,0.0,1,2\na,0.1,zz,2\n")
    cases = [
        (short, "short.csv: no window has a target: a window needs a track covered for 4.9 s"),
        (short, "the longest covered stretch is 2.9 s (track 'a' of short.csv)"),
        (bad, "bad.csv"),
        (tmp_path / "missing.csv", "missing.csv: does not exist"),
    ]
    for path, message in cases:
        argv = ["import", "tracks", str(path), "--out", str(tmp_path / "o"), "--history-s", "2", "--future-s", "3"]
        assert main(argv + ["--dt-s", "0.1"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
