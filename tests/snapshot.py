"""A snapshot of what the project computes, for refactors that must not change a bit.

:func:`compute_snapshot` runs the public entry points (the ``kinprior`` and ``siptraj`` top-level
names and both command lines) on fixed inputs: random trajectories of three classes (feasible
and not), the reader fixtures of ``tests/fixtures``, a small generated benchmark split, a short
training run, its evaluation and predictions. It returns ``{name: array}``; text outputs are
stored as their UTF-8 bytes (``uint8``). Only public names that a restructuring keeps are used,
so the same function runs before and after one.

* ``tests/test_snapshot.py`` compares today's snapshot with the one committed in
  ``tests/fixtures/snapshot.npz`` (written before the refactor of issue 25).
* ``python -m validation.snapshot --compare REV`` runs this module at another commit (a git
  worktree) and here, and reports every array that differs in a single bit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np

FIXTURES = Path(__file__).resolve().parent / "fixtures"

#: text outputs whose lines name a path or a duration, dropped before the comparison
_VOLATILE = ("seconds", "elapsed", "/tmp", "wall", "minutes", "time_s", '_s":', "path", "dir")


def _flat(prefix: str, obj, out: dict[str, np.ndarray]) -> None:
    """Every array, number and string reachable from ``obj`` (dataclasses, dicts, lists)."""
    import torch

    if obj is None:
        return
    if isinstance(obj, torch.Tensor):
        out[prefix] = obj.detach().cpu().numpy().copy()
    elif isinstance(obj, np.ndarray):
        if obj.dtype == object:
            out[prefix] = np.frombuffer(repr(obj.tolist()).encode(), dtype=np.uint8)
        else:
            out[prefix] = obj.copy()
    elif isinstance(obj, (bool, int, float, np.number, np.bool_)):
        out[prefix] = np.asarray(obj)
    elif isinstance(obj, str):
        out[prefix] = np.frombuffer(obj.encode(), dtype=np.uint8)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            _flat(f"{prefix}.{f.name}", getattr(obj, f.name), out)
    elif isinstance(obj, dict):
        for k in sorted(obj, key=str):
            _flat(f"{prefix}.{k}", obj[k], out)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _flat(f"{prefix}[{i}]", v, out)


def _text(s: str) -> np.ndarray:
    keep = [ln for ln in s.splitlines() if not any(v in ln for v in _VOLATILE)]
    return np.frombuffer("\n".join(keep).encode(), dtype=np.uint8)


def _cli(main, argv: list[str]) -> tuple[int, str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse
            rc = exc.code
    return int(rc or 0), buf.getvalue()


def _trajectories(rng: np.random.Generator, n: int, T: int, dt: float, speed: float, wild: float) -> np.ndarray:
    """(n, T, 2) smooth random paths: speed profile and heading driven by random accelerations,
    ``wild`` scaling them (large: infeasible)."""
    a = rng.normal(0, wild, size=(n, T))
    w = rng.normal(0, wild * 0.05, size=(n, T))
    v = np.clip(speed + np.cumsum(a, axis=1) * dt, 0, None)
    th = rng.uniform(-np.pi, np.pi, size=(n, 1)) + np.cumsum(w, axis=1) * dt
    step = np.stack([v * np.cos(th), v * np.sin(th)], -1) * dt
    return np.cumsum(step, axis=1) + rng.normal(0, 20, size=(n, 1, 2))


def kinprior_snapshot(out: dict[str, np.ndarray]) -> None:
    """The kinprior API on random trajectories: audit, strict check, projection (both solvers),
    losses and their gradients, the bounded and tracked rollouts."""
    import torch

    import kinprior

    rng = np.random.default_rng(20261220)
    dt = 0.1
    for cls, speed in (("vehicle", 12.0), ("cyclist", 5.0), ("pedestrian", 1.3)):
        traj = _trajectories(rng, 16, 30, dt, speed, {"vehicle": 3.0, "cyclist": 2.0, "pedestrian": 1.0}[cls])
        hist = traj[:, :3] - (traj[:, 3:6] - traj[:, :3])  # a history that continues the path backwards
        traj = traj[:, 3:]
        for h_name, h in (("nohist", None), ("hist", hist)):
            key = f"kp.{cls}.{h_name}"
            _flat(f"{key}.audit", kinprior.audit(traj, dt, cls, history_m=h), out)
            out[f"{key}.is_feasible"] = np.asarray(kinprior.is_feasible(traj, dt, cls, history_m=h))
            sel = traj[:4] if h is None else traj[:4]
            hs = None if h is None else h[:4]
            _flat(f"{key}.project_ipm", kinprior.project(sel, dt, cls, history_m=hs), out)
        _flat(f"kp.{cls}.project_ipopt", kinprior.project(traj[:2], dt, cls, solver="ipopt"), out)

        pred = torch.tensor(traj, dtype=torch.float64, requires_grad=True)
        tgt = torch.tensor(traj + rng.normal(0, 0.05, size=traj.shape))
        ht = torch.tensor(hist)
        terms = kinprior.physics_losses(pred, tgt, dt, cls, history=ht)
        _flat(f"kp.{cls}.losses", terms, out)
        total = sum(getattr(terms, f.name) for f in dataclasses.fields(terms))
        total.backward()
        out[f"kp.{cls}.losses.grad"] = pred.grad.numpy().copy()

        u = torch.tensor(rng.normal(0, 1.5, size=(16, 27, 2)), requires_grad=True)
        state = {"history_m": torch.tensor(hist)}
        y = kinprior.bounded_rollout(u, state, dt, cls)
        y.square().sum().backward()
        out[f"kp.{cls}.bounded_rollout"] = y.detach().numpy().copy()
        out[f"kp.{cls}.bounded_rollout.grad"] = u.grad.numpy().copy()
        out[f"kp.{cls}.track_rollout"] = kinprior.track_rollout(torch.tensor(traj), state, dt, cls).numpy().copy()
        out[f"kp.{cls}.track_rollout.pole"] = (
            kinprior.track_rollout(torch.tensor(traj), state, dt, cls, pole=0.5).numpy().copy()
        )


def tracks_snapshot(out: dict[str, np.ndarray], tmp: Path) -> None:
    """The readers, the smoother and the three kinprior commands on the fixtures."""
    import kinprior
    from kinprior.cli import main as kp_main

    inputs = {
        "av2_scenario": FIXTURES / "av2_scenario" / "scenario_fixture.parquet",
        "av2_sensor": FIXTURES / "av2_sensor" / "log",
        "kitti": FIXTURES / "kitti" / "label_02" / "0000.txt",
    }
    for name, path in inputs.items():
        rc, text = _cli(kp_main, ["describe", str(path), "--format", "json"])
        out[f"cli.describe.{name}.rc"] = np.asarray(rc)
        out[f"cli.describe.{name}"] = _text(text)
        rc, text = _cli(kp_main, ["audit", "--tracks", str(path), "--format", "json", "--exit-zero"])
        out[f"cli.audit_tracks.{name}.rc"] = np.asarray(rc)
        out[f"cli.audit_tracks.{name}"] = _text(text)
    preds = FIXTURES / "predictions"
    for name, argv in (
        ("table", [str(preds / "table.csv"), "--dt", "0.1"]),
        ("av2", [str(preds / "av2_submission.parquet")]),
        ("nuscenes", [str(preds / "nuscenes.json")]),
    ):
        for fmt in ("json", "csv"):
            rc, text = _cli(kp_main, ["audit", *argv, "--format", fmt])
            out[f"cli.audit.{name}.{fmt}.rc"] = np.asarray(rc)
            out[f"cli.audit.{name}.{fmt}"] = _text(text)
        rc, text = _cli(kp_main, ["audit", *argv, "--violations", "--format", "csv"])
        out[f"cli.violations.{name}"] = _text(text)
    target = tmp / "projected.csv"
    rc, text = _cli(kp_main, ["project", str(preds / "table.csv"), "--dt", "0.1", "--out", str(target)])
    out["cli.project.table.rc"] = np.asarray(rc)
    out["cli.project.table"] = _text(text)
    if target.exists():
        out["cli.project.table.file"] = _text(target.read_text())

    # the Python readers and smoother (every track's smoothed states)
    from kinprior.io import read_tracks

    tracks = read_tracks(str(inputs["av2_scenario"]))
    for method in ("batched", "filterpy"):
        sm = kinprior.smooth_tracks(tracks[:6], method=method)
        for i, s in enumerate(sm):
            _flat(f"smooth.{method}[{i}]", s, out)
    _flat("fit_noise", kinprior.fit_noise(tracks), out)


def model_snapshot(out: dict[str, np.ndarray], tmp: Path) -> None:
    """The network on example batches (both heads, two presets), its loss and gradients."""
    import torch

    import siptraj

    torch.set_num_threads(1)
    for head in ("positions", "bounded_rollout"):
        for preset in ("cpu", "av1"):
            cfg = siptraj.SIPTrajConfig.preset(preset).replace(output_head=head)
            torch.manual_seed(0)
            model = siptraj.SIPTraj(cfg)
            batch = siptraj.example_batch(cfg, batch_size=3, seed=1)
            model.train()
            res = model(batch)
            _flat(f"sp.{preset}.{head}.out", res, out)
            terms = siptraj.siptraj_loss(res, batch, cfg)
            _flat(f"sp.{preset}.{head}.loss", terms, out)
            terms.total.backward()
            out[f"sp.{preset}.{head}.grad_norm"] = np.asarray(
                [p.grad.norm().item() if p.grad is not None else -1.0 for p in model.parameters()]
            )
            model.eval()
            with torch.no_grad():
                _flat(f"sp.{preset}.{head}.eval", model(batch), out)


def cli_snapshot(out: dict[str, np.ndarray], tmp: Path) -> None:
    """The siptraj command line: generate a small split, train briefly, evaluate and predict."""
    import torch

    from siptraj.cli import main as sp_main

    torch.set_num_threads(1)
    data = tmp / "data"
    rc, _ = _cli(
        sp_main, ["generate", "--out", str(data), "--train", "40", "--val", "12", "--test", "0", "--seed", "3"]
    )
    out["sp.cli.generate.rc"] = np.asarray(rc)
    for split in ("train", "val"):
        for f in sorted((data / split).iterdir()):
            if f.suffix == ".npy":
                out[f"sp.cli.generate.{split}.{f.stem}"] = np.load(f, allow_pickle=False)
            elif f.suffix in (".json", ".txt", ".csv"):
                out[f"sp.cli.generate.{split}.{f.name}"] = _text(f.read_text())
    run = tmp / "run"
    argv = ["train", "--data", str(data), "--out", str(run), "--epochs", "2", "--batch-size", "8", "--seed", "0"]
    rc, _ = _cli(sp_main, argv)
    out["sp.cli.train.rc"] = np.asarray(rc)
    from safetensors.numpy import load_file

    weights = load_file(str(run / "model" / "model.safetensors"))
    for k in sorted(weights):
        out[f"sp.cli.train.weights.{k}"] = weights[k]
    rc, text = _cli(
        sp_main, ["eval", "--model", str(run / "model"), "--data", str(data), "--split", "val", "--format", "json"]
    )
    out["sp.cli.eval.rc"] = np.asarray(rc)
    try:
        metrics: dict[str, np.ndarray] = {}
        _flat("sp.cli.eval", json.loads(text), metrics)
        out.update({k: v for k, v in metrics.items() if not any(w in k for w in ("second", "time", "path"))})
    except json.JSONDecodeError:
        out["sp.cli.eval.text"] = _text(text)
    table = tmp / "pred.csv"
    rc, _ = _cli(
        sp_main, ["predict", "--model", str(run / "model"), "--data", str(data), "--split", "val", "--out", str(table)]
    )
    out["sp.cli.predict.rc"] = np.asarray(rc)
    if table.exists():
        out["sp.cli.predict.file"] = _text(table.read_text())


#: the parts of the snapshot: name -> function(out, tmp); the test runs the fast ones
PARTS = {
    "kinprior": lambda out, tmp: kinprior_snapshot(out),
    "tracks": tracks_snapshot,
    "model": model_snapshot,
    "cli": cli_snapshot,
}
FAST_PARTS = ("kinprior", "tracks", "model")


def compute_snapshot(tmp: str | Path, parts: tuple[str, ...] = tuple(PARTS)) -> dict[str, np.ndarray]:
    """The outputs of ``parts`` (:data:`PARTS`), ``{name: array}`` (``tmp``: a scratch folder)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    tmp = Path(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    out: dict[str, np.ndarray] = {}
    for name in parts:
        PARTS[name](out, tmp)
    # durations differ from run to run
    return {k: v for k, v in out.items() if not any(w in k.rsplit(".", 1)[-1] for w in ("time_s", "seconds"))}


def fingerprint(a: np.ndarray) -> dict:
    """A small record of an array: dtype, shape, the SHA-256 of its bytes (the bit-for-bit check)
    and, for floating arrays, the sum, the sum of magnitudes and the first 8 values (the check
    within a tolerance, for a machine whose kernels round differently)."""
    a = np.ascontiguousarray(a)
    rec = {"dtype": str(a.dtype), "shape": list(a.shape), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}
    if np.issubdtype(a.dtype, np.floating):
        f = a.astype(np.float64).ravel()
        fin = np.where(np.isfinite(f), f, 0.0)
        rec["sum"] = float(fin.sum())
        rec["abs_sum"] = float(np.abs(fin).sum())
        rec["nonfinite"] = int((~np.isfinite(f)).sum())
        rec["head"] = [float(x) if np.isfinite(x) else repr(float(x)) for x in f[:8]]
    return rec


def fingerprints(snap: dict[str, np.ndarray]) -> dict[str, dict]:
    """:func:`fingerprint` of every array."""
    return {k: fingerprint(v) for k, v in sorted(snap.items())}


def differences(before: dict[str, dict], after: dict[str, dict], rtol: float = 0.0) -> list[str]:
    """The names of ``before`` (fingerprints) missing from ``after`` or changed: ``rtol = 0``, in
    any bit (the SHA-256); otherwise dtype, shape, non-finite count and integers exactly, and the
    floating sums and first values within ``rtol`` (relative to the sum of magnitudes)."""
    bad = []
    for k, a in before.items():
        b = after.get(k)
        if b is None:
            bad.append(f"{k}: missing")
        elif (a["dtype"], a["shape"]) != (b["dtype"], b["shape"]):
            bad.append(f"{k}: {a['dtype']}{a['shape']} -> {b['dtype']}{b['shape']}")
        elif a["sha256"] == b["sha256"]:
            continue
        elif rtol == 0.0 or "sum" not in a or a["nonfinite"] != b["nonfinite"]:
            bad.append(f"{k}: differs")
        else:
            scale = max(a["abs_sum"], 1e-300)
            worst = max(abs(a["sum"] - b["sum"]), abs(a["abs_sum"] - b["abs_sum"])) / scale
            heads = [(x, y) for x, y in zip(a["head"], b["head"]) if not isinstance(x, str)]
            worst = max([worst] + [abs(x - y) / max(abs(x), 1e-12) for x, y in heads if abs(x - y) > 1e-12])
            if worst > rtol:
                bad.append(f"{k}: differs by {worst:.3g} (relative)")
    return bad
