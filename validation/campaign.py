"""A resumable campaign of time-budgeted training runs with seeds, filling a ledger.

    python -m validation.campaign --data runs/select/data --out runs/heads --minutes 12 \
        --seeds 0 1 2 --variants positions bounded

Each job is one (variant, seed): ``siptraj train`` on the ``train`` split with the variant's config
(a TOML of overrides on ``--preset``) for ``--minutes`` of wall time (the timed schedule, so a
slower variant makes fewer steps, as it would for a user), then the evaluation of the saved model
on ``--split`` (every key of ``siptraj eval --format json``, through :func:`evaluate_run`). A
finished job appends one JSON line to ``OUT/ledger.jsonl`` or ``--ledger`` (variant, seed, minutes, steps, epochs,
training seconds, metrics); a rerun skips the jobs already in the ledger, resumes a killed
training from its checkpoint and evaluates a trained model that has no ledger line yet. Training
and evaluation run in child processes, so a campaign started before a code change evaluates with
the code on disk when its job ends. ``--re-eval`` recomputes the metrics of every ledger line with
today's code (the training stays as it was). A job trained here also records the training's wall
and CPU seconds and ``train_core_share``, CPU over wall (about 1.0 for a one-thread run alone on
its core; less when another job shared it, and a warning below :data:`SHARED_BELOW`; a resumed
training's covers its last part only).
``--table`` prints the mean, the standard deviation
over seeds and the count of every metric per variant from the ledger alone.

Variants: :data:`VARIANTS` (name -> config overrides); ``--variant NAME:KEY=VALUE,...`` adds one.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

#: the paper's full model (B3): every HASE stage and both PGID parts on. The paper's variants
#: start from it, whatever the preset has off (the av1 preset has S2A, GSF and the physics
#: losses off since 2026-12-21, docs/results.md).
FULL_MODEL = {"a2s": True, "s2a_rel": True, "gsf": True, "physics_query": True, "physics_losses": True}

#: name -> what the variant changes in the full model; the ablations of the paper and the output heads
CHANGES: dict[str, dict] = {
    "positions": {"output_head": "positions", "feasible_output": "none"},
    "positions_projected": {"output_head": "positions", "feasible_output": "project"},
    "positions_tracked": {"output_head": "positions", "feasible_output": "track"},
    "bounded": {"output_head": "bounded_rollout", "feasible_output": "none"},
    "bounded_no_physics_losses": {"output_head": "bounded_rollout", "feasible_output": "none", "physics_losses": False},
    "A1": {"s2a_rel": False, "gsf": False},
    "A2": {"gsf": False},
    "B3": {},
    "B1": {"physics_query": False},
    "B2": {"physics_losses": False},
    # the two parts that did not pay on Argoverse 1 at 15 min, both off: the av1 default since
    # 2026-12-21 (its own campaign, docs/results.md)
    "A1_B2": {"s2a_rel": False, "gsf": False, "physics_losses": False},
    "bev": {"use_bev": True},
    # a cheaper scene grounding: the raw channels sampled directly (no convolution over the map)
    "bev_linear": {"use_bev": True, "bev_adapter": "linear"},
    "no_bev": {"use_bev": False},
}

#: name -> overrides of the preset (TOML values): the full model's switches, then the variant's changes
VARIANTS: dict[str, dict] = {name: {**FULL_MODEL, **change} for name, change in CHANGES.items()}

#: variants evaluated from another variant's trained weights (same training, another output)
SAME_WEIGHTS = {"positions_tracked": "positions", "positions_projected": "positions"}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def parse_variant(spec: str) -> tuple[str, dict]:
    """``NAME:KEY=VALUE,KEY=VALUE`` (VALUE a TOML scalar) -> (name, overrides)."""
    import tomllib

    name, sep, rest = spec.partition(":")
    if not sep or not name:
        raise SystemExit(f"--variant: expected NAME:KEY=VALUE,..., got {spec!r}")
    over = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise SystemExit(f"--variant {name}: expected KEY=VALUE, got {item!r}")
        over[key.strip()] = tomllib.loads(f"v = {value}")["v"]
    return name, over


def read_ledger(path: Path) -> list[dict]:
    """Every line of the ledger (a missing ledger is empty)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


#: The file of a run's training wall and CPU seconds (:func:`timed_call`), beside its log.
CPU_FILE = "train_cpu.json"

#: A one-thread run with less CPU over wall than this shared its core for more than a minute in
#: 15: the rerun rule of docs/results.md.
SHARED_BELOW = 1.0 - 1.0 / 15.0


