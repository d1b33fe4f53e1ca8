"""``docs/results.md``'s tables, rendered from the campaign ledgers alone (no number typed by hand).

    python -m validation.results                      # print the tables
    python -m validation.results --write docs/results.md

Each ledger is a JSON-lines file written by ``validation/campaign.py`` (one line per finished
(variant, seed) run: its config overrides, steps, training seconds and every metric of ``siptraj
eval --format json``). Per variant the tables give the mean and the sample standard deviation over
seeds (``n`` seeds), the mean steps and training minutes, and the difference of the mean to the
full model (B3) with the standard error of that difference from the seeds' spread
(``sqrt(s_a^2 / n_a + s_b^2 / n_b)``; blank with fewer than 2 seeds on either side).

Below each table, the same difference paired by seed: for every variant and every seed that both
it and B3 have, the variant's main metric minus B3's, with both runs' steps, then the mean of those
paired differences and its standard error (``sd / sqrt(n)``). Runs with the same seed see their
batches in the same order and draw their weights from the same seed, so the pairing removes part
of what the seed alone does to a run. It does not remove the machine's load, which the steps
beside each difference show (a run that made fewer steps than its partner ran on a busier machine
or has a dearer step).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: The paper's variants and ours, in table order, with what each removes or adds.
VARIANTS = {
    "B3": "full model (= A3: A2S + S2A and relations + GSF; physics query; physics losses)",
    "A1": "A2S only (no S2A relations, no GSF)",
    "A2": "A2S + S2A and relations (no GSF)",
    "B1": "no physics query in the decoder",
    "B2": "no physics losses",
    "A1_B2": "A2S only and no physics losses (the two parts that did not pay on Argoverse 1, both off)",
    "bev": "the track-derived BEV on (use_bev), its convolution adapter over the map",
    "bev_linear": "the BEV on with the linear adapter: the raw channels sampled, no convolution over the map",
    "bounded": "R3: bounded-rollout head with the physics losses",
    "bounded_no_physics_losses": "R2: bounded-rollout head without the physics losses",
    "no_bev": "the BEV off (the cpu preset has it on)",
    "positions": "the positions head (R1) with the physics losses",
}

#: Argoverse's columns: (key, label, percent?)
AV1_COLUMNS = (
    ("minADE6", "minADE6 (m)", False),
    ("minFDE6", "minFDE6 (m)", False),
    ("MR6", "MR6", True),
    ("brier_minFDE6", "brier-minFDE6 (m)", False),
)

#: a difference needs this many seeds to be called a finding (:func:`paired_summary`)
FINDING_SEEDS = 3

#: (ledger, title, metric columns (key, label, percent?), the command that fills it)
TABLES = (
    (
        "docs/ledgers/av1_ablations_1core.jsonl",
        "Argoverse 1 (900 held-out validation scenarios of forecasting_3000, preset av1, 15 min per run on one core)",
        AV1_COLUMNS,
        ".venv/bin/python -m siptraj import av1 ../shared/data/argoverse1/forecasting_3000.parquet "
        "--out runs/select/data --splits train=0.7,val=0.3 --seed 0\n"
        "taskset -c 0 .venv/bin/python -m validation.campaign --data runs/select/data "
        "--out runs/ablations_av1_1core --ledger docs/ledgers/av1_ablations_1core.jsonl --minutes 15 "
        "--threads 1 --seeds 0 1 2 --variants B3 A1 A2 B1 B2 bev bev_linear bounded bounded_no_physics_losses",
    ),
    (
        "docs/ledgers/av1_today.jsonl",
        "Argoverse 1, the two parts that did not pay both off (A1_B2) against B3, on the code of "
        "2026-12-21 (commit f916ee7; same split, budget and core as above, its own ledger)",
        AV1_COLUMNS,
        "taskset -c 0 .venv/bin/python -m validation.campaign --data runs/select/data "
        "--out runs/ablations_av1_today --ledger docs/ledgers/av1_today.jsonl --minutes 15 "
        "--threads 1 --seeds 0 1 2 --variants B3 A1_B2",
    ),
    (
        "docs/ledgers/bench_ablations.jsonl",
        "Synthetic benchmark (1,500 held-out validation scenes, preset cpu, 6 min per run on one core; "
        "the paper's nuScenes-style metrics; the cpu preset's B3 is the bounded head with its BEV, so "
        "R3 = B3, R2 = B2, and the positions head is R1)",
        (
            ("mADE5", "mADE5 (m)", False),
            ("mADE10", "mADE10 (m)", False),
            ("mFDE1", "mFDE1 (m)", False),
            ("mFDE10", "mFDE10 (m)", False),
            ("MR", "MR", True),
        ),
        ".venv/bin/python -m siptraj generate --out runs/bench/data --preset cpu "
        "--train 6000 --val 1500 --test 0 --seed 0\n"
        "taskset -c 1 .venv/bin/python -m validation.campaign --data runs/bench/data --preset cpu "
        "--out runs/ablations_bench --ledger docs/ledgers/bench_ablations.jsonl --minutes 6 --threads 1 "
        "--seeds 0 1 2 --variants B3 A1 A2 B1 B2 no_bev positions",
    ),
    (
        "docs/ledgers/av1_ablations.jsonl",
        "Argoverse 1, the first single-seed runs (2 threads on 2 cores, 12 min per run; superseded "
        "by the one-core campaign above, kept for the record)",
        AV1_COLUMNS,
        ".venv/bin/python -m validation.campaign --data runs/select/data --out runs/ablations_av1 "
        "--ledger docs/ledgers/av1_ablations.jsonl --minutes 12 --seeds 0 --variants B3 A1 A2 B1 B2 bev",
    ),
)

#: the feasibility columns every table carries (the paper has none); ``raw_after_state`` is
#: derived (:func:`metric`)
FEASIBILITY = (
    ("raw_after_state", "raw modes strictly infeasible after the state", True),
    ("infeasible_rate", "infeasible alone", True),
    ("infeasible_rate_after_state", "after the state", True),
    ("infeasible_rate_after_history", "after the history", True),
)


def discarded_path(ledger: str) -> str:
    """Where a ledger's discarded runs are kept, each with its ``discarded`` reason: the ledger's
    name with ``_discarded`` before ``.jsonl``."""
    return ledger.removesuffix(".jsonl") + "_discarded.jsonl"


def read_ledger(path: Path) -> list[dict]:
    """The ledger's lines (an absent ledger: none)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def by_variant(lines: list[dict]) -> dict[str, list[dict]]:
    """Ledger lines grouped by variant, in :data:`VARIANTS` order then any others; one line per
    seed (a seed run twice keeps its last line)."""
    out: dict[str, dict[int, dict]] = {}
    for line in lines:
        out.setdefault(line["variant"], {})[line["seed"]] = line
    order = [v for v in VARIANTS if v in out] + sorted(v for v in out if v not in VARIANTS)
    return {v: [out[v][s] for s in sorted(out[v])] for v in order}


