"""The real AV2 lidar scene end to end: sweep -> BEV -> SIPTraj -> audit -> plot; and tracks-only
samples from every AV2 sensor log and KITTI sequence in ../shared/data.

    python -m validation.real_scene --model out/demo/run/model --out out/real

``--model`` is a folder written by training (``model.safetensors`` + ``config.json``, cpu preset);
without it a randomly initialised cpu-preset model is used (the pipeline still runs end to end,
the predictions then mean nothing). Real data is far too small to claim accuracy: this script
shows that the real inputs flow through every stage and prints what each stage produced.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from kinprior.feasibility.audit import audit
from kinprior.io.av2 import read_av2_sensor_log
from kinprior.io.kitti import oxts_poses, read_kitti_tracking
from siptraj.config import SIPTrajConfig
from siptraj.data.batch import collate
from siptraj.data.real import ego_pose_se2, lidar_bev, read_av2_sweep, samples_at
from siptraj.data.sample import se2
from siptraj.evaluation.metrics import prediction_metrics, summarise
from siptraj.model.network import SIPTraj

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def _model(path: str | None) -> SIPTraj:
    if path:
        from siptraj.model.folder import load_inference

        return load_inference(path)
    torch.manual_seed(0)
    return SIPTraj(SIPTrajConfig.preset("cpu")).eval()


def _run(model, samples, classes, label, out_dir: Path | None = None):
    cfg = model.config
    batch = collate(samples)
    batch.validate(cfg.data)
    with torch.no_grad():
        out = model(batch)
    pred, prob = out.trajectories.numpy(), out.probabilities.numpy()
    fut, fmask = batch.fut.numpy(), batch.fut_mask.numpy()
    keep = fmask.any(-1)
    m = summarise(prediction_metrics(pred[keep], prob[keep], fut[keep], fmask[keep])) if keep.any() else {}
    hist = batch.agent_hist[:, 0, -3:, :2].numpy()
    infeasible = np.zeros(pred.shape[:2], bool)
    after = np.zeros(pred.shape[:2], bool)
    for i, c in enumerate(classes):
        infeasible[i] = ~audit(pred[i], cfg.data.dt_s, c).strictly_feasible
        after[i] = ~audit(pred[i], cfg.data.dt_s, c, history_m=hist[i]).strictly_feasible
    print(
        f"{label}: {len(samples)} targets, mADE10 {m.get('mADE10', float('nan')):.2f} m "
        f"(on {int(keep.sum())} with a future), infeasible modes {100 * infeasible.mean():.1f} % "
        f"({100 * after.mean():.1f} % after the observed history)"
    )
    if out_dir is not None:
        from siptraj.evaluation.plots import plot_scene

        out_dir.mkdir(parents=True, exist_ok=True)
        for i in range(min(3, len(samples))):
            plot_scene(
                out_dir / f"{label}_{i}.png",
                batch.bev[i].numpy(),
                batch.bev_from_target[i].numpy(),
                batch.agent_hist[i, :, :, :2].numpy(),
                batch.agent_mask[i].numpy(),
                fut[i][fmask[i]] if fmask[i].any() else np.zeros((1, 2)),
                pred[i],
                prob[i],
                infeasible[i],
                title=f"{label} target {i}",
            )
    return m, infeasible


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--out", default="out/real")
    args = ap.parse_args(argv)
    if not SHARED.exists():
        print(f"skipped: {SHARED} not found")
        return
    model = _model(args.model)
    cfg = model.config
    out = Path(args.out)
    print(f"model: {'trained ' + args.model if args.model else 'random init (no --model)'}; preset {cfg.name}")
    for log in sorted((SHARED / "av2" / "sensor").iterdir()):
        if not log.is_dir():
            continue
        tracks = read_av2_sensor_log(log)
        sweeps = sorted((log / "sensors" / "lidar").glob("*.feather"))
        if sweeps:
            t_now = int(sweeps[0].stem) * 1e-9
            pts = read_av2_sweep(sweeps[0])
            world_from_ego = ego_pose_se2(tracks, "ego", t_now)
            bev = lidar_bev(cfg.data, pts, tracks, t_now, world_from_ego)
            print(
                f"{log.name[:8]}: sweep {sweeps[0].name}: {len(pts)} points -> BEV {bev.shape}, "
                f"ground cells {100 * (bev[0] > 0).mean():.1f} %, paint cells {100 * (bev[2] > 0).mean():.1f} %, "
                f"occupied cells {100 * (bev[3] > 0).mean():.1f} %"
            )
            samples, ids = samples_at(tracks, t_now, cfg.data, bev, world_from_ego, ego_id="ego")
            if not samples:
                t0 = min(t.timestamps_s[0] for t in tracks)
                print(
                    f"{log.name[:8]}: no vehicle with {cfg.data.history_steps} history steps at the sweep "
                    f"({t_now - t0:.1f} s into the log)"
                )
                continue
            classes = [next(t.object_class for t in tracks if t.track_id == i) for i in ids]
            _run(model, samples, classes, f"av2_{log.name[:8]}_lidar", out)
    from kinprior.io.av2 import read_av2_scenario

    for scen in sorted((SHARED / "av2" / "motion_forecasting").glob("*/scenario_*.parquet")):
        tracks = read_av2_scenario(scen)
        t0 = min(t.timestamps_s[0] for t in tracks)
        t_now = t0 + 4.9  # AV2: 5 s observed, 6 s to predict
        ego = next((t.track_id for t in tracks if t.track_id == "AV"), tracks[0].track_id)
        pose = ego_pose_se2(tracks, ego, t_now)
        bev = lidar_bev(cfg.data, None, tracks, t_now, pose)
        samples, ids = samples_at(tracks, t_now, cfg.data, bev, pose, ego_id=ego, max_range_m=60.0)
        classes = [next(t.object_class for t in tracks if t.track_id == i) for i in ids]
        _run(model, samples, classes, f"av2_scenario_{scen.parent.name[:8]}", out)
    kitti = SHARED / "kitti_tracking"
    n_total, all_inf = 0, []
    for label in sorted((kitti / "label_02").glob("*.txt")):
        tracks = read_kitti_tracking(label)
        t0 = min(t.timestamps_s[0] for t in tracks)
        t_now = t0 + (cfg.data.history_steps - 1) * cfg.data.dt_s + 0.5
        T = oxts_poses(kitti / "oxts" / label.name)[int(round(t_now / 0.1))]  # the ego (imu) at t_now
        pose = se2(T[0, 3], T[1, 3], np.arctan2(T[1, 0], T[0, 0]))
        bev = lidar_bev(cfg.data, None, tracks, t_now, pose)
        try:
            samples, ids = samples_at(tracks, t_now, cfg.data, bev, pose, max_range_m=80.0)
        except ValueError as exc:
            print(f"kitti {label.stem}: {exc}")
            continue
        if not samples:
            print(f"kitti {label.stem}: no vehicle with enough history at {t_now - t0:.1f} s")
            continue
        classes = [next(t.object_class for t in tracks if t.track_id == i) for i in ids]
        _, inf = _run(model, samples, classes, f"kitti_{label.stem}")
        n_total += len(samples)
        all_inf.append(inf.reshape(-1))
    if all_inf:
        print(
            f"kitti: {n_total} targets over all sequences, "
            f"infeasible modes {100 * np.concatenate(all_inf).mean():.1f} %"
        )


if __name__ == "__main__":
    main()