def timed_call(cmd: list[str], log) -> tuple[int, float, float]:
    """Run ``cmd`` to its end with output to ``log``: (return code, wall seconds, CPU seconds of
    the child and its children, user + system). CPU over wall is the share of one core the run
    had: a one-thread run alone on its core has about 1.0; one sharing its core, less."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return rc, wall, cpu


def _train_stats(run: Path) -> dict:
    rows = list(csv.DictReader(open(run / "log.csv"))) if (run / "log.csv").exists() else []
    last = rows[-1] if rows else {}
    out = {
        "epochs": int(last.get("epoch", 0) or 0),
        "steps": int(float(last["steps"])) if last.get("steps") else None,
        "train_seconds": float(last.get("seconds", 0.0) or 0.0),
    }
    if (run / CPU_FILE).exists():  # absent for runs trained before it was written
        out.update(json.loads((run / CPU_FILE).read_text()))
    return out


def evaluate_run(model_dir: str | Path, data: str | Path, split: str, overrides: dict | None = None) -> dict:
    """``siptraj eval --format json`` of a model folder, with optional config overrides applied
    to the loaded model (e.g. its ``feasible_output``), in this process."""

    from siptraj.data.dataset import load_split
    from siptraj.evaluation.baselines import evaluate_with_baselines
    from siptraj.evaluation.evaluate import predict
    from siptraj.model.folder import load_inference

    model = load_inference(model_dir)
    if overrides:
        model.config = model.config.replace(**overrides)
    cfg = model.config
    sp = load_split(data, split, cfg.data)
    t0 = time.perf_counter()
    info: dict = {}
    pred, prob = predict(model, sp, info=info)
    seconds = time.perf_counter() - t0
    res = evaluate_with_baselines(pred, prob, sp, cfg, model_dir, data)
    res["siptraj"]["predict_seconds_per_scenario"] = seconds / len(sp)
    res["siptraj"]["feasible_output"] = {"mode": cfg.decoder.feasible_output, **info}
    return res


def _eval_child(args) -> int:
    over = json.loads(args.overrides) if args.overrides else None
    res = evaluate_run(args.model, args.data, args.split, over)
    Path(args.result).write_text(json.dumps(res, indent=1))
    return 0


def _commit() -> str | None:
    """The git commit of the code that ran the job (None outside a git checkout)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def _run_job(name: str, over: dict, seed: int, args, out: Path) -> dict | None:
    base = SAME_WEIGHTS.get(name, name)
    run = out / base / f"seed{seed}"
    py = sys.executable
    if not (run / "model" / "model.safetensors").exists():
        if base != name:
            print(f"{name} seed {seed}: waits for {base} seed {seed} to be trained (list {base} first)", flush=True)
            return None
        run.mkdir(parents=True, exist_ok=True)
        toml = run / "variant.toml"
        toml.write_text(f'preset = "{args.preset}"\n' + "".join(f"{k} = {_toml_value(v)}\n" for k, v in over.items()))
        cmd = [py, "-m", "siptraj", "train", "--data", str(args.data), "--config", str(toml), "--out", str(run)]
        cmd += ["--epochs", "1000", "--batch-size", str(args.batch_size), "--lr", str(args.lr)]
        cmd += ["--threads", str(args.threads)]
        cmd += ["--max-minutes", str(args.minutes), "--timed-schedule", "--seed", str(seed)]
        print(" ".join(cmd), flush=True)
        with open(run / "train.log", "a") as log:
            rc, wall, cpu = timed_call(cmd, log)
        if rc != 0:
            print(f"{name} seed {seed}: training failed (rc {rc}), see {run / 'train.log'}", flush=True)
            return None
        share = cpu / wall if wall > 0 else 0.0
        stats = {"train_wall_seconds": wall, "train_cpu_seconds": cpu, "train_core_share": share}
        (run / CPU_FILE).write_text(json.dumps(stats))
        # one thread: CPU over wall is the share of its core; below 1 - 1/15 another job took more
        # than a minute of a 15-minute run (with more threads start-up and loading run on one)
        if args.threads == 1 and share < SHARED_BELOW:
            print(
                f"{name} seed {seed}: had {share:.2f} of its {args.threads} core(s); another job shared them",
                flush=True,
            )
    result = run / f"metrics_{name}_{args.split}.json"
    cmd = [py, "-m", "validation.campaign", "--eval-child", "--model", str(run / "model"), "--data", str(args.data)]
    cmd += ["--split", args.split, "--result", str(result), "--overrides", json.dumps(over)]
    if subprocess.call(cmd) != 0:
        print(f"{name} seed {seed}: evaluation failed", flush=True)
        return None
    return {
        "variant": name,
        "seed": seed,
        "overrides": over,
        "preset": args.preset,
        "minutes": args.minutes,
        "threads": args.threads,
        "cpus": sorted(os.sched_getaffinity(0)),
        "data": str(args.data),
        "split": args.split,
        "run": str(run),
        "commit": _commit(),
        **_train_stats(run),
        "metrics": json.loads(result.read_text()),
    }


TABLE_KEYS = (
    "minADE6",
    "minFDE6",
    "MR6",
    "brier_minFDE6",
    "minADE1",
    "infeasible_rate",
    "infeasible_rate_after_state",
    "infeasible_rate_after_history",
)


