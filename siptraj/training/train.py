"""Training: AdamW, linear warm-up then cosine, gradient clipping, seeded and deterministic on CPU,
atomic per-epoch checkpoints with exact resume, CSV logs (TensorBoard optional), a progress bar,
and ``torchrun`` DDP (gloo on CPU, nccl on GPU).

Exact resume: the sample order of epoch e is a permutation drawn from ``[seed, e]`` and the
checkpoint holds the model, optimiser, scheduler and torch RNG state, so training 2 epochs
equals training 1, stopping, and resuming for 1, to the last bit on CPU.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from siptraj.config import SIPTrajConfig
from siptraj.data.augment import mirror_batch
from siptraj.data.dataset import Split
from siptraj.model.anchors import fit_class_anchors
from siptraj.model.network import SIPTraj
from siptraj.training.losses import last_valid, siptraj_loss

__all__ = [
    "CheckpointError",
    "TrainConfig",
    "init_from_model",
    "load_checkpoint",
    "lr_time_factor",
    "retain_freed_memory",
    "warm_compile",
    "load_inference",
    "save_inference",
    "train",
]


class CheckpointError(ValueError):
    """A checkpoint is unreadable, incomplete or from another preset; the message names the file."""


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
    from siptraj.data.batch import example_batch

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


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, config: SIPTrajConfig | None = None) -> dict:
    """Read a training checkpoint; check it is complete and (if given) made for ``config``."""
    path = Path(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(ck, dict) or ck.get("complete") is not True or "model" not in ck:
        raise CheckpointError(f"{path}: incomplete checkpoint")
    if config is not None and ck["config"] != config.to_dict():
        diff = sorted(k for k in ck["config"] if ck["config"][k] != config.to_dict().get(k))
        raise CheckpointError(
            f"{path}: made for another config (preset {ck['config'].get('name')!r}; fields differ: {diff})"
        )
    return ck


def save_inference(model: SIPTraj, out_dir: str | Path) -> tuple[Path, Path]:
    """Inference weights as ``model.safetensors`` + ``config.json`` (anchors included as a tensor)."""
    from safetensors.torch import save_file

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    w, c = out / "model.safetensors", out / "config.json"
    save_file(state, str(w.with_suffix(".tmp")))
    os.replace(w.with_suffix(".tmp"), w)
    c.write_text(json.dumps(model.config.to_dict(), indent=1))
    return w, c


def load_inference(model_dir: str | Path) -> SIPTraj:
    """Build the model from ``config.json`` and load ``model.safetensors``."""
    from safetensors.torch import load_file

    d = Path(model_dir)
    for name in ("config.json", "model.safetensors"):
        if not (d / name).exists():
            raise CheckpointError(f"{d / name}: missing (a model folder holds config.json and model.safetensors)")
    cfg = SIPTrajConfig.from_dict(json.loads((d / "config.json").read_text()), base=SIPTrajConfig())
    model = SIPTraj(cfg)
    try:
        state = load_file(str(d / "model.safetensors"))
        model.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001
        raise CheckpointError(f"{d / 'model.safetensors'}: does not match config.json ({exc})") from exc
    return model.eval()


def fit_model_anchors(model: SIPTraj, split: Split, mirrored: bool = False) -> None:
    """Goal anchors per class from the split's ground-truth endpoints (with ``mirrored``, the
    endpoints and their mirror images ``(x, -y)``, the distribution the mirror augmentation trains on)."""
    fut = torch.from_numpy(np.array(split.arrays["fut"]))
    mask = torch.from_numpy(np.array(split.arrays["fut_mask"]))
    ends = last_valid(fut, mask).numpy()
    classes = [i["agent_class"] for i in split.info]
    if mirrored:
        ends, classes = np.concatenate([ends, ends * np.array([1.0, -1.0], ends.dtype)]), classes + classes
    model.set_anchors(torch.from_numpy(fit_class_anchors(ends, classes, model.config.n_anchors, seed=0)).float())


def init_from_model(model: SIPTraj, model_dir: str | Path) -> tuple[int, int]:
    """Copy every tensor of ``model_dir/model.safetensors`` whose name and shape match ``model``'s
    (e.g. the synthetic benchmark's weights into the av1 preset); returns (copied, total)."""
    from safetensors.torch import load_file

    path = Path(model_dir) / "model.safetensors"
    if not path.exists():
        raise CheckpointError(f"{path}: missing (--init expects a model folder written by siptraj train)")
    src = load_file(str(path))
    own = model.state_dict()
    take = {k: v for k, v in src.items() if k in own and own[k].shape == v.shape and k.rsplit(".", 1)[-1] != "anchors"}
    own.update(take)
    model.load_state_dict(own)
    return len(take), len(own)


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


def validate(model: SIPTraj, val_split: Split) -> dict[str, float]:
    """The prediction metrics (``siptraj.evaluation.metrics``) of ``model`` on a split, averaged."""
    from siptraj.evaluation.evaluate import predict
    from siptraj.evaluation.metrics import prediction_metrics, summarise

    pred, prob = predict(model, val_split, batch_size=64, feasible=False)  # no projection (cheap)
    fut, fut_mask = np.asarray(val_split.arrays["fut"]), np.asarray(val_split.arrays["fut_mask"])
    return summarise(prediction_metrics(pred, prob, fut, fut_mask))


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
) -> SIPTraj:
    """Train, writing ``out_dir/checkpoint.pt`` each epoch, ``log.csv`` and finally ``model/``.

    The loop: resume from the checkpoint if any; per epoch a seeded permutation of the split, a
    :func:`train_step` per batch (the learning rate by step, or by elapsed time with
    ``timed_schedule``), then :func:`validate`, :func:`log_epoch` and an atomic checkpoint.

    ``stop_after_epochs`` ends the run early (as a kill would) after that many epochs in this
    call, leaving a resumable checkpoint.
    """
    from kinprior.dynamics.rollout import compiled_rollout

    with compiled_rollout(tc.compile_rollout):
        rank, world = _dist()
        torch.set_num_threads(max(1, tc.threads // world))  # the processes share the cores
        if tc.retain_memory:
            retain_freed_memory()
        torch.use_deterministic_algorithms(True)
        # ... without its NaN fill of every new tensor (a guard against reading uninitialised memory,
        # which no op here does): the same results, 4-5 % of a step (validation/step_time.py)
        torch.utils.deterministic.fill_uninitialized_memory = False
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(tc.seed)
        model = SIPTraj(config)
        if init_from is not None:
            copied, total = init_from_model(model, init_from)
            if rank == 0 and progress:
                print(f"initialised {copied} of {total} tensors from {init_from}")
        fit_model_anchors(model, train_split, mirrored=tc.mirror_prob > 0)
        mirror_names = train_split.bev_channel_names if config.use_bev else None
        if tc.mirror_prob > 0 and config.use_bev and mirror_names is None:
            raise ValueError(
                f"mirror_prob: {train_split.path} has no bev_channel_names in its manifest, so its direction-coded "
                "BEV channels cannot be mirrored; re-import the data or train with use_bev=false"
            )
        decay = [p for n, p in model.named_parameters() if p.dim() > 1]
        no_decay = [p for n, p in model.named_parameters() if p.dim() <= 1]
        opt = torch.optim.AdamW(
            [{"params": decay, "weight_decay": tc.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
            lr=tc.lr,
            fused=True,  # the same update in one kernel over all tensors (validation.av1_step_time --compare packing)
        )
        pool = epoch_rows(train_split, tc.repeat)
        n = len(pool)
        per_rank = tc.batch_size // world if world > 1 else tc.batch_size
        steps_per_epoch = max(1, n // tc.batch_size)
        # timed_schedule (a time budget): the learning rate follows the elapsed share u = t / max_minutes of
        # the budget instead of the step, lr = lr0 u / 0.05 while u < 0.05, then
        # lr0 (r + (1 - r) (1 + cos(pi (u - 0.05) / 0.95)) / 2); training stops at u = 1 (or after
        # ``epochs``). Whatever the machine's speed, the schedule completes; the number of steps (and so
        # the result) depends on the machine. Elapsed time is kept in the checkpoint for resuming.
        timed = bool(tc.timed_schedule and tc.max_minutes)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _lr_factor(s, steps_per_epoch, tc))
        start_epoch = 0
        elapsed_before_s = 0.0
        ck_path = out / "checkpoint.pt"
        if resume and ck_path.exists():
            ck = load_checkpoint(ck_path, config)
            # a setting the checkpoint predates (e.g. mirror_prob) counts as its default
            saved = asdict(TrainConfig()) | ck["train_config"]
            if saved != asdict(tc) | {"max_minutes": saved["max_minutes"]}:
                raise CheckpointError(f"{ck_path}: made with other training settings {ck['train_config']}")
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            sched.load_state_dict(ck["scheduler"])
            torch.set_rng_state(ck["torch_rng"])
            start_epoch = ck["epoch"] + 1
            elapsed_before_s = float(ck.get("elapsed_s", 0.0))
        net = model
        if world > 1:
            net = torch.nn.parallel.DistributedDataParallel(model)
        writer = None
        if tc.tensorboard and rank == 0:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(out / "tensorboard"))
        log_path = out / "log.csv"
        t_start = time.time() - (elapsed_before_s if start_epoch else 0.0)
        done_here = 0
        epoch = start_epoch
        global_step = start_epoch * steps_per_epoch
        while global_step < tc.epochs * steps_per_epoch:
            net.train()
            order = pool[np.random.default_rng([tc.seed, epoch]).permutation(n)]
            sums: dict[str, float] = {}
            bar = range(steps_per_epoch)
            if progress and rank == 0:
                from tqdm import tqdm

                bar = tqdm(bar, desc=f"epoch {epoch + 1}", leave=False, dynamic_ncols=True)
            out_of_time = False
            for step in bar:
                if timed and (time.time() - t_start) / 60 > tc.max_minutes:
                    out_of_time = True
                    break
                if timed:
                    for g in opt.param_groups:
                        g["lr"] = tc.lr * lr_time_factor(
                            (time.time() - t_start) / (60 * tc.max_minutes), tc.min_lr_ratio
                        )
                rows = order[step * tc.batch_size : (step + 1) * tc.batch_size]
                rows = rows[rank * per_rank : (rank + 1) * per_rank] if world > 1 else rows
                batch = train_split.batch(np.sort(rows))
                if tc.mirror_prob > 0:
                    flip = np.random.default_rng([tc.seed, epoch, step, 1]).random(len(rows)) < tc.mirror_prob
                    batch = mirror_batch(batch, torch.from_numpy(flip), mirror_names)
                terms = train_step(net, model, opt, batch, config, tc.grad_clip)
                if not timed:
                    sched.step()
                global_step += 1
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v
            if out_of_time and not sums:
                break
            row = {
                "epoch": epoch + 1,
                "lr": opt.param_groups[0]["lr"],
                "seconds": round(time.time() - t_start, 1),
                "steps": global_step,
                **{f"train_{k}": v / max(1, step + (not out_of_time)) for k, v in sums.items()},
            }
            if val_split is not None and rank == 0:
                row.update({f"val_{k}": v for k, v in validate(model, val_split).items()})
            if rank == 0:
                log_epoch(log_path, row, first=epoch == 0, writer=writer)
                _atomic_save(
                    {
                        "complete": True,
                        "epoch": epoch,
                        "model": model.state_dict(),
                        "optimizer": opt.state_dict(),
                        "scheduler": sched.state_dict(),
                        "torch_rng": torch.get_rng_state(),
                        "config": config.to_dict(),
                        "train_config": asdict(tc),
                        "elapsed_s": time.time() - t_start,
                    },
                    ck_path,
                )
            done_here += 1
            epoch += 1
            if stop_after_epochs is not None and done_here >= stop_after_epochs:
                return model
            if out_of_time or (tc.max_minutes and (time.time() - t_start) / 60 > tc.max_minutes):
                break
        if rank == 0:
            save_inference(model, out / "model")
        if world > 1:
            import torch.distributed as dist

            dist.barrier()
            dist.destroy_process_group()
        return model