def metric(run: dict, key: str) -> float | None:
    """One run's value of a table column (None where the run lacks it). ``raw_after_state``: the
    share of the network's modes strictly infeasible after the state *before* the feasible
    output repaired them, ``1 - feasible_input / modes`` of the ledger's ``feasible_output``
    counts (absent where the model has no feasible output)."""
    m = run["metrics"]["siptraj"]
    if key == "raw_after_state":
        fo = m.get("feasible_output") or {}
        return 1.0 - fo["feasible_input"] / fo["modes"] if fo.get("modes") else None
    return m.get(key)


def stats(values: list[float]) -> tuple[float, float, int]:
    """(mean, sample standard deviation (NaN below 2 values), n)."""
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else math.nan, int(a.size)


def cell(mean: float, sd: float, percent: bool, se: float = math.nan) -> str:
    """``mean ± sd [se]`` (percent values times 100): the spread over seeds, then the mean over
    runs of one run's per-scenario standard error where the evaluation reports it."""
    f, d = (100.0, 1) if percent else (1.0, 3)
    sd_text = "" if math.isnan(sd) else f" ± {f * sd:.{d}f}"
    se_text = "" if math.isnan(se) else f" [{f * se:.{d}f}]"
    return f"{f * mean:.{d}f}{sd_text}{se_text}"


