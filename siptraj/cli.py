"""``siptraj`` command line: generate, import, train, eval, predict, av1-report, warm-compile, demo.

One ``add_<command>`` function per subcommand builds its options (:func:`build_parser`), one
``run_<command>`` function runs it (:data:`COMMANDS`); :func:`main` parses, dispatches and turns the
errors a user can fix into exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def config_of(args):
    """The config of a command: ``--config`` (a TOML file) if given, else ``--preset``."""
    from siptraj.config import SIPTrajConfig

    return SIPTrajConfig.from_toml(args.config) if getattr(args, "config", None) else SIPTrajConfig.preset(args.preset)


# ---------------------------------------------------------------------------------------- options
def add_generate(sub) -> None:
    """``siptraj generate``: the synthetic benchmark's splits."""
    g = sub.add_parser("generate", help="generate benchmark splits")
    g.add_argument("--out", required=True)
    g.add_argument("--preset", default="cpu")
    g.add_argument("--config")
    g.add_argument("--train", type=int, default=6000)
    g.add_argument("--val", type=int, default=400)
    g.add_argument("--test", type=int, default=1000)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--workers", type=int, default=2)


def add_import(sub) -> None:
    """``siptraj import av1`` and ``siptraj import tracks``: real data into the sample cache."""
    im = sub.add_parser("import", help="import real data into the sample cache (av1: Argoverse 1; tracks: any tracks)")
    sp = im.add_subparsers(dest="dataset", required=True)
    a = sp.add_parser("av1", help="Argoverse 1 forecasting: CSV file / folder of CSV files / parquet bundle")
    a.add_argument("src", help="the CSV file, the folder of CSV files or the parquet bundle")
    a.add_argument("--out", required=True)
    a.add_argument(
        "--splits", default="train=0.9,val=0.1", help="NAME=FRACTION,... (by scenario; test=1 puts all in test)"
    )
    a.add_argument("--seed", type=int, default=0)
    a.add_argument(
        "--targets",
        choices=("agent", "moving"),
        default="moving",
        help="training targets: the AGENT only, or also every other track present in all 50 frames that moves "
        "(val / test always take the AGENT only)",
    )
    a.add_argument(
        "--min-history-frames",
        type=int,
        default=20,
        help="with --targets moving: other tracks observed in at least this many of the 20 history frames (the "
        "last included) and all 30 future frames (20: present in all 50)",
    )
    a.add_argument("--preset", default="av1")
    a.add_argument("--config")
    a.add_argument("--workers", type=int, default=2)
    add_import_tracks(sp)
    add_import_av2(sp)


def add_import_av2(sp) -> None:
    """``siptraj import av2``: Argoverse 2 motion-forecasting scenarios (:mod:`siptraj.data.av2`)."""
    a = sp.add_parser("av2", help="Argoverse 2 motion forecasting: scenario_<id>.parquet (5 s history, 6 s future)")
    a.add_argument("src", help="a scenario_<id>.parquet, or a folder of them (at any depth)")
    a.add_argument("--out", required=True)
    a.add_argument("--splits", default="train=0.9,val=0.1", help="NAME=FRACTION,... (by scenario)")
    a.add_argument("--seed", type=int, default=0)
    a.add_argument(
        "--targets",
        choices=("focal", "moving"),
        default="focal",
        help="training targets: the focal track, or also every other track observed at all 110 frames that moves "
        "(val / test always take the focal track only)",
    )
    a.add_argument("--preset", default="av2")
    a.add_argument("--config")
    a.add_argument("--workers", type=int, default=1)


