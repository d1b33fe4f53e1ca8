"""``siptraj predict --format av2``: the Argoverse 2 motion-forecasting challenge's submission parquet.

One row per (scenario, track, mode), the layout of the challenge's ``ChallengeSubmission`` and of
:func:`kinprior.io.predictions.read_av2_submission` (so ``kinprior audit`` reads it back):

* ``scenario_id`` (string), ``track_id`` (string, the target's own id: the focal track's);
* ``probability`` (float64): the :data:`AV2_SUBMISSION_MODES` most probable modes of each target,
  their probabilities renormalised to sum to 1 over them (as the challenge expects), modes in
  decreasing probability;
* ``predicted_trajectory_x``, ``predicted_trajectory_y`` (list of float64): the 60 future
  positions at 10 Hz (frames 50-109) in the city frame, from the target pose each sample records
  (``world_from_target`` in its info, as :mod:`siptraj.data.av2` writes it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from siptraj.data.dataset import DatasetError, Split
from siptraj.data.sample import rotate

__all__ = [
    "AV2_SUBMISSION_DT_S",
    "AV2_SUBMISSION_MODES",
    "AV2_SUBMISSION_STEPS",
    "check_submission_options",
    "most_probable_modes",
    "write_av2_submission",
]

#: the modes a target may have in a submission (the challenge's K)
AV2_SUBMISSION_MODES = 6
AV2_SUBMISSION_STEPS = 60
AV2_SUBMISSION_DT_S = 0.1


def check_submission_options(out: str | Path, history_out) -> None:
    """Raise ``ValueError`` naming the option where ``predict --format av2`` cannot take it (before
    the model runs): ``--out`` must be a ``.parquet``, ``--history-out`` is for the CSV."""
    if Path(out).suffix.lower() != ".parquet":
        raise ValueError(f"--out: --format av2 writes a parquet file (kinprior audit reads it by name), got {out}")
    if history_out is not None:
        raise ValueError(
            "--history-out: only with --format csv (the submission's track ids are AV2's own, not unique across "
            "scenarios); write the CSV with the history for kinprior audit --history"
        )


def most_probable_modes(pred: np.ndarray, prob: np.ndarray, k: int = AV2_SUBMISSION_MODES):
    """The ``k`` most probable modes of each sample, most probable first, probabilities
    renormalised over them (uniform where they sum to 0).

    Shapes: pred (S, K, T, 2), prob (S, K) -> (S, min(k, K), T, 2), (S, min(k, K)).
    """
    prob = np.asarray(prob, np.float64)
    order = np.argsort(-prob, axis=1, kind="stable")[:, :k]
    top_prob = np.take_along_axis(prob, order, axis=1)
    top = np.take_along_axis(np.asarray(pred), order[:, :, None, None], axis=1)
    total = top_prob.sum(1, keepdims=True)
    top_prob = np.where(total > 0, top_prob / np.where(total > 0, total, 1.0), 1.0 / top_prob.shape[1])
    return top, top_prob


def target_poses(split: Split) -> tuple[list[str], list[str], np.ndarray]:
    """(scenario ids, track ids, (S, 3) poses x m, y m, heading rad) of the split's targets;
    :class:`DatasetError` naming ``info.json`` and the field where a sample lacks one."""
    sids, tids, poses = [], [], []
    for i, info in enumerate(split.info):
        for name in ("scenario_id", "track_id", "world_from_target"):
            if info.get(name) in (None, ""):
                raise DatasetError(
                    f"{Path(split.path) / 'info.json'}: sample {i} has no {name}; --format av2 needs the scenario "
                    "and track ids and the target's pose in the city frame (a split of siptraj import av2)"
                )
        sids.append(str(info["scenario_id"]))
        tids.append(str(info["track_id"]))
        poses.append([float(v) for v in info["world_from_target"]])
    seen: dict[tuple[str, str], int] = {}
    for i, key in enumerate(zip(sids, tids)):
        if key in seen:
            raise DatasetError(
                f"{Path(split.path) / 'info.json'}: samples {seen[key]} and {i} are both scenario {key[0]!r} track "
                f"{key[1]!r}; a submission has one prediction per track"
            )
        seen[key] = i
    return sids, tids, np.array(poses, np.float64).reshape(-1, 3)


def write_av2_submission(path: str | Path, pred: np.ndarray, prob: np.ndarray, split: Split, dt_s: float) -> dict:
    """Write the submission parquet (module docstring) of the predictions of ``split``.

    Shapes: pred (S, K, T, 2) target frame, prob (S, K); T must be 60 and ``dt_s`` 0.1 (the
    challenge's horizon), else ``ValueError``. Returns {"tracks": S, "modes": the modes per track}.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    S, K, T, _ = pred.shape
    if T != AV2_SUBMISSION_STEPS or abs(dt_s - AV2_SUBMISSION_DT_S) > 1e-9:
        raise ValueError(
            f"--format av2: the submission holds {AV2_SUBMISSION_STEPS} steps of {AV2_SUBMISSION_DT_S:g} s, the "
            f"model predicts {T} of {dt_s:g} s; train with the av2 preset's contract"
        )
    sids, tids, poses = target_poses(split)
    top, top_prob = most_probable_modes(pred, prob)
    k = top.shape[1]
    # city = R(heading) target + p (siptraj.data.sample's frame convention)
    city = rotate(top.astype(np.float64), poses[:, 2, None, None]) + poses[:, None, None, :2]
    flat = city.reshape(S * k, T, 2)
    table = pa.table(
        {
            "scenario_id": pa.array(np.repeat(sids, k).tolist(), pa.string()),
            "track_id": pa.array(np.repeat(tids, k).tolist(), pa.string()),
            "probability": pa.array(top_prob.reshape(-1), pa.float64()),
            "predicted_trajectory_x": pa.array(list(flat[..., 0]), pa.list_(pa.float64())),
            "predicted_trajectory_y": pa.array(list(flat[..., 1]), pa.list_(pa.float64())),
        }
    )
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)
    return {"tracks": S, "modes": k}