def diff_cell(a: tuple[float, float, int], b: tuple[float, float, int], percent: bool) -> str:
    """``mean_a - mean_b (± SE)``, the SE from both spreads; the SE blank below 2 seeds a side."""
    f, d = (100.0, 1) if percent else (1.0, 3)
    delta = f * (a[0] - b[0])
    if a[2] < 2 or b[2] < 2:
        return f"{delta:+.{d}f}"
    se = f * math.sqrt(a[1] ** 2 / a[2] + b[1] ** 2 / b[2])
    return f"{delta:+.{d}f} ± {se:.{d}f}"


def render_table(lines: list[dict], columns) -> str:
    """One markdown table: a row per variant, mean ± sd over seeds of each column, the
    feasibility columns, seeds, steps, minutes, and each main metric's difference to B3."""
    groups = by_variant(lines)
    cols = tuple(columns) + FEASIBILITY
    head = ["variant", "seeds"] + [c[1] for c in cols] + ["steps", "train min"]
    head += [f"Δ{columns[0][1].split(' ')[0]} vs B3"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ref = groups.get("B3")
    for name, rows in groups.items():
        cells = [name, str(len(rows))]
        for key, _, pct in cols:
            vals = [v for v in (metric(r, key) for r in rows) if v is not None]
            ses = [r["metrics"]["siptraj"][f"{key}_se"] for r in rows if f"{key}_se" in r["metrics"]["siptraj"]]
            se = float(np.mean(ses)) if ses else math.nan
            cells.append(cell(*stats(vals)[:2], pct, se) if vals else "-")
        cells.append(f"{np.mean([r['steps'] for r in rows]):.0f}")
        cells.append(f"{np.mean([r['train_seconds'] for r in rows]) / 60:.1f}")
        key, _, pct = columns[0]
        if ref is None or name == "B3":
            cells.append("")
        else:
            a = stats([r["metrics"]["siptraj"][key] for r in rows])
            b = stats([r["metrics"]["siptraj"][key] for r in ref])
            cells.append(diff_cell(a, b, pct))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def paired(mine: dict[int, dict], ref: dict[int, dict], key: str) -> dict[int, float]:
    """seed -> the variant's ``key`` minus B3's (:func:`metric`), for every seed where both have it."""
    out = {}
    for s in sorted(mine):
        a, b = metric(mine[s], key), metric(ref[s], key) if s in ref else None
        if a is not None and b is not None:
            out[s] = a - b
    return out


def paired_summary(deltas: list[float]) -> tuple[float, float, bool]:
    """(mean, SE, finding) of paired differences; a finding (:data:`FINDING_SEEDS`) has at least
    that many seeds, every one of the same sign, and a mean at least twice its SE."""
    mean = float(np.mean(deltas))
    se = float(np.std(deltas, ddof=1)) / math.sqrt(len(deltas)) if len(deltas) > 1 else math.nan
    same_sign = all(x > 0 for x in deltas) or all(x < 0 for x in deltas)
    return mean, se, len(deltas) >= FINDING_SEEDS and same_sign and abs(mean) >= 2 * se


def render_paired(lines: list[dict], column) -> str:
    """The main metric's difference to B3 paired by seed (module docstring): a row per variant,
    a cell per seed ``delta (steps / B3's steps)``, then the mean paired difference ± its SE."""
    key, label, pct = column
    f, d = (100.0, 1) if pct else (1.0, 3)
    groups = by_variant(lines)
    ref = {r["seed"]: r for r in groups.get("B3", [])}
    seeds = sorted({r["seed"] for rows in groups.values() for r in rows})
    head = ["variant"] + [f"seed {s}" for s in seeds] + ["paired mean ± SE"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, rows in groups.items():
        if name == "B3" or not ref:
            continue
        mine = {r["seed"]: r for r in rows}
        deltas = paired(mine, ref, key)
        cells = [name] + [
            f"{f * deltas[s]:+.{d}f} ({mine[s]['steps']} / {ref[s]['steps']})" if s in deltas else "" for s in seeds
        ]
        if len(deltas) > 1:
            mean, se, _ = paired_summary(list(deltas.values()))
            cells.append(f"{f * mean:+.{d}f} ± {f * se:.{d}f}")
        else:
            cells.append(f"{f * float(np.mean(list(deltas.values()))):+.{d}f}" if deltas else "")
        out.append("| " + " | ".join(cells) + " |")
    title = f"Δ{label.split(' ')[0]} vs B3 paired by seed (the variant's steps / B3's steps at that seed):"
    return title + "\n\n" + "\n".join(out)


def render_findings(lines: list[dict], columns) -> str:
    """Every metric's paired difference to B3 (mean ± SE over seeds), **bold** where it is a
    finding by :func:`paired_summary`'s rule."""
    groups = by_variant(lines)
    ref = {r["seed"]: r for r in groups.get("B3", [])}
    head = ["variant"] + [f"Δ{label.split(' ')[0]}" for _, label, _ in columns]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, rows in groups.items():
        if name == "B3" or not ref:
            continue
        cells = [name]
        for key, _, pct in columns:
            f, d = (100.0, 1) if pct else (1.0, 3)
            deltas = list(paired({r["seed"]: r for r in rows}, ref, key).values())
            if len(deltas) < 2:
                cells.append("")
                continue
            mean, se, finding = paired_summary(deltas)
            text = f"{f * mean:+.{d}f} ± {f * se:.{d}f}"
            cells.append(f"**{text}**" if finding else text)
        out.append("| " + " | ".join(cells) + " |")
    title = (
        f"Every metric's difference to B3, paired by seed (mean ± SE); **bold**: a finding, i.e. "
        f"at least {FINDING_SEEDS} seeds, every one the same sign, the mean at least twice its SE:"
    )
    return title + "\n\n" + "\n".join(out)


def render(root: Path = ROOT) -> str:
    """Every table of :data:`TABLES` with its title, its ledger, its command and the variants' key."""
    parts = []
    for ledger, title, columns, command in TABLES:
        lines = read_ledger(root / ledger)
        parts.append(f"### {title}\n")
        parts.append(f"Ledger `{ledger}` ({len(lines)} runs). Command:\n\n```\n{command}\n```\n")
        if not lines:
            parts.append("No run finished yet.\n")
            continue
        parts.append(render_table(lines, columns) + "\n")
        if any(line["variant"] == "B3" for line in lines) and len({line["variant"] for line in lines}) > 1:
            parts.append(render_paired(lines, columns[0]) + "\n")
            if max(len(rows) for rows in by_variant(lines).values()) > 1:  # spreads need seeds
                parts.append(render_findings(lines, columns) + "\n")
        commits = sorted({(line.get("commit") or "")[:10] or "not recorded" for line in lines})
        parts.append(f"Code: commit(s) {', '.join(commits)}.\n")
        gone = read_ledger(root / discarded_path(ledger))
        if gone:
            where = discarded_path(ledger)
            parts.append(
                f"Discarded runs (`{where}`, not in the table; their run folders were moved out of "
                "the campaign's, so its command trained them again):\n"
            )
            parts.append(
                "\n".join(
                    f"* {g['variant']} seed {g['seed']} ({g['steps']} steps, {columns[0][0]} "
                    f"{g['metrics']['siptraj'][columns[0][0]]:.3f}): {g['discarded']}"
                    for g in gone
                )
                + "\n"
            )
    key = "\n".join(f"* `{k}`: {v}" for k, v in VARIANTS.items())
    return "\n".join(parts) + "\nVariants:\n\n" + key + "\n"


BEGIN, END = "<!-- tables: python -m validation.results -->", "<!-- end of tables -->"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", help="replace the tables between the markers of this markdown file")
    args = ap.parse_args(argv)
    text = render()
    if not args.write:
        print(text)
        return 0
    path = Path(args.write)
    doc = path.read_text()
    if BEGIN not in doc or END not in doc:
        raise SystemExit(f"{path}: needs the markers {BEGIN!r} and {END!r} around the tables")
    i, j = doc.index(BEGIN) + len(BEGIN), doc.index(END)
    path.write_text(doc[:i] + "\n\n" + text + "\n" + doc[j:])
    print(f"wrote the tables of {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
