"""docs/results.md's tables from a hand-made ledger: the figures worked out by hand."""

from __future__ import annotations

from validation.results import AV1_COLUMNS, paired_summary, render_findings, render_paired, render_table


def line(variant: str, seed: int, ade: float, steps: int) -> dict:
    metrics = {"minADE6": ade, "minFDE6": 2 * ade, "MR6": 0.5, "brier_minFDE6": 3.0, "infeasible_rate": 0.0}
    return {"variant": variant, "seed": seed, "steps": steps, "train_seconds": 900.0, "metrics": {"siptraj": metrics}}


LEDGER = [
    line("B3", 0, 1.50, 2000),
    line("B3", 1, 1.40, 2100),
    line("A1", 0, 1.40, 2500),
    line("A1", 1, 1.36, 2600),
    line("A1", 2, 1.00, 2700),  # no B3 partner at seed 2: left out of the pairing
    line("B1", 1, 1.60, 1900),
]


def rows_of(table: str) -> dict[str, list[str]]:
    out = {}
    for row in table.splitlines():
        cells = [c.strip() for c in row.strip("|").split("|")]
        if row.startswith("| ") and cells[0] not in ("variant",):
            out[cells[0]] = cells[1:]
    return out


def test_paired_differences_by_seed():
    rows = rows_of(render_paired(LEDGER, AV1_COLUMNS[0]))
    assert "B3" not in rows
    # A1: seed 0 -0.10, seed 1 -0.04; mean -0.07; sd = sqrt(((0.03)^2 * 2) / 1) = 0.0424; SE = 0.03
    assert rows["A1"] == ["-0.100 (2500 / 2000)", "-0.040 (2600 / 2100)", "", "-0.070 ± 0.030"]
    # B1 has one partnered seed: no SE
    assert rows["B1"] == ["", "+0.200 (1900 / 2100)", "", "+0.200"]


def test_unpaired_difference_uses_every_seed():
    rows = rows_of(render_table(LEDGER, AV1_COLUMNS))
    # A1 over its three seeds: mean 1.2533, B3 1.45 -> -0.197; SE sqrt(var_a/3 + var_b/2)
    # var_a = ((0.1467)^2 + (0.1067)^2 + (0.2533)^2) / 2 = 0.097067 / 2 = 0.048533, var_b = 0.005
    # sqrt(0.048533 / 3 + 0.005 / 2) = sqrt(0.016178 + 0.0025) = 0.1367
    assert rows["A1"][-1] == "-0.197 ± 0.137"
    assert rows["A1"][0] == "3"
    assert rows["A1"][-3] == "2600"  # mean steps


def test_discarded_runs_are_listed_with_their_reason_and_left_out(tmp_path):
    import json

    from validation.results import TABLES, discarded_path, render

    ledger = TABLES[0][0]
    (tmp_path / ledger).parent.mkdir(parents=True)
    (tmp_path / ledger).write_text("".join(json.dumps(x) + "\n" for x in LEDGER[:2]))
    gone = line("B3", 2, 9.99, 10) | {"discarded": "shared its core"}
    (tmp_path / discarded_path(ledger)).write_text(json.dumps(gone) + "\n")
    text = render(tmp_path)
    assert "* B3 seed 2 (10 steps, minADE6 9.990): shared its core" in text
    rows = rows_of(text.split("### ")[1])
    assert rows["B3"][0] == "2"  # two seeds in the table: the discarded run is not one of them
    assert "9.990" not in text.split("Discarded runs")[0]


def test_timed_call_tells_a_busy_child_from_a_sleeping_one(tmp_path):
    """The campaign's core share: CPU seconds over wall seconds of the training child."""
    import sys

    from validation.campaign import timed_call

    busy = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.4: pass"
    with open(tmp_path / "log", "w") as log:
        rc, wall, cpu = timed_call([sys.executable, "-c", busy], log)
        # CPU seconds do not depend on the machine's load; wall seconds do, so only bounds hold
        assert rc == 0 and cpu >= 0.4 and wall >= 0.9 * cpu
        rc, wall, cpu = timed_call([sys.executable, "-c", "import time; time.sleep(0.6)"], log)
        assert rc == 0 and wall >= 0.6 and cpu < 0.3
        rc, _, _ = timed_call([sys.executable, "-c", "raise SystemExit(3)"], log)
        assert rc == 3


def test_raw_modes_infeasible_after_the_state_from_the_feasible_output_counts():
    from validation.results import metric

    run = line("B3", 0, 1.5, 10)
    assert metric(run, "raw_after_state") is None  # no feasible output: no column value
    run["metrics"]["siptraj"]["feasible_output"] = {"mode": "project", "modes": 600, "feasible_input": 150}
    assert metric(run, "raw_after_state") == 0.75
    assert metric(run, "minADE6") == 1.5 and metric(run, "absent") is None


def test_a_finding_needs_three_seeds_one_sign_and_twice_its_se():
    # -0.10, -0.12, -0.08: mean -0.10, sd 0.02, SE 0.01155: |mean| > 2 SE, one sign
    mean, se, finding = paired_summary([-0.10, -0.12, -0.08])
    assert abs(mean + 0.10) < 1e-12 and abs(se - 0.02 / 3**0.5) < 1e-12 and finding
    assert not paired_summary([-0.10, -0.12])[2]  # two seeds
    assert not paired_summary([-0.30, -0.12, 0.01])[2]  # a seed of the other sign
    assert not paired_summary([0.01, 0.02, 0.10])[2]  # mean 0.0433, SE 0.0285: under 2 SE


def test_every_metrics_paired_table_bolds_only_findings():
    ledger = [line("B3", s, 1.50, 2000) for s in range(3)]
    ledger += [line("A1", s, 1.50 + d, 2100) for s, d in enumerate((-0.10, -0.12, -0.08))]
    ledger += [line("A2", s, 1.50 + d, 2100) for s, d in enumerate((-0.10, 0.05, -0.08))]
    rows = rows_of(render_findings(ledger, AV1_COLUMNS[:2]))
    # minFDE6 = 2 minADE6 in these lines, so its differences are twice as large
    assert rows["A1"] == ["**-0.100 ± 0.012**", "**-0.200 ± 0.023**"]
    # A2: -0.10, +0.05, -0.08: mean -0.0433, sd 0.0814, SE 0.0470 (x2 for minFDE6): not one sign
    assert rows["A2"] == ["-0.043 ± 0.047", "-0.087 ± 0.094"]
