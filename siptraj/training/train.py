"""Training: AdamW, linear warm-up then cosine, gradient clipping, seeded and deterministic on CPU,
atomic per-epoch checkpoints with exact resume, CSV logs (TensorBoard optional), a progress bar,
and ``torchrun`` DDP (gloo on CPU, nccl on GPU).

Exact resume: the sample order of epoch e is a permutation drawn from ``[seed, e]`` and the
checkpoint holds the model, optimiser, scheduler and torch RNG state, so training 2 epochs
equals training 1, stopping, and resuming for 1, to the last bit on CPU.
"""

from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from siptraj.config import SIPTrajConfig
from siptraj.data.augment import mirror_batch
from siptraj.data.dataset import Split
from siptraj.model.anchors import fit_class_anchors
from siptraj.model.folder import CheckpointError, save_inference
from siptraj.model.network import SIPTraj
from siptraj.training.checkpoints import atomic_save, init_from_model, load_checkpoint
from siptraj.training.losses import last_valid, siptraj_loss

__all__ = [
    "RunState",
    "TrainConfig",
    "Validator",
    "epoch_rows",
    "fit_model_anchors",
    "lr_time_factor",
    "parse_repeat",
    "retain_freed_memory",
    "train",
    "train_step",
    "warm_compile",
]


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings of :func:`train` (epochs, batch, AdamW, schedule, checkpoints, time budget)."""

    epochs: int = 12
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-2
    warmup_epochs: float = 1.0
    min_lr_ratio: float = 0.02
    grad_clip: float = 1.0
    seed: int = 0
    threads: int = 2
    max_minutes: float = 0.0  # 0: no limit; else stop after the epoch that crosses it (timed_schedule: at the step)
    tensorboard: bool = False
    timed_schedule: bool = (
        False  # with max_minutes: the schedule runs on elapsed time, ending at max_minutes (see train())
    )
    mirror_prob: float = 0.0  # share of training samples mirrored per step (siptraj.data.augment.mirror_batch)
    # "FIELD=VALUE:N": the training samples whose per-sample info has FIELD == VALUE appear N times
    # per epoch (e.g. "object_type=AGENT:2" on Argoverse 1); "" = every sample once
    repeat: str = ""
    # keep freed memory in the process instead of returning it to the OS after each step
    # (glibc's mallopt; see retain_freed_memory): large activations are not page-faulted anew
    retain_memory: bool = True
    # compile the bounded rollout's step with torch.compile (kinprior.dynamics.rollout.compile_rollout):
    # under a minute of compilation on the first step, then faster steps with output_head="bounded_rollout"
    compile_rollout: bool = False

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "threads"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {getattr(self, name)!r}")
        for name in ("lr", "grad_clip"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.mirror_prob <= 1.0:
            raise ValueError(f"mirror_prob: expected a share in [0, 1], got {self.mirror_prob!r}")
        if self.repeat:
            parse_repeat(self.repeat)


def parse_repeat(spec: str) -> tuple[str, str, int]:
    """``"FIELD=VALUE:N"`` -> (FIELD, VALUE, N), N an integer >= 1."""
    field, eq, rest = spec.partition("=")
    value, colon, times = rest.rpartition(":")
    if not (eq and colon and field and value and times.isdigit() and int(times) >= 1):
        raise ValueError(
            f"repeat: expected FIELD=VALUE:N with N an integer >= 1 (e.g. object_type=AGENT:2), got {spec!r}"
        )
    return field, value, int(times)


def epoch_rows(split: Split, repeat: str) -> np.ndarray:
    """The sample indices one epoch draws from (in order; the epoch permutes them): every sample
    once, plus N - 1 more copies of those that ``repeat`` selects."""
    rows = np.arange(len(split))
    if not repeat:
        return rows
    field, value, times = parse_repeat(repeat)
    if not any(field in info for info in split.info):
        raise ValueError(f"repeat: no training sample of {split.path} has the info field {field!r}")
    hit = np.array([str(info.get(field)) == value for info in split.info], dtype=bool)
    if not hit.any():
        raise ValueError(f"repeat: no training sample of {split.path} has {field} == {value!r}")
    return np.concatenate([rows, np.repeat(np.flatnonzero(hit), times - 1)])


def retain_freed_memory() -> bool:
    """Ask glibc's allocator to keep freed memory for reuse: no ``mmap`` for large blocks
    (``M_MMAP_MAX = 0``) and no trimming of the heap below 1 GiB free (``M_TRIM_THRESHOLD``).

    By default every block of 32 MiB or more (the cpu preset's BEV activations: 32 x 64 x 64 x 64
    floats) is mapped on allocation and unmapped on release, so each training step page-faults
    its largest tensors in again; kept, they are reused (``validation/step_time.py`` measures
    the difference). Process-wide and permanent for the process; returns False (and changes
    nothing) where the C library is not glibc.
    """
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4
    return bool(mallopt(M_MMAP_MAX, 0)) and bool(mallopt(M_TRIM_THRESHOLD, 1 << 30))


def warm_compile(config: SIPTrajConfig, batch_size: int = 32) -> float:
    """Compile the bounded rollout's step for ``config`` at ``batch_size`` (one training step on
    an example batch, with :func:`kinprior.dynamics.rollout.compile_rollout`), so that inductor's
    on-disk cache (``TORCHINDUCTOR_CACHE_DIR``) holds the kernels a training run with
    ``compile_rollout`` needs; a later run finds them there instead of compiling (about a minute
    on 2 cores). Returns the seconds it took. ``scripts/setup.sh`` runs it for the demo."""
    from kinprior.dynamics import rollout
    from siptraj.data.example import example_batch

    t0 = time.time()
    torch.use_deterministic_algorithms(True)  # as train()
    torch.utils.deterministic.fill_uninitialized_memory = False
    with rollout.compiled_rollout(True):
        torch.manual_seed(0)
        model = SIPTraj(config)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)
        train_step(model, model, opt, example_batch(config, batch_size, seed=0), config, 1.0)
    return time.time() - t0


def _lr_factor(step: int, steps_per_epoch: int, tc: TrainConfig) -> float:
    warm = max(1, int(tc.warmup_epochs * steps_per_epoch))
    total = max(warm + 1, tc.epochs * steps_per_epoch)
    if step < warm:
        return (step + 1) / warm
    t = (step - warm) / (total - warm)
    return tc.min_lr_ratio + (1 - tc.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(t, 1.0)))


def lr_time_factor(u: float, min_lr_ratio: float, warm: float = 0.05) -> float:
    """Learning-rate factor at the elapsed share ``u`` of a time budget (see ``timed_schedule`` in train())."""
    if u < warm:
        return max(u, 1e-3) / warm
    t = min(1.0, (u - warm) / (1 - warm))
    return min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t))


def fit_model_anchors(model: SIPTraj, split: Split, mirrored: bool = False) -> None:
    """Goal anchors per class from the split's ground-truth endpoints (with ``mirrored``, the
    endpoints and their mirror images ``(x, -y)``, the distribution the mirror augmentation trains on)."""
    fut = torch.from_numpy(np.array(split.arrays["fut"]))
    mask = torch.from_numpy(np.array(split.arrays["fut_mask"]))
    ends = last_valid(fut, mask).numpy()
    classes = [i["agent_class"] for i in split.info]
    if mirrored:
        ends, classes = np.concatenate([ends, ends * np.array([1.0, -1.0], ends.dtype)]), classes + classes
    n_anchors = model.config.decoder.n_anchors
    model.set_anchors(torch.from_numpy(fit_class_anchors(ends, classes, n_anchors, seed=0)).float())


def _dist():
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def train_step(
    net, model: SIPTraj, opt: torch.optim.Optimizer, batch, config: SIPTrajConfig, grad_clip: float
) -> dict[str, float]:
    """One optimiser step on ``batch``: forward through ``net`` (the model, or its DDP wrapper),
    :func:`siptraj.training.losses.siptraj_loss`, backward, gradient clipping at ``grad_clip`` (norm over
    ``model``'s parameters), AdamW step. Returns the loss terms as floats."""
    loss = siptraj_loss(net(batch), batch, config)
    opt.zero_grad(set_to_none=True)
    loss.total.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    opt.step()
    return loss.as_floats()


def log_epoch(log_path: Path, row: dict, first: bool, writer=None) -> None:
    """Append one epoch's row to ``log.csv`` (a new file with a header when ``first``), and to
    TensorBoard when a writer is given."""
    new = first or not log_path.exists()
    with open(log_path, "w" if first else "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)
    if writer is not None:
        for k, v in row.items():
            writer.add_scalar(k, v, row["epoch"])


#: ``validate(model, split) -> {metric: value}``: the scores of an epoch's model on the validation
#: split, logged as ``val_<metric>`` (e.g. :func:`siptraj.evaluation.evaluate.validation_metrics`).
Validator = Callable[[SIPTraj, Split], dict[str, float]]


@dataclass
class RunState:
    """The mutable state of one :func:`train` call: the model (and ``net``, its DDP wrapper or
    itself), optimiser and schedule, the epoch and step reached, the wall clock's start (shifted by
    the elapsed time of a resumed run) and the process's rank among ``world``."""

    model: SIPTraj
    net: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LambdaLR
    steps_per_epoch: int
    rank: int
    world: int
    epoch: int = 0
    global_step: int = 0
    t_start: float = 0.0

    def minutes(self) -> float:
        """Minutes since the start of training (resumed runs included)."""
        return (time.time() - self.t_start) / 60


def prepare_process(tc: TrainConfig) -> tuple[int, int]:
    """Join the DDP group (under ``torchrun``), share the cores among its processes, keep freed
    memory (``retain_memory``) and make torch deterministic; returns (rank, world size)."""
    rank, world = _dist()
    torch.set_num_threads(max(1, tc.threads // world))  # the processes share the cores
    if tc.retain_memory:
        retain_freed_memory()
    torch.use_deterministic_algorithms(True)
    # ... without its NaN fill of every new tensor (a guard against reading uninitialised memory,
    # which no op here does): the same results, 4-5 % of a step (validation/step_time.py)
    torch.utils.deterministic.fill_uninitialized_memory = False
    return rank, world


def build_model(
    config: SIPTrajConfig, tc: TrainConfig, train_split: Split, init_from: str | Path | None, announce: bool
) -> SIPTraj:
    """The network, seeded by ``tc.seed``, its tensors copied from ``init_from`` (if given; the
    count printed with ``announce``) and its goal anchors fitted on ``train_split``."""
    torch.manual_seed(tc.seed)
    model = SIPTraj(config)
    if init_from is not None:
        copied, total = init_from_model(model, init_from)
        if announce:
            print(f"initialised {copied} of {total} tensors from {init_from}")
    fit_model_anchors(model, train_split, mirrored=tc.mirror_prob > 0)
    return model


def mirror_channel_names(config: SIPTrajConfig, tc: TrainConfig, train_split: Split):
    """The BEV channel names the mirror augmentation reads (None without the BEV); raises where
    the split's manifest lacks them and mirroring is asked for."""
    use_bev = config.ablations.use_bev
    mirror_names = train_split.bev_channel_names if use_bev else None
    if tc.mirror_prob > 0 and use_bev and mirror_names is None:
        raise ValueError(
            f"mirror_prob: {train_split.path} has no bev_channel_names in its manifest, so its direction-coded "
            "BEV channels cannot be mirrored; re-import the data or train with use_bev=false"
        )
    return mirror_names


def make_optimiser(model: SIPTraj, tc: TrainConfig) -> torch.optim.AdamW:
    """AdamW with weight decay on the matrices (``dim > 1``) and none on vectors and scalars."""
    decay = [p for n, p in model.named_parameters() if p.dim() > 1]
    no_decay = [p for n, p in model.named_parameters() if p.dim() <= 1]
    return torch.optim.AdamW(
        [{"params": decay, "weight_decay": tc.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=tc.lr,
        fused=True,  # the same update in one kernel over all tensors (validation.av1_step_time --compare packing)
    )


def resume_from(ck_path: Path, config: SIPTrajConfig, tc: TrainConfig, run: RunState) -> float:
    """Load the checkpoint into ``run`` (model, optimiser, schedule, torch RNG, next epoch) after
    checking it was made with ``config`` and ``tc``; returns the elapsed seconds it records."""
    ck = load_checkpoint(ck_path, config)
    # a setting the checkpoint predates (e.g. mirror_prob) counts as its default
    saved = asdict(TrainConfig()) | ck["train_config"]
    if saved != asdict(tc) | {"max_minutes": saved["max_minutes"]}:
        raise CheckpointError(f"{ck_path}: made with other training settings {ck['train_config']}")
    run.model.load_state_dict(ck["model"])
    run.opt.load_state_dict(ck["optimizer"])
    run.sched.load_state_dict(ck["scheduler"])
    torch.set_rng_state(ck["torch_rng"])
    run.epoch = ck["epoch"] + 1
    return float(ck.get("elapsed_s", 0.0))


def run_epoch(
    run: RunState,
    tc: TrainConfig,
    config: SIPTrajConfig,
    train_split: Split,
    pool: np.ndarray,
    mirror_names,
    timed: bool,
    progress: bool,
) -> tuple[dict[str, float], int, bool]:
    """One epoch's :func:`train_step` calls on a seeded permutation of ``pool`` (the learning rate
    by step, or by elapsed time with ``timed``); returns the summed loss terms, the index of the
    last step and whether the time budget ended the epoch."""
    run.net.train()
    n = len(pool)
    per_rank = tc.batch_size // run.world if run.world > 1 else tc.batch_size
    order = pool[np.random.default_rng([tc.seed, run.epoch]).permutation(n)]
    sums: dict[str, float] = {}
    bar = range(run.steps_per_epoch)
    if progress and run.rank == 0:
        from tqdm import tqdm

        bar = tqdm(bar, desc=f"epoch {run.epoch + 1}", leave=False, dynamic_ncols=True)
    out_of_time = False
    for step in bar:
        if timed and run.minutes() > tc.max_minutes:
            out_of_time = True
            break
        if timed:
            for g in run.opt.param_groups:
                g["lr"] = tc.lr * lr_time_factor((time.time() - run.t_start) / (60 * tc.max_minutes), tc.min_lr_ratio)
        rows = order[step * tc.batch_size : (step + 1) * tc.batch_size]
        rows = rows[run.rank * per_rank : (run.rank + 1) * per_rank] if run.world > 1 else rows
        batch = train_split.batch(np.sort(rows))
        if tc.mirror_prob > 0:
            flip = np.random.default_rng([tc.seed, run.epoch, step, 1]).random(len(rows)) < tc.mirror_prob
            batch = mirror_batch(batch, torch.from_numpy(flip), mirror_names)
        terms = train_step(run.net, run.model, run.opt, batch, config, tc.grad_clip)
        if not timed:
            run.sched.step()
        run.global_step += 1
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v
    return sums, step, out_of_time


def epoch_row(run: RunState, sums: dict[str, float], n_steps: int) -> dict:
    """An epoch's row of ``log.csv``: epoch, learning rate, seconds, steps so far and the mean of
    every loss term over the ``n_steps`` steps of the epoch."""
    return {
        "epoch": run.epoch + 1,
        "lr": run.opt.param_groups[0]["lr"],
        "seconds": round(time.time() - run.t_start, 1),
        "steps": run.global_step,
        **{f"train_{k}": v / max(1, n_steps) for k, v in sums.items()},
    }


def checkpoint_state(run: RunState, config: SIPTrajConfig, tc: TrainConfig) -> dict:
    """What an epoch's checkpoint holds: everything an exact resume needs."""
    return {
        "complete": True,
        "epoch": run.epoch,
        "model": run.model.state_dict(),
        "optimizer": run.opt.state_dict(),
        "scheduler": run.sched.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "config": config.to_dict(),
        "train_config": asdict(tc),
        "elapsed_s": time.time() - run.t_start,
    }


def finish_run(run: RunState, out: Path) -> None:
    """Write the inference folder ``out/model`` (rank 0) and leave the DDP group."""
    if run.rank == 0:
        save_inference(run.model, out / "model")
    if run.world > 1:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()


def train(
    config: SIPTrajConfig,
    tc: TrainConfig,
    train_split: Split,
    out_dir: str | Path,
    val_split: Split | None = None,
    resume: bool = True,
    progress: bool = True,
    stop_after_epochs: int | None = None,
    init_from: str | Path | None = None,
    validate: Validator | None = None,
) -> SIPTraj:
    """Train, writing ``out_dir/checkpoint.pt`` each epoch, ``log.csv`` and finally ``model/``.

    The loop: :func:`prepare_process`, :func:`build_model`, :func:`make_optimiser`, resume from
    the checkpoint if any (:func:`resume_from`); per epoch :func:`run_epoch`, then ``validate``
    on ``val_split`` (both or neither), :func:`log_epoch` and an atomic checkpoint; at the end
    :func:`finish_run`.

    ``timed_schedule`` (a time budget): the learning rate follows the elapsed share u = t /
    max_minutes of the budget instead of the step, lr = lr0 u / 0.05 while u < 0.05, then
    lr0 (r + (1 - r) (1 + cos(pi (u - 0.05) / 0.95)) / 2); training stops at u = 1 (or after
    ``epochs``). Whatever the machine's speed, the schedule completes; the number of steps (and so
    the result) depends on the machine. Elapsed time is kept in the checkpoint for resuming.

    ``stop_after_epochs`` ends the run early (as a kill would) after that many epochs in this
    call, leaving a resumable checkpoint.
    """
    from kinprior.dynamics.rollout import compiled_rollout

    if (val_split is None) != (validate is None):
        raise ValueError(
            "validate: give val_split and validate together (validate(model, split) -> metrics, e.g. "
            "siptraj.evaluation.evaluate.validation_metrics)"
        )
    with compiled_rollout(tc.compile_rollout):
        rank, world = prepare_process(tc)
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        model = build_model(config, tc, train_split, init_from, announce=rank == 0 and progress)
        mirror_names = mirror_channel_names(config, tc, train_split)
        opt = make_optimiser(model, tc)
        pool = epoch_rows(train_split, tc.repeat)
        steps_per_epoch = max(1, len(pool) // tc.batch_size)
        timed = bool(tc.timed_schedule and tc.max_minutes)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _lr_factor(s, steps_per_epoch, tc))
        run = RunState(model, model, opt, sched, steps_per_epoch, rank, world)
        elapsed_before_s = 0.0
        ck_path = out / "checkpoint.pt"
        if resume and ck_path.exists():
            elapsed_before_s = resume_from(ck_path, config, tc, run)
        if world > 1:
            run.net = torch.nn.parallel.DistributedDataParallel(model)
        writer = None
        if tc.tensorboard and rank == 0:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(out / "tensorboard"))
        run.t_start = time.time() - (elapsed_before_s if run.epoch else 0.0)
        run.global_step = run.epoch * steps_per_epoch
        done_here = 0
        while run.global_step < tc.epochs * steps_per_epoch:
            sums, step, out_of_time = run_epoch(run, tc, config, train_split, pool, mirror_names, timed, progress)
            if out_of_time and not sums:
                break
            if rank == 0:
                row = epoch_row(run, sums, step + (not out_of_time))
                if val_split is not None:
                    row.update({f"val_{k}": v for k, v in validate(model, val_split).items()})
                log_epoch(out / "log.csv", row, first=run.epoch == 0, writer=writer)
                atomic_save(checkpoint_state(run, config, tc), ck_path)
            done_here += 1
            run.epoch += 1
            if stop_after_epochs is not None and done_here >= stop_after_epochs:
                return model
            if out_of_time or (tc.max_minutes and run.minutes() > tc.max_minutes):
                break
        finish_run(run, out)
        return model
