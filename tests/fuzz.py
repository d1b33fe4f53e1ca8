"""Property-based campaign (hypothesis) over kinprior's entry points: no crash, no traceback, no
silent NaN.

Entry points and what each case must satisfy:

* ``readers``: a generated prediction file (AV2 submission parquet, nuScenes JSON, long table
  CSV / parquet) or tracker table, valid or corrupted by one mutation (null, NaN, inf, huge or
  non-numeric value, dropped / repeated / ragged row, fractional / negative / huge step, empty
  file, header only, truncated bytes) -> :func:`kinprior.io.predictions.read_predictions` /
  :func:`kinprior.io.table.read_tracks_table` return finite positions of consistent shapes, or
  raise :class:`~kinprior.core.errors.KinpriorInputError`; nothing else.
* ``describe``, ``audit``, ``project``: the same files through ``kinprior describe / audit /
  project`` (``main()`` in-process, random ``--tolerance``, ``--history``, ``--format``):
  exit 0 (audit, describe), 0 or 1 (project), or 2 with exactly one line on stderr; no other
  exception; on exit 0 no NaN in the output (JSON parsed strictly; the written table finite;
  every successful projection passes the strict audit).
* ``audit_api``: :func:`kinprior.feasibility.audit.audit` on arbitrary (..., T, 2) arrays with
  NaN / inf sprinkled, any dt, optional history: a report whose values, excesses and worst
  values are all finite and whose verdicts agree with :func:`is_feasible` (float64), or
  KinpriorInputError.
* ``kinematics``: :func:`kinprior.kinematics.trajectory_kinematics` on finite positions: every
  quantity finite, numpy and torch within 1e-9 (relative to the scale of the value).
* ``losses``: :func:`kinprior.losses.physics_losses` on finite tensors with random masks,
  targets and histories: every term finite and >= 0, gradients finite; NaN inputs raise
  ValueError.

Coordinates are drawn within 1e7 m (any Earth-scale frame) and dt in [1e-3, 10] s for the
numeric entry points; the readers also get NaN, inf and 1e300 to reject.

Many examples: ``nice -n 10 .venv/bin/python -m validation.fuzz_campaign --examples 10000`` (all entry
points, one process) or ``--entries audit project`` for some. Prints cases, outcomes and time
per entry point. ``tests/kinprior/test_properties.py`` runs the same properties with a few
examples each.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from kinprior.core.errors import KinpriorInputError

MAX_COORD_M = 1e7
CLASSES = ("vehicle", "pedestrian", "cyclist", "large_vehicle", "other")
MUTATIONS = ("none",) * 8 + (
    "null",
    "nan",
    "inf",
    "huge",
    "text",
    "drop_row",
    "repeat_row",
    "ragged",
    "fractional_step",
    "negative_step",
    "huge_step",
    "empty",
    "header_only",
    "truncate",
)
PREDICTION_FORMATS = ("av2", "nuscenes", "table_csv", "table_parquet")


# --- generated trajectories ----------------------------------------------------------------


@st.composite
def smooth_trajectories(draw, max_modes=3, min_t=4, max_t=20):
    """(M, T, 2) plausible-to-wild trajectories: speed, acceleration, turn rate and noise drawn
    (from a drawn seed, to keep hypothesis's per-case cost low) so that some are feasible and
    some break limits."""
    M = draw(st.integers(1, max_modes))
    T = draw(st.integers(min_t, max_t))
    dt = draw(st.sampled_from([0.1, 0.1, 0.2, 0.5]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    noise = draw(st.sampled_from([0.0, 0.0, 0.01, 0.1, 1.0]))
    teleport = draw(st.booleans())
    v0, acc, turn = rng.uniform(0.0, 40.0), rng.uniform(-15.0, 15.0), rng.uniform(-1.5, 1.5)
    origin = rng.uniform(-1e6, 1e6, 2)
    t = np.arange(T) * dt
    speed = np.maximum(v0 + acc * t, 0.0)
    heading = turn * t + rng.uniform(-np.pi, np.pi)
    vel = np.stack([speed * np.cos(heading), speed * np.sin(heading)], -1)
    p = origin + np.concatenate([np.zeros((1, 2)), np.cumsum(vel[:-1] * dt, axis=0)])
    out = np.stack([p + rng.normal(0, noise, p.shape) + rng.normal(0, 0.5 * m, 2) * (m > 0) for m in range(M)])
    if teleport:
        out[rng.integers(0, M), rng.integers(1, T) :] += rng.normal(0, 3.0, 2)
    return out, dt


@st.composite
def cases_for_files(draw):
    traj, dt = draw(smooth_trajectories())
    fmt = draw(st.sampled_from(PREDICTION_FORMATS))
    mutation = draw(st.sampled_from(MUTATIONS))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    where = (int(rng.integers(0, traj.shape[0])), int(rng.integers(0, traj.shape[1])), int(rng.integers(0, 2)))
    cut = float(rng.uniform())
    return traj, dt, fmt, mutation, where, cut


def bad_value(mutation: str):
    return {"null": None, "nan": float("nan"), "inf": float("inf"), "huge": 1e300, "text": "abc"}[mutation]


def write_prediction_file(
    folder: Path, traj: np.ndarray, dt: float, fmt: str, mutation: str, where, cut: float
) -> Path:
    """Write ``traj`` in ``fmt`` with one ``mutation`` applied; returns the path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    M, T, _ = traj.shape
    m0, k0, c0 = where
    values = traj.tolist()  # nested lists we can corrupt
    if mutation in ("null", "nan", "inf", "huge", "text"):
        values[m0][k0][c0] = bad_value(mutation)
    if fmt == "av2":
        path = folder / "sub.parquet"
        xs = [[p[0] for p in mode] for mode in values]
        ys = [[p[1] for p in mode] for mode in values]
        if mutation == "ragged":
            xs[m0] = xs[m0][:-1]
        if mutation == "drop_row" and M > 1:
            xs, ys = xs[1:], ys[1:]
        if mutation == "null":
            xs[m0] = None if cut < 0.5 else xs[m0]
        if mutation == "empty":
            xs, ys = [], []
        n = len(xs)
        elem = pa.string() if mutation == "text" else pa.float64()
        table = pa.table(
            {
                "scenario_id": ["s"] * n,
                "track_id": ["t"] * n,
                "probability": [1.0] * n,
                "predicted_trajectory_x": pa.array(
                    [
                        None if v is None else [None if e is None else (str(e) if mutation == "text" else e) for e in v]
                        for v in xs
                    ],
                    pa.list_(elem),
                ),
                "predicted_trajectory_y": pa.array(
                    [[None if e is None else (str(e) if mutation == "text" else e) for e in v] for v in ys],
                    pa.list_(elem),
                ),
            }
        )
        pq.write_table(table, path)
    elif fmt == "nuscenes":
        path = folder / "pred.json"
        pred = values
        if mutation == "ragged":
            pred[m0] = pred[m0][:-1]
        if mutation == "drop_row":
            pred[m0] = pred[m0][:-1] if cut < 0.5 else []
        entries = [{"instance": "i", "sample": "s", "prediction": pred, "probabilities": [1.0 / M] * M}]
        if mutation == "repeat_row":
            entries.append({"instance": "j", "sample": "s", "prediction": pred[:1] + pred[:1]})
        if mutation == "null" and cut < 0.3:
            entries[0]["prediction"] = None
        text = json.dumps(entries if mutation != "empty" else [], allow_nan=True)
        path.write_text(text)
    else:
        path = folder / ("pred.csv" if fmt == "table_csv" else "pred.parquet")
        rows = [["t", m, k, values[m][k][0], values[m][k][1], 1.0 / M] for m in range(M) for k in range(T)]
        i0 = m0 * T + k0
        if mutation == "drop_row":
            rows.pop(i0)
        elif mutation == "repeat_row":
            rows.append(list(rows[i0]))
        elif mutation == "fractional_step":
            rows[i0][2] = k0 + 0.5
        elif mutation == "negative_step":
            rows[i0][2] = -1
        elif mutation == "huge_step":
            rows[i0][2] = 10**12
        elif mutation == "ragged":
            rows[i0] = rows[i0][:4]
        if mutation in ("empty", "header_only"):
            rows = []
        if fmt == "table_csv":

            def cell(v):
                return "" if v is None else (repr(v) if isinstance(v, float) else str(v))

            lines = [] if mutation == "empty" else ["track_id,mode,step,x_m,y_m,probability"]
            lines += [",".join(cell(v) for v in r) for r in rows]
            path.write_text("\n".join(lines) + ("\n" if lines else ""))
        else:
            rows = [r + [None] * (6 - len(r)) for r in rows]
            cols = list(zip(*rows)) if rows else [[]] * 6
            text_col = mutation == "text"
            table = pa.table(
                {
                    "track_id": pa.array(list(cols[0]), pa.string()),
                    "mode": pa.array(list(cols[1]), pa.int64()),
                    "step": pa.array(list(cols[2]), pa.float64() if mutation == "fractional_step" else pa.int64()),
                    "x_m": pa.array(
                        [str(v) if text_col else v for v in cols[3]], pa.string() if text_col else pa.float64()
                    ),
                    "y_m": pa.array(
                        [str(v) if text_col else v for v in cols[4]], pa.string() if text_col else pa.float64()
                    ),
                    "probability": pa.array(list(cols[5]), pa.float64()),
                }
            )
            pq.write_table(table, path)
    if mutation == "truncate" and path.stat().st_size > 1:
        data = path.read_bytes()
        path.write_bytes(data[: max(1, int(cut * len(data)))])
    return path


@st.composite
def tracks_files(draw):
    """A tracker table (CSV) of 1-3 tracks, optionally corrupted (one mutation)."""
    n_tracks = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    rows = []
    for i in range(n_tracks):
        T = int(rng.integers(1, 31))
        dt = float(rng.choice([0.1, 0.1, 0.05, 0.5]))
        jitter = float(rng.choice([0.0, 0.0, 0.01]))
        t = np.arange(T) * dt + np.cumsum(rng.uniform(0, jitter, T))
        v, h = rng.uniform(0, 30), rng.uniform(-np.pi, np.pi)
        x = v * np.cos(h) * t + rng.normal(0, rng.choice([0.0, 0.05, 0.5]), T)
        y = v * np.sin(h) * t + rng.normal(0, 0.05, T)
        if T > 4 and rng.random() < 0.5:
            y[T // 2 :] += 4.0  # an ID switch
        cls = str(rng.choice(CLASSES))
        rows += [[f"tr{i}", f"{t[k]:.6f}", repr(float(x[k])), repr(float(y[k])), cls] for k in range(T)]
    mutation = draw(
        st.sampled_from(
            (
                "none",
                "none",
                "none",
                "null",
                "nan",
                "inf",
                "huge",
                "text",
                "repeat_row",
                "empty",
                "header_only",
                "truncate",
                "decreasing",
                "missed",
            )
        )
    )
    i0 = int(rng.integers(0, len(rows)))
    c0 = int(rng.integers(1, 4))
    if mutation in ("null", "nan", "inf", "huge", "text"):
        v = bad_value(mutation)
        rows[i0][c0] = "" if v is None else str(v)
    elif mutation == "missed":
        rows[i0][2] = rows[i0][3] = ""
    elif mutation == "repeat_row":
        rows.insert(i0, list(rows[i0]))
    elif mutation == "decreasing" and i0 > 0:
        rows[i0], rows[i0 - 1] = rows[i0 - 1], rows[i0]
    text = "" if mutation == "empty" else "track_id,timestamp_s,x_m,y_m,object_class\n"
    if mutation not in ("empty", "header_only"):
        text += "".join(",".join(r) + "\n" for r in rows)
    return text[: max(1, int(rng.uniform() * len(text)))] if mutation == "truncate" else text


# --- the properties --------------------------------------------------------------------------


class Tally:
    """Counts of cases and outcomes per entry point."""

    def __init__(self):
        self.counts: dict[str, dict[str, int]] = {}

    def add(self, entry: str, outcome: str) -> None:
        d = self.counts.setdefault(entry, {})
        d[outcome] = d.get(outcome, 0) + 1


TALLY = Tally()

#: entry -> the outcomes in which the property judged an output (a file read and checked, a
#: command that ran to a verdict, a report checked against the strict check); the rest (inputs
#: rightly rejected) prove only that bad input is refused. None: every outcome is a judgment.
JUDGED: dict[str, tuple[str, ...] | None] = {
    "readers": ("read",),
    "describe": ("exit 0",),
    "audit": ("exit 0", "exit 1"),
    "project": ("exit 0", "exit 1"),
    "audit_api": ("judged",),
    "kinematics": ("checked",),
    "losses": ("finite",),
    "losses_nan_inputs": None,
}
#: entry -> the least share of its cases that must be judged: a reader or command that rejected
#: (nearly) everything would otherwise pass the campaign. Judged shares measured on the quick
#: subset (derandomised): readers 0.47, describe 0.50, audit 0.40, project 0.62, audit_api 0.42,
#: kinematics 1.0, losses 0.80; on 10,000 cases audit_api 0.31.
MIN_JUDGED_SHARE: dict[str, float] = {
    "readers": 0.25,
    "describe": 0.25,
    "audit": 0.25,
    "project": 0.25,
    "audit_api": 0.2,
    "kinematics": 0.9,
    "losses": 0.5,
    "losses_nan_inputs": 0.9,
}


def judged_cases(entry: str, counts: dict[str, int]) -> int:
    """How many of an entry's counted outcomes are judgments (:data:`JUDGED`)."""
    keep = JUDGED[entry]
    return sum(n for outcome, n in counts.items() if keep is None or outcome in keep)


#: entry -> perf_counter deadline; cases generated after it are counted as not run
DEADLINE: dict[str, float] = {}


class TimeUp(BaseException):
    """Raised past an entry's deadline: a BaseException, so hypothesis stops at once instead of
    treating it as a failure (it catches Exception subclasses only)."""


def out_of_time(entry: str) -> bool:
    if time.perf_counter() > DEADLINE.get(entry, math.inf):
        raise TimeUp(entry)
    return False


def strict_json(text: str):
    """json.loads that refuses NaN / Infinity."""

    def refuse(name):
        raise AssertionError(f"non-finite {name} in JSON output")

    return json.loads(text, parse_constant=refuse)


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    from kinprior.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def check_exit(entry: str, code: int, err: str, allowed: tuple[int, ...]) -> None:
    assert code in allowed, (code, err)
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("kinprior: error: "), err
    TALLY.add(entry, f"exit {code}")


def check_reader(folder: Path, case) -> None:
    from kinprior.io.predictions import read_predictions

    traj, dt, fmt, mutation, where, cut = case
    path = write_prediction_file(folder, traj, dt, fmt, mutation, where, cut)
    try:
        ps = read_predictions(path, dt)
    except KinpriorInputError as exc:
        assert str(exc) and "\n" not in str(exc).strip()
        TALLY.add("readers", "rejected")
        return
    M = len(ps.track_id)
    assert ps.trajectories_m.ndim == 3 and ps.trajectories_m.shape[0] == M == ps.mode.size == ps.probability.size
    assert np.all(np.isfinite(ps.trajectories_m)) and ps.dt_s > 0 and math.isfinite(ps.dt_s)
    TALLY.add("readers", "read")


def check_tracks_reader(folder: Path, text: str) -> None:
    from kinprior.io.table import read_tracks_table

    path = folder / "tracks.csv"
    path.write_text(text)
    try:
        tracks = read_tracks_table(path)
    except KinpriorInputError:
        TALLY.add("readers", "rejected")
        return
    for t in tracks:
        obs = t.observed
        assert np.all(np.isfinite(t.positions_m[obs])) and np.all(np.isfinite(t.timestamps_s))
        assert np.all(np.diff(t.timestamps_s) > 0)
    TALLY.add("readers", "read")


def check_describe(folder: Path, text: str, fmt: str) -> None:
    path = folder / "tracks.csv"
    path.write_text(text)
    code, out, err = run_cli(["describe", str(path), "--format", fmt, "--no-progress"])
    check_exit("describe", code, err, (0, 2))
    if code == 0:
        if fmt == "json":
            strict_json(out)
        assert "nan" not in out.lower() and "inf" not in out.lower().replace("info", ""), out[:200]


def check_audit_cli(folder: Path, case, tolerance: str, fmt: str, with_history: bool) -> None:
    traj, dt, ffmt, mutation, where, cut = case
    path = write_prediction_file(folder, traj, dt, ffmt, mutation, where, cut)
    argv = ["audit", str(path), "--dt", str(dt), "--tolerance", tolerance, "--format", fmt]
    if with_history:
        argv += ["--history", str(history_file(folder, traj, dt))]
    code, out, err = run_cli(argv)
    check_exit("audit", code, err, (0, 1, 2))
    if code in (0, 1):  # 1: some trajectory infeasible (the linters' convention)
        if fmt == "json":
            data = strict_json(out)
            for r in data["trajectories"]:
                assert math.isfinite(r["worst"]["value"]) and math.isfinite(r["worst"]["limit"])
            assert (code == 1) == any(not r["feasible"] for r in data["trajectories"]), code
        else:
            assert "nan" not in out.lower(), out[:300]


def check_audit_tracks_cli(folder: Path, text: str) -> None:
    path = folder / "tracks.csv"
    path.write_text(text)
    code, out, err = run_cli(["audit", "--tracks", str(path), "--format", "json"])
    check_exit("audit", code, err, (0, 1, 2))
    if code in (0, 1):
        rows = strict_json(out)["tracks"]
        for r in rows:
            if r["judged"]:
                assert math.isfinite(r["worst"]["value"]) and isinstance(r["feasible"], bool)
        assert (code == 1) == any(r["judged"] and not r["feasible"] for r in rows), code


def history_file(folder: Path, traj: np.ndarray, dt: float) -> Path:
    """Track 't' arriving at the first point of mode 0 (finite modes only) at its start speed."""
    p = np.nan_to_num(np.asarray(traj, dtype=np.float64)[0], nan=0.0, posinf=0.0, neginf=0.0)
    v = (p[1] - p[0]) / dt if p.shape[0] > 1 else np.zeros(2)
    rows = ["track_id,timestamp_s,x_m,y_m,object_class"]
    rows += [
        f"t,{k * dt:.6f},{float(p[0, 0] - v[0] * dt * (5 - k))!r},{float(p[0, 1] - v[1] * dt * (5 - k))!r},car"
        for k in range(5)
    ]
    path = folder / "history.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def check_project_cli(folder: Path, case, with_history: bool) -> None:
    import pyarrow.parquet as pq

    from kinprior.feasibility.audit import audit

    traj, dt, ffmt, mutation, where, cut = case
    path = write_prediction_file(folder, traj, dt, ffmt, mutation, where, cut)
    out = folder / "projected.parquet"
    if out.exists():
        out.unlink()
    argv = ["project", str(path), "--dt", str(dt), "--out", str(out), "--no-progress"]
    if with_history:
        argv += ["--history", str(history_file(folder, traj, dt))]
    code, _, err = run_cli(argv)
    check_exit("project", code, err, (0, 1, 2))
    if code in (0, 1):
        tab = pq.read_table(out).to_pydict()
        x, y = np.array(tab["x_m"]), np.array(tab["y_m"])
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.all(np.isfinite(tab["max_change_m"]))
        steps = np.array(tab["step"])
        T = int(steps.max()) + 1
        ok = np.array(tab["success"])[::T]
        assert (code == 1) == (not ok.all())
        if not with_history:  # what succeeded passes the strict audit (the history case is the lead's test)
            P = np.stack([x, y], -1).reshape(-1, T, 2)
            classes = np.array(tab["object_class"])[::T]
            for cls in set(classes):
                sel = ok & (classes == cls)
                if sel.any():
                    assert audit(
                        P[sel], float(dt) if ffmt.startswith("table") else (0.5 if ffmt == "nuscenes" else 0.1), cls
                    ).strictly_feasible.all()


@st.composite
def arrays_for_audit(draw):
    shape = draw(st.sampled_from([(), (2,), (2, 3)]))
    T = draw(st.integers(1, 12))
    H = draw(st.sampled_from([0, 0, 1, 3]))
    scale = draw(st.sampled_from([1e-3, 1.0, 30.0, 1e4, MAX_COORD_M]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    p = rng.normal(0, scale, shape + (T, 2)).cumsum(axis=-2)
    p = np.clip(p, -MAX_COORD_M, MAX_COORD_M)
    if draw(st.booleans()):
        p = np.round(p, 1)  # repeated points, standstill
    if draw(st.integers(0, 9)) == 0:
        p.flat[draw(st.integers(0, p.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    h = None if H == 0 else np.clip(rng.normal(0, scale, (H, 2)).cumsum(axis=0), -MAX_COORD_M, MAX_COORD_M)
    dt = draw(st.one_of(st.floats(1e-3, 10.0), st.sampled_from([0.0, -0.1, float("nan"), float("inf")])))
    cls = draw(st.sampled_from(CLASSES))
    return p, dt, h, cls


def check_audit_api(case) -> None:
    from kinprior.feasibility.audit import QUANTITIES, audit, is_feasible

    p, dt, h, cls = case
    try:
        rep = audit(p, dt, cls, history_m=h)
    except KinpriorInputError:
        TALLY.add("audit_api", "rejected")
        return
    for q in QUANTITIES:
        assert np.all(np.isfinite(rep.values[q])), q
        assert np.all(np.isfinite(rep.excess[q])) and np.all(rep.excess[q] >= 0), q
    assert np.all(np.isfinite(rep.worst_value))
    fast = is_feasible(p, dt, cls, history_m=h, dtype=np.float64)
    np.testing.assert_array_equal(fast, rep.strictly_feasible)
    TALLY.add("audit_api", "judged")


@st.composite
def arrays_for_kinematics(draw):
    T = draw(st.integers(2, 15))
    H = draw(st.sampled_from([0, 1, 3]))
    scale = draw(st.sampled_from([1e-4, 1.0, 50.0, MAX_COORD_M]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    p = np.clip(rng.normal(0, scale, (draw(st.integers(1, 3)), T, 2)).cumsum(axis=-2), -MAX_COORD_M, MAX_COORD_M)
    if draw(st.booleans()):
        p[:, draw(st.integers(0, T - 1)) :] = p[:, :1]  # standstill
    h = None if H == 0 else p[:, :1] - rng.normal(0, scale, (1, H, 2)).cumsum(axis=-2)[:, ::-1]
    return p, draw(st.floats(1e-3, 10.0)), h


def check_kinematics(case) -> None:
    import dataclasses

    import torch

    from kinprior import kinematics as K

    p, dt, h = case
    k_np = K.trajectory_kinematics(p, dt, history_m=h)
    k_t = K.trajectory_kinematics(torch.tensor(p), dt, history_m=None if h is None else torch.tensor(h))
    for f in dataclasses.fields(k_np):
        a = np.asarray(getattr(k_np, f.name))
        b = getattr(k_t, f.name).numpy()
        assert np.all(np.isfinite(a)), f.name
        if f.name == "heading_rad":  # undefined at standstill: compare where the speed is not tiny
            moving = np.asarray(k_np.speed_mps) > 1e-6 * (1 + np.abs(p).max() / dt)
            a, b = np.where(moving, a, 0.0), np.where(moving, b, 0.0)
            d = np.angle(np.exp(1j * (a - b)))
            assert np.abs(d).max(initial=0) < 1e-6, f.name
            continue
        tol = 1e-9 * (1.0 + np.abs(a).max(initial=0.0))
        assert np.abs(a - b).max(initial=0) <= tol, (f.name, np.abs(a - b).max())
    TALLY.add("kinematics", "checked")


#: NaN placements of the losses' cases. ``target`` and ``history`` are left to the
#: ``losses_nan_inputs`` entry, which records (does not assert) what happens: physics_losses
#: does not check them (reported; tests/kinprior/test_properties.py holds a strict xfail).
POISONS = (None, None, None, None, "pred")


@st.composite
def tensors_for_losses(draw, poisons=POISONS):
    T = draw(st.integers(1, 12))
    B = draw(st.integers(1, 3))
    scale = draw(st.sampled_from([1e-3, 1.0, 30.0, 1e4]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    pred = rng.normal(0, scale, (B, T, 2)).cumsum(axis=-2)
    if draw(st.booleans()):
        pred[:, draw(st.integers(0, T - 1)) :] = pred[:, :1]
    target = None if draw(st.booleans()) else pred + rng.normal(0, 0.5, pred.shape)
    mask = None if draw(st.booleans()) else rng.random((B, T)) > 0.3
    H = draw(st.sampled_from([0, 1, 3]))
    hist = None if H == 0 else pred[:, :1] - rng.normal(0, scale, (B, H, 2)).cumsum(axis=-2)[:, ::-1]
    poison = draw(st.sampled_from(poisons))
    return pred, target, mask, hist, draw(st.sampled_from([0.1, 0.5, 1e-3])), draw(st.sampled_from(CLASSES)), poison


def check_losses_nan_inputs(case) -> None:
    """Record whether a NaN target / history is rejected or gives a NaN loss (no assertion)."""
    import torch

    from kinprior.losses import physics_losses

    pred, target, mask, hist, dt, cls, poison = case
    target = (pred + 0.1) if target is None else target.copy()
    hist = (pred[:, :1] - np.arange(3, 0, -1)[None, :, None] * 0.1) if hist is None else hist.copy()
    (target if poison == "target" else hist).flat[0] = np.nan
    try:
        L = physics_losses(torch.tensor(pred), torch.tensor(target), dt, cls, history=torch.tensor(hist))
    except ValueError:
        TALLY.add("losses_nan_inputs", f"NaN {poison} rejected")
        return
    finite = bool(torch.isfinite(L.total(1.0, 0.1, 1.0)))
    TALLY.add("losses_nan_inputs", f"NaN {poison} accepted, loss {'finite' if finite else 'NaN'}")


def check_losses(case) -> None:
    import torch

    from kinprior.losses import physics_losses

    pred, target, mask, hist, dt, cls, poison = case
    if poison == "pred":
        pred = pred.copy()
        pred.flat[0] = np.nan
    elif poison == "target" and target is not None:
        target = target.copy()
        target.flat[0] = np.nan
    elif poison == "history" and hist is not None:
        hist = hist.copy()
        hist.flat[0] = np.nan
    x = torch.tensor(pred, requires_grad=True)
    try:
        L = physics_losses(
            x,
            None if target is None else torch.tensor(target),
            dt,
            cls,
            mask=None if mask is None else torch.tensor(mask),
            history=None if hist is None else torch.tensor(hist),
        )
    except ValueError:
        TALLY.add("losses", "rejected")
        return
    assert poison is None or (poison == "target" and target is None) or (poison == "history" and hist is None), (
        f"NaN in {poison} was accepted"
    )
    total = L.total(1.0, 0.1, 1.0)
    assert torch.isfinite(total) and total >= 0
    total.backward()
    assert torch.isfinite(x.grad).all()
    TALLY.add("losses", "finite")


# --- driving -------------------------------------------------------------------------------


def build(entry: str, folder: Path):
    """The hypothesis test function of one entry point (a no-op once past its deadline)."""
    if entry == "readers":

        @given(st.one_of(cases_for_files().map(lambda c: ("pred", c)), tracks_files().map(lambda c: ("tracks", c))))
        def t(item):
            if out_of_time(entry):
                return
            kind, case = item
            (check_reader if kind == "pred" else check_tracks_reader)(folder, case)
    elif entry == "describe":

        @given(tracks_files(), st.sampled_from(["table", "json", "csv"]))
        def t(text, fmt):
            if out_of_time(entry):
                return
            check_describe(folder, text, fmt)
    elif entry == "audit":

        @given(
            st.one_of(
                st.tuples(
                    cases_for_files(),
                    st.sampled_from(["strict", "measured"]),
                    st.sampled_from(["table", "json", "csv"]),
                    st.booleans(),
                ).map(lambda c: ("pred", c)),
                tracks_files().map(lambda c: ("tracks", c)),
            )
        )
        def t(item):
            if out_of_time(entry):
                return
            kind, case = item
            if kind == "pred":
                check_audit_cli(folder, *case)
            else:
                check_audit_tracks_cli(folder, case)
    elif entry == "project":

        @given(cases_for_files(), st.booleans())
        def t(case, with_history):
            if out_of_time(entry):
                return
            check_project_cli(folder, case, with_history)
    elif entry == "audit_api":

        @given(arrays_for_audit())
        def t(case):
            if out_of_time(entry):
                return
            check_audit_api(case)
    elif entry == "kinematics":

        @given(arrays_for_kinematics())
        def t(case):
            if out_of_time(entry):
                return
            check_kinematics(case)
    elif entry == "losses_nan_inputs":

        @given(tensors_for_losses(poisons=("target", "history")))
        def t(case):
            if out_of_time(entry):
                return
            check_losses_nan_inputs(case)
    elif entry == "losses":

        @given(tensors_for_losses())
        def t(case):
            if out_of_time(entry):
                return
            check_losses(case)
    else:
        raise ValueError(f"unknown entry {entry!r}")
    return t