def add_import_tracks(sp) -> None:
    """``siptraj import tracks``: windows of any track source kinprior reads (:mod:`siptraj.data.tracks`)."""
    from kinprior.io.detect import INPUT_FORMATS

    t = sp.add_parser("tracks", help="windows of any tracks kinprior describe reads (tracker tables, KITTI, AV2, ...)")
    t.add_argument("tables", nargs="+", metavar="TABLE", help="track files, one sequence each (kinprior describe's)")
    t.add_argument("--out", required=True)
    t.add_argument("--history-s", type=float, required=True, help="history H: H / dt frames, the current included")
    t.add_argument("--future-s", type=float, required=True, help="future F: F / dt frames to predict")
    t.add_argument("--dt-s", type=float, required=True, help="the frame grid's step (the config's dt_s)")
    t.add_argument("--splits", default="train=0.9,val=0.1", help="NAME=FRACTION,... (by contiguous time blocks)")
    t.add_argument("--stride-s", type=float, default=None, help="a window every S s (default: H + F, no overlap)")
    t.add_argument("--block-s", type=float, default=None, help="split block length (default: 5 windows, >= H + F)")
    t.add_argument(
        "--targets",
        choices=("moving", "all"),
        default="moving",
        help="targets in every split: the tracks covered through the window that move >= 3 m (moving), or all",
    )
    t.add_argument("--min-history-frames", type=int, default=None, help="a target's covered history frames (all)")
    t.add_argument("--input-format", choices=INPUT_FORMATS, default="auto", help="reader (default: by file name)")
    t.add_argument("--columns", default=None, help="a table's own column names, e.g. track_id=ID,timestamp_ms=t")
    t.add_argument("--class", dest="default_class", default="vehicle", help="class of a table without object_class")
    t.add_argument("--sort", action="store_true", help="sort each track's rows by time instead of refusing them")
    t.add_argument("--fit-noise", action="store_true", help="fit the smoother's noise per class to these tracks")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--preset", default="av1")
    t.add_argument("--config")
    t.add_argument("--workers", type=int, default=1)


def add_train(sub) -> None:
    """``siptraj train``: train on a cache's splits."""
    t = sub.add_parser("train", help="train on generated splits (resumes from OUT/checkpoint.pt)")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--preset", default="cpu")
    t.add_argument("--config")
    t.add_argument("--epochs", type=int, default=8)
    t.add_argument("--batch-size", type=int, default=32)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--tensorboard", action="store_true")
    t.add_argument(
        "--max-minutes", type=float, default=0.0, help="stop after this many minutes of training (0: no limit)"
    )
    t.add_argument("--warmup-epochs", type=float, default=1.0)
    t.add_argument(
        "--timed-schedule",
        action="store_true",
        help="with --max-minutes: warm-up and cosine follow the elapsed share of the budget; stop at its end",
    )
    t.add_argument(
        "--compile-rollout",
        action="store_true",
        help="compile the bounded rollout's step (torch.compile; under a minute once, faster bounded_rollout steps)",
    )
    t.add_argument("--threads", type=int, default=2, help="torch's intra-op threads (default 2)")
    t.add_argument("--init", help="model folder to start from (tensors of matching name and shape are copied)")
    t.add_argument(
        "--mirror-prob",
        type=float,
        default=0.0,
        help="share of training samples mirrored across the target's heading axis per step (0: off)",
    )
    t.add_argument(
        "--repeat",
        default="",
        metavar="FIELD=VALUE:N",
        help="samples whose info FIELD equals VALUE appear N times per epoch (e.g. object_type=AGENT:2; default: none)",
    )