def table(lines: list[dict], keys=TABLE_KEYS) -> str:
    """Markdown: per variant the mean +- standard deviation over seeds, the number of seeds, the
    mean steps, and (in brackets) the mean over seeds of each run's standard error over scenarios
    where the ledger has it (``KEY_se``)."""
    by: dict[str, list[dict]] = {}
    for line in lines:
        by.setdefault(line["variant"], []).append(line)
    head = "| variant | seeds | steps | " + " | ".join(keys) + " |"
    out = [head, "|" + "---|" * (3 + len(keys))]
    for name, rows in by.items():
        cells = []
        for k in keys:
            vals = [r["metrics"]["siptraj"].get(k) for r in rows]
            vals = [v for v in vals if v is not None]
            if not vals:
                cells.append("-")
                continue
            pct = k.startswith("infeasible") or k.startswith("MR")
            f = 100.0 if pct else 1.0
            m, s = f * float(np.mean(vals)), f * (float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0)
            ses = [r["metrics"]["siptraj"].get(f"{k}_se") for r in rows]
            se = f" [{f * float(np.mean(ses)):.3f}]" if all(x is not None for x in ses) else ""
            cells.append(f"{m:.3f} ± {s:.3f}{se}" if not pct else f"{m:.1f} ± {s:.1f}{se} %")
        steps = [r["steps"] for r in rows if r.get("steps")]
        st = f"{int(np.mean(steps))}" if steps else "-"
        out.append(f"| {name} | {len(rows)} | {st} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="runs/select/data")
    ap.add_argument("--out", default="runs/heads")
    ap.add_argument("--preset", default="av1")
    ap.add_argument("--split", default="val")
    ap.add_argument("--minutes", type=float, default=12.0, help="training budget per run (wall clock)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--variants", nargs="+", default=["positions", "positions_tracked", "bounded"])
    ap.add_argument("--variant", action="append", default=[], help="NAME:KEY=VALUE,... a variant of your own")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument(
        "--threads",
        type=int,
        default=2,
        help="torch threads per training (1 with the campaign pinned to one core: "
        "taskset -c 0, leaving the other core to other work without slowing the runs)",
    )
    ap.add_argument("--re-eval", action="store_true", help="recompute every ledger line's metrics")
    ap.add_argument("--only", nargs="*", help="with --re-eval: these variants only")
    ap.add_argument("--table", action="store_true", help="print the ledger's table and exit")
    ap.add_argument(
        "--stop-file",
        help="stop before the next job while this file exists (a finished job is never cut short: "
        "touch it to free the CPU at the next job boundary)",
    )
    ap.add_argument(
        "--ledger",
        default=None,
        help="the ledger file (default OUT/ledger.jsonl); a tracked path, e.g. docs/ledgers/*.jsonl, carries a "
        "campaign across sittings on fresh checkouts",
    )
    ap.add_argument("--eval-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--model", help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    ap.add_argument("--overrides", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.eval_child:
        return _eval_child(args)
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # the children (training, evaluation) inherit it
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ledger = Path(args.ledger) if args.ledger else out / "ledger.jsonl"
    ledger.parent.mkdir(parents=True, exist_ok=True)
    if args.table:
        print(table(read_ledger(ledger)))
        return 0
    variants = dict(VARIANTS)
    for spec in args.variant:
        name, over = parse_variant(spec)
        variants[name] = over
        args.variants.append(name)
    if args.re_eval:
        lines = read_ledger(ledger)
        for line in lines:
            if args.only and line["variant"] not in args.only:
                continue
            run = Path(line["run"])
            result = run / f"metrics_{line['variant']}_{line['split']}.json"
            cmd = [sys.executable, "-m", "validation.campaign", "--eval-child", "--model", str(run / "model")]
            cmd += ["--data", line["data"], "--split", line["split"], "--result", str(result)]
            cmd += ["--overrides", json.dumps(line["overrides"])]
            subprocess.check_call(cmd)
            line["metrics"] = json.loads(result.read_text())
        ledger.write_text("".join(json.dumps(x) + "\n" for x in lines))
        print(table(lines))
        return 0
    unknown = [v for v in args.variants if v not in variants]
    if unknown:
        raise SystemExit(f"--variants: unknown {unknown}; known: {sorted(variants)}")
    # seeds outermost: a campaign cut short has every variant at the same number of seeds
    for seed in args.seeds:
        for name in args.variants:
            done = {(x["variant"], x["seed"]) for x in read_ledger(ledger)}
            if (name, seed) in done:
                continue
            if args.stop_file and Path(args.stop_file).exists():
                print(f"{args.stop_file} exists: stopping before {name} seed {seed}", flush=True)
                print(table(read_ledger(ledger)))
                return 0
            line = _run_job(name, variants[name], seed, args, out)
            if line is not None:
                with open(ledger, "a") as f:
                    f.write(json.dumps(line) + "\n")
                print(f"{name} seed {seed}: minADE6 {line['metrics']['siptraj']['minADE6']:.3f}", flush=True)
    print(table(read_ledger(ledger)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
