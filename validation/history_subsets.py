"""The "after the smoothed history" infeasible rate split by whether the target's last three
history steps are observed.

The audit's second rate (``siptraj.evaluation.evaluate``) prefixes every mode with the target's last three
``agent_hist`` points whatever their mask; where a step is unobserved that point is not a smoothed
position, so the junction is infeasible for every model (constant velocity included). This splits
the rate into the samples whose three points are observed and the rest.

    python -m validation.history_subsets --data out/demo/data --models out/heads/b3/model out/heads/r3/model
"""

from __future__ import annotations

import argparse

import numpy as np

from siptraj.config import SIPTrajConfig
from siptraj.data.dataset import load_split
from siptraj.evaluation.evaluate import constant_velocity, predict
from siptraj.evaluation.metrics import feasibility_metrics
from siptraj.model.folder import load_inference


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="out/demo/data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--models", nargs="*", default=[])
    args = ap.parse_args(argv)
    cfg0 = SIPTrajConfig.preset("cpu")
    te = load_split(args.data, args.split, cfg0.data)
    hist = np.asarray(te.arrays["agent_hist"])[:, 0, -3:, :2]
    ok = np.asarray(te.arrays["agent_mask"])[:, 0, -3:].all(-1)
    classes = [i["agent_class"] for i in te.info]
    preds = {
        "constant velocity": constant_velocity(te, cfg0.decoder.n_modes, cfg0.data.dt_s, cfg0.data.future_steps)[0]
    }
    for path in args.models:
        preds[path] = predict(load_inference(path), te)[0]
    print(f"{ok.sum()} of {len(ok)} samples with the last three history steps observed")
    print("| model | after the smoothed history, all | observed three steps | a step unobserved |")
    print("|---|---|---|---|")
    for name, p in preds.items():
        rates = []
        for rows in (np.arange(len(ok)), np.flatnonzero(ok), np.flatnonzero(~ok)):
            r = feasibility_metrics(p[rows], [classes[i] for i in rows], cfg0.data.dt_s, history=hist[rows])
            rates.append(f"{100 * r['infeasible_rate']:.1f} %")
        print(f"| {name} | " + " | ".join(rates) + " |")


if __name__ == "__main__":
    main()