def add_eval_predict(sub) -> None:
    """``siptraj eval`` and ``siptraj predict``: a trained model folder on a split."""
    e = sub.add_parser("eval", help="evaluate a trained model folder on a split")
    e.add_argument("--model", required=True, help="folder with model.safetensors + config.json")
    e.add_argument("--data", required=True)
    e.add_argument("--split", default="test")
    e.add_argument("--out", help="write the metrics JSON here")
    e.add_argument(
        "--format",
        choices=("full", "json"),
        default="full",
        help="full: every metric and breakdown of SIPTraj; json: per model (siptraj and the baselines "
        "constant_velocity, constant_velocity_kinprior, nearest_neighbour) the headline metrics",
    )
    e.add_argument(
        "--nn-bank", help="nearest-neighbour bank (.npz; default: MODEL/nearest_neighbour.npz, else DATA/train)"
    )
    e.add_argument(
        "--project",
        type=int,
        default=0,
        metavar="N",
        help="also project the first N modes that are infeasible (full: after the smoothed history; json: after the "
        "state) and report the metrics after it (json: the entry siptraj_projected, with its wall time per scenario)",
    )
    p = sub.add_parser("predict", help="write predictions of a split as a long table (kinprior audit can read it)")
    p.add_argument("--model", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--out", required=True, help="CSV path (--format csv) or the submission's .parquet (--format av2)")
    p.add_argument(
        "--format",
        choices=("csv", "av2"),
        default="csv",
        help="csv: the long table; av2: the AV2 motion-forecasting submission (6 most probable modes, city frame)",
    )
    p.add_argument(
        "--history-out", default=None, help="also write the targets' observed histories here (kinprior audit --history)"
    )


def add_reports(sub) -> None:
    """``siptraj av1-report``, ``siptraj warm-compile`` and ``siptraj demo``."""
    r = sub.add_parser("av1-report", help="write the Argoverse 1 report (tables, per city, plots of real scenes)")
    r.add_argument("--model", required=True)
    r.add_argument("--data", required=True)
    r.add_argument("--split", default="val")
    r.add_argument("--metrics", required=True, help="the JSON of siptraj eval --format json")
    r.add_argument("--log", help="training log.csv")
    r.add_argument("--out", required=True)
    r.add_argument(
        "--extra",
        action="append",
        default=[],
        metavar="NAME=JSON",
        help="another run's eval JSON to tabulate (its siptraj entry); split at the last =",
    )
    r.add_argument("--command", default="", help="the command to quote in the report")
    wc = sub.add_parser(
        "warm-compile",
        help="compile the bounded rollout's step for a preset into inductor's cache (TORCHINDUCTOR_CACHE_DIR)",
    )
    wc.add_argument("--preset", default="cpu")
    wc.add_argument("--batch-size", type=int, default=32)
    d = sub.add_parser("demo", help="the README's main job")
    d.add_argument("--out", default="out/demo")
    d.add_argument("--train", type=int, default=6000)
    d.add_argument("--epochs", type=int, default=30, help="upper bound; the time budget ends training")
    d.add_argument("--max-minutes", type=float, default=6.5, help="training budget (timed schedule)")
    d.add_argument("--seed", type=int, default=0)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand."""
    ap = argparse.ArgumentParser(prog="siptraj", description="SIPTraj: map-free BEV-grounded trajectory prediction")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for add in (add_generate, add_import, add_train, add_eval_predict, add_reports):
        add(sub)
    return ap


# ------------------------------------------------------------------------------------- commands
def run_generate(args) -> int:
    """Generate the train, val and test splits asked for (a count of 0 skips a split)."""
    from siptraj.data.bench.generate import generate_split

    cfg = config_of(args)
    for split in ("train", "val", "test"):
        n = getattr(args, split)
        if n > 0:
            print(generate_split(args.out, split, n, cfg.data, seed=args.seed, workers=args.workers))
    return 0


def run_import(args) -> int:
    """Import Argoverse 1, or the windows of any tracks, into the cache."""
    from siptraj.data.scenes import parse_splits

    cfg = config_of(args)
    if args.dataset == "tracks":
        return run_import_tracks(args, cfg, parse_splits(args.splits))
    if args.dataset == "av2":
        from siptraj.data.av2 import import_av2

        contract = args.config if args.config else f"the {args.preset} preset"
        splits = parse_splits(args.splits)
        import_av2(args.src, args.out, splits, cfg.data, args.seed, args.targets, args.workers, contract=contract)
        return 0
    from siptraj.data.av1 import import_av1

    import_av1(
        args.src,
        args.out,
        parse_splits(args.splits),
        cfg.data,
        seed=args.seed,
        targets=args.targets,
        workers=args.workers,
        min_history_frames=args.min_history_frames,
    )
    return 0


def run_import_tracks(args, cfg, splits: dict[str, float]) -> int:
    """``siptraj import tracks`` (:func:`siptraj.data.tracks.import_tracks`)."""
    from kinprior.io.table import parse_column_mapping
    from siptraj.data.tracks import import_tracks

    import_tracks(
        args.tables,
        args.out,
        splits,
        cfg.data,
        args.history_s,
        args.future_s,
        args.dt_s,
        stride_s=args.stride_s,
        block_s=args.block_s,
        targets=args.targets,
        min_history_frames=args.min_history_frames,
        input_format=args.input_format,
        default_class=args.default_class,
        columns=parse_column_mapping(args.columns) if args.columns else None,
        sort=args.sort,
        fit_noise=args.fit_noise,
        seed=args.seed,
        workers=args.workers,
        contract=args.config if args.config else f"the {args.preset} preset",
    )
    return 0


def run_train(args) -> int:
    """Train (validating on ``val`` where the cache has it), then save the nearest-neighbour bank."""
    from siptraj.data.dataset import load_split
    from siptraj.evaluation.baselines import write_nn_bank
    from siptraj.evaluation.evaluate import validation_metrics
    from siptraj.training.train import TrainConfig, train

    cfg = config_of(args)
    tr = load_split(args.data, "train", cfg.data)
    va = load_split(args.data, "val", cfg.data) if (Path(args.data) / "val" / "manifest.json").exists() else None
    tc = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        tensorboard=args.tensorboard,
        max_minutes=args.max_minutes,
        warmup_epochs=args.warmup_epochs,
        timed_schedule=args.timed_schedule,
        mirror_prob=args.mirror_prob,
        repeat=args.repeat,
        compile_rollout=args.compile_rollout,
        threads=args.threads,
    )
    train(cfg, tc, tr, args.out, va, init_from=args.init, validate=validation_metrics if va is not None else None)
    write_nn_bank(tr, Path(args.out) / "model" / "nearest_neighbour.npz")
    print(Path(args.out) / "model")
    return 0


def print_json(res: dict, out: str | None) -> int:
    """Print ``res`` as indented JSON (and write it to ``out`` if given)."""
    text = json.dumps(res, indent=1)
    if out:
        Path(out).write_text(text)
    print(text)
    return 0


def eval_json(args, model, split, pred: np.ndarray, prob: np.ndarray, fo_info: dict, predict_s: float) -> dict:
    """``siptraj eval --format json``: SIPTraj and the baselines' headline metrics, the feasible
    output's counts and timing, and with ``--project`` the entry ``siptraj_projected``."""
    from siptraj.evaluation.baselines import evaluate_with_baselines, headline_metrics
    from siptraj.evaluation.evaluate import project_infeasible, state_prefix_of

    cfg = model.config
    dt_s = cfg.data.dt_s
    res = evaluate_with_baselines(pred, prob, split, cfg, args.model, args.data, args.nn_bank)
    res["siptraj"]["feasible_output"] = {"mode": cfg.decoder.feasible_output, **fo_info}
    res["siptraj"]["predict_seconds_per_scenario"] = predict_s / max(len(split), 1)
    if args.project > 0:
        rows = np.arange(len(split))
        t0 = time.perf_counter()
        proj, info = project_infeasible(
            pred, prob, split, rows, dt_s, args.project, prefix=state_prefix_of(split, rows, dt_s)
        )
        info["seconds_per_scenario"] = (time.perf_counter() - t0) / len(split)
        res["siptraj_projected"] = {**headline_metrics(proj, prob, split, dt_s), "projection": info}
    return res


def eval_full(args, split, pred: np.ndarray, prob: np.ndarray, dt_s: float) -> dict:
    """``siptraj eval --format full``: every metric and breakdown, and with ``--project`` the
    entry ``after_projection``."""
    from siptraj.evaluation.evaluate import evaluate_predictions, project_infeasible

    res = evaluate_predictions(pred, prob, split, dt_s)
    if args.project > 0:
        proj, info = project_infeasible(pred, prob, split, np.arange(len(split)), dt_s, args.project)
        res["after_projection"] = {**evaluate_predictions(proj, prob, split, dt_s), "projection": info}
    return res


def run_eval_predict(args) -> int:
    """Predict a split with a model folder, then evaluate (``eval``) or write the table (``predict``)."""
    from siptraj.data.dataset import load_split
    from siptraj.evaluation.evaluate import predict, write_predictions
    from siptraj.model.folder import load_inference

    if args.cmd == "predict" and args.format == "av2":
        from siptraj.evaluation.av2_submission import check_submission_options

        check_submission_options(args.out, args.history_out)
    model = load_inference(args.model)
    dt_s = model.config.data.dt_s
    split = load_split(args.data, args.split, model.config.data)
    t0 = time.perf_counter()
    fo_info: dict = {}
    pred, prob = predict(model, split, info=fo_info)
    predict_s = time.perf_counter() - t0
    if args.cmd == "eval" and args.format == "json":
        return print_json(eval_json(args, model, split, pred, prob, fo_info, predict_s), args.out)
    if args.cmd == "eval":
        return print_json(eval_full(args, split, pred, prob, dt_s), args.out)
    if args.format == "av2":
        from siptraj.evaluation.av2_submission import write_av2_submission

        written = write_av2_submission(args.out, pred, prob, split, dt_s)
        print(f"{args.out}: AV2 submission, {written['tracks']} tracks x {written['modes']} modes, city frame")
        return 0
    written = write_predictions(args.out, pred, prob, split, dt_s, args.history_out)
    print(f"{args.out}: {written['rows']} rows, frame {'/'.join(written['frame'])}")
    if args.history_out:
        print(f"{args.history_out}: the targets' histories (kinprior audit {args.out} --history {args.history_out})")
    return 0


def run_av1_report(args) -> int:
    """Write the Argoverse 1 report."""
    from siptraj.evaluation.av1_report import write_av1_report

    extra = {}
    for item in args.extra:
        name, eq, path = item.rpartition("=")  # the last "=": a name may hold one
        if not eq:
            raise ValueError(f"--extra: expected NAME=JSON, got {item!r}")
        extra[name] = path
    print(
        write_av1_report(
            args.out, args.model, args.data, args.split, args.metrics, args.log, extra, command=args.command
        )
    )
    return 0


def run_warm_compile(args) -> int:
    """Compile the bounded rollout's step of a preset into inductor's cache."""
    from siptraj.config import SIPTrajConfig
    from siptraj.training.train import warm_compile

    seconds = warm_compile(SIPTrajConfig.preset(args.preset), args.batch_size)
    print(f"compiled the rollout step of the {args.preset} preset (batch {args.batch_size}) in {seconds:.0f} s")
    return 0


def run_demo(args) -> int:
    """The README's main job (:func:`siptraj.demo.run_demo`)."""
    from siptraj.demo import run_demo as demo

    m = demo(args.out, n_train=args.train, epochs=args.epochs, max_minutes=args.max_minutes, seed=args.seed)
    print(json.dumps(m, indent=1))
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


#: subcommand -> the function that runs it.
COMMANDS = {
    "generate": run_generate,
    "import": run_import,
    "train": run_train,
    "eval": run_eval_predict,
    "predict": run_eval_predict,
    "av1-report": run_av1_report,
    "warm-compile": run_warm_compile,
    "demo": run_demo,
}


def main(argv: list[str] | None = None) -> int:
    """``siptraj generate | import | train | eval | predict | demo | av1-report | warm-compile``;
    returns the exit code."""
    args = build_parser().parse_args(argv)
    from siptraj.config import ConfigError
    from siptraj.data.dataset import DatasetError
    from siptraj.model.folder import CheckpointError

    try:
        return COMMANDS[args.cmd](args)
    except (DatasetError, ConfigError, CheckpointError, ValueError) as exc:
        print(f"siptraj {args.cmd}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
