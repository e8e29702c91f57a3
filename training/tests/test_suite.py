"""The evaluation suite's bookkeeping: solver plans resume per instance, parallel workers give
the same results as one, and the report says what is pending, not built or significant."""

import argparse
import json
import os
import shutil

import pytest

from mrta_train.instances import instance_files
from mrta_train.suite import catalogue, cli, report, runner
from mrta_train.suite.catalogue import Cell, Experiment

from .conftest import REPO

CELL = Cell("tiny", "basic", "maze-100-c10", 2, 6)


@pytest.fixture
def settings(run, mrta_bin, tmp_path):
    s = runner.Settings(tmp_path, True, mrta_bin, None, 4, [0.1], 2.0)
    folder = tmp_path / "cells" / CELL.name / "instances"
    run("scenario", "gen", "--preset", "basic", "--map", REPO / "maps" / "maze-100-c10.map", "--fit", "30x30",
        "--robots", "2", "--tasks", "6", "--count", "4", "--seed", "5", "--with-distances", "--out", folder)  # fmt: skip
    return s, folder


def plan_lines(folder, method: str) -> dict[str, dict]:
    """The plans file of `method` by instance, without the solver's timings (wall clock, memory)."""
    lines = (folder.parent / f"{method}.plans.jsonl").read_text().splitlines()
    out = {}
    for line in lines:
        d = json.loads(line)
        d["solver"] = {k: v for k, v in d["solver"].items() if k not in ("wall_s", "rss_mb")}
        out[d["instance"]] = d
    return out


def without_timings(result: dict) -> dict:
    return {k: v for k, v in result.items() if k not in ("summary", "ms", "solver_wall_s", "rss_mb")}


def test_solver_plans_resume_per_instance(settings):
    s, folder = settings
    first = runner.solver_method(CELL, "ortools-0.1s", folder, s, lambda _: None)
    assert sorted(plan_lines(folder, "ortools-0.1s")) == [f.name for f in instance_files(folder)]
    assert len(first["success_rate"]) == 4 and all(0 <= x <= 1 for x in first["success_rate"])
    # an interrupted run: the last instance's line is lost; only that one is solved again
    plans = folder.parent / "ortools-0.1s.plans.jsonl"
    kept = plans.read_text().splitlines()[:-1]
    plans.write_text("\n".join(kept) + "\n")
    seen = []
    again = runner.solver_method(CELL, "ortools-0.1s", folder, s, seen.append)
    assert len(seen) == 1 and len(plan_lines(folder, "ortools-0.1s")) == 4
    assert plans.read_text().splitlines()[:3] == kept, "the kept plans stay as they were"
    # the kept instances are scored from the same plans as before
    assert again["instances"] == first["instances"]
    kept_names = {json.loads(line)["instance"] for line in kept}
    for name, a, b in zip(first["instances"], first["success_rate"], again["success_rate"]):
        if name in kept_names:
            assert a == b, name


def test_workers_change_nothing(settings, tmp_path):
    """Two workers give the same plans and the same results as one, instance for instance (the
    MILP solves these tiny instances to optimality, so a rerun is deterministic)."""
    s, folder = settings
    other = tmp_path / "cells" / "tiny-copy" / "instances"
    shutil.copytree(folder, other)
    s.jobs = 2
    two = runner.solver_method(CELL, "milp-2s", folder, s, lambda _: None)
    s.jobs = 1
    one = runner.solver_method(CELL, "milp-2s", other, s, lambda _: None)
    assert all(status == "Optimal" for status in one["status"]), one["status"]
    assert len(one["success_rate"]) == 4
    assert without_timings(two) == without_timings(one)
    assert plan_lines(folder, "milp-2s") == plan_lines(other, "milp-2s")


def test_a_milp_too_big_to_build_is_reported_not_run(settings):
    s, folder = settings
    s.milp_rows = 10  # every tiny instance is over it
    assert not s.slow(CELL, "milp-2s")  # so --skip-slow does not leave it pending
    res = runner.solver_method(CELL, "milp-2s", folder, s, lambda _: None)
    assert res["skipped"].startswith("not built:")
    table = "\n".join(report.cell_table(CELL, {"milp-2s": res}, ["milp-2s", "ortools-10s"]))
    assert "| milp-2s | not run: not built:" in table
    assert "| ortools-10s | pending: not run yet |" in table


def test_the_table_marks_significant_differences_against_e2an():
    ref = {"success_rate": [0.9, 0.95, 0.92, 0.97, 0.93, 0.96], "ms": [10.0] * 6}
    worse = {"success_rate": [0.80, 0.86, 0.81, 0.88, 0.82, 0.87], "ms": [1.0] * 6}
    same = {"success_rate": list(ref["success_rate"]), "ms": [1.0] * 6}
    rows = {
        r.split(" | ")[0].strip("| *"): r
        for r in report.cell_table(CELL, {"e2an-basic": ref, "edf": worse, "nearest": same}, [])[2:]
    }
    assert "**" in rows["edf"].split(" | ")[5]  # p < 0.05 in bold
    assert rows["nearest"].split(" | ")[5] == "1"


def test_ablations_compare_models_trained_on_the_cells_preset():
    basic, payload = CELL, Cell("tiny-payload", "payload", "den520d", 15)
    ref = {"success_rate": [0.9, 0.95, 0.92, 0.97]}
    worse = {"success_rate": [0.5, 0.6, 0.55, 0.65]}
    data = {
        basic.name: {"e2an-basic": ref, "ffe-basic": worse, "ffe-payload": ref},
        payload.name: {"e2an-payload": ref, "ffd-payload": worse, "ffd-basic": ref},
    }
    exp = Experiment("9", "tiny", "Tiny cells.", [basic, payload])
    rows = {r.split(" | ")[0].strip("| "): r.split(" | ") for r in report.ablation_table([exp], data)[2:]}
    assert rows["tiny (basic)"][2:4] == ["0.5750", "n/a"]  # FFE trained on basic; no FFD
    assert rows["tiny-payload (payload)"][2:4] == ["n/a", "0.5750"]
    assert float(rows["tiny-payload (payload)"][5].strip(" |")) < 0.05


@pytest.mark.parametrize("text", ["1,x", "0", "-1,10", ""])
def test_bad_budgets_are_refused_with_the_value(text):
    with pytest.raises(argparse.ArgumentTypeError, match=repr(text)):
        cli.budgets(text)


def test_budgets_parse():
    assert cli.budgets("1,10") == [1.0, 10.0]


def test_methods_are_listed_heuristics_first_and_budgets_in_increasing_order():
    got = catalogue.order(["ortools-10s", "e2an-basic", "ortools-1s", "edf", "random", "milp-60s", "ortools-0.2s"])
    assert got == ["random", "edf", "e2an-basic", "milp-60s", "ortools-0.2s", "ortools-1s", "ortools-10s"]


def test_searches_run_where_asked_and_list_last_and_long_budgets_only_where_a_cell_names_them(settings):
    s, _ = settings
    s.quick = False
    long = Cell("tiny-long", "basic", "maze-100-c10", 2, 6, long_budgets=(30.0,))
    plain, search = Experiment("8", "t", "t", [CELL], ["routing"]), Experiment("9", "t", "t", [long], ["routing"], True)
    assert not any(m == "rollout" or m.startswith("anytime") for m in runner.methods_for(plain, CELL, s))
    got = runner.methods_for(search, long, s)
    assert {"rollout", "anytime-0.1s", "anytime-1s", "ortools-0.1s", "ortools-30s"} <= set(got)
    # the other routing solvers beside OR-Tools, PyVRP at the suite's budgets only
    assert {"pyvrp-0.1s", "vroom"} <= set(got) and "pyvrp-30s" not in got
    # and the anytime solve at 10 s where OR-Tools gets its long budgets
    assert "anytime-10s" in got and s.slow(long, "anytime-10s") and not s.slow(long, "anytime-1s")
    assert "ortools-30s" not in runner.methods_for(plain, CELL, s)
    s.quick = True
    assert "ortools-30s" not in runner.methods_for(search, long, s)
    assert "anytime-10s" not in runner.methods_for(search, long, s)
    assert catalogue.order(["anytime-1s", "rollout", "ortools-1s", "anytime-0.1s", "edf"]) == [
        "edf",
        "ortools-1s",
        "rollout",
        "anytime-0.1s",
        "anytime-1s",
    ]
    assert catalogue.policy_args("anytime-1s", "e2an-payload") == ["--policy", "e2an-payload", "--budget-ms", "1000"]
    assert catalogue.policy_args("rollout") == ["--policy", "rollout"]


def test_the_anytime_solve_guided_by_the_search_distilled_model_runs_on_the_hard_basic_cells_only(settings):
    s, _ = settings
    hard = Experiment(catalogue.HARD, "t", "t", [CELL], ["routing"], True)
    other = Experiment("2", "t", "t", [CELL], ["routing"], True)
    payload = Cell("tiny-payload", "payload", "den520d", 4, 6)
    assert "anytime-1s-scarce" in runner.methods_for(hard, CELL, s)
    assert "anytime-1s-scarce" not in runner.methods_for(other, CELL, s)
    assert "anytime-1s-scarce" not in runner.methods_for(hard, payload, s)
    want = ["--policy", "e2an-scarce", "--budget-ms", "1000"]
    assert catalogue.policy_args("anytime-1s-scarce", "e2an-basic") == want
    assert catalogue.order(["anytime-1s-scarce", "anytime-10s", "anytime-1s"]) == [
        "anytime-1s",
        "anytime-1s-scarce",
        "anytime-10s",
    ]
    assert catalogue.anytime_parts("anytime-1s-nosuch") is None


def test_the_search_table_compares_each_search_with_its_rivals():
    ref = {"success_rate": [0.90, 0.92, 0.91, 0.93, 0.90, 0.94]}
    better = {"success_rate": [0.95, 0.97, 0.95, 0.99, 0.96, 0.98]}
    exp = Experiment("9", "t", "t", [CELL], ["routing"], True)
    data = {CELL.name: {"e2an-basic": ref, "bigmrta": ref, "rollout": better, "edf": ref}}
    rows = report.search_table([exp], data)[2:]
    assert len(rows) == 1, rows  # the rollout only: edf is no search
    cols = rows[0].split(" | ")
    assert cols[1:3] == ["rollout", "0.9667"]
    assert cols[3].startswith("+5.00, **p") and cols[4].startswith("+5.00, **p")
    assert cols[5].strip(" |") == ""  # no OR-Tools 10 s in this cell


def test_the_targets_are_judged_from_the_numbers():
    from mrta_train.suite.targets import at_least, rollout_verdict

    low = {"success_rate": [0.80, 0.82, 0.81, 0.83, 0.80, 0.84]}
    ahead = {"success_rate": [0.82, 0.84, 0.83, 0.85, 0.82, 0.86]}  # +2 points, every instance
    level = {"success_rate": list(low["success_rate"])}
    cell = {"bigmrta": low, "e2an-basic": low, "ortools-10s": low, "rollout": ahead}
    assert rollout_verdict(cell, "success_rate", "e2an-basic").startswith("met: +2.00 vs")
    # below 0.97, matching the best is not enough: a point above it is the target
    assert rollout_verdict({**cell, "rollout": level}, "success_rate", "e2an-basic").startswith("**not met**: +0.00")
    high = {"success_rate": [0.99, 1.0, 0.99, 1.0, 0.99, 1.0]}
    assert rollout_verdict({**cell, "ortools-10s": high, "rollout": high}, "success_rate", "e2an-basic").startswith(
        "met: +0.00 vs ortools-10s"
    )
    assert rollout_verdict({"rollout": ahead}, "success_rate", "e2an-basic") == "(no ortools-10s on this cell)"
    assert rollout_verdict({**cell, "rollout-nearest": ahead}, "success_rate", "e2an-basic", "rollout-x") == "pending"
    assert at_least(cell, "success_rate", "anytime-1s", "ortools-10s") == "pending"
    assert at_least(cell, "success_rate", "rollout", "bigmrta") == "met: +2.00"
    assert at_least(cell, "success_rate", "bigmrta", "rollout").startswith("**not met**: -2.00")


def test_the_learned_model_s_targets_ask_a_significant_margin_on_the_scarcest_cells():
    from mrta_train.suite.catalogue import Cell, Experiment
    from mrta_train.suite.targets import learned_targets, margin

    low = {"success_rate": [0.70, 0.72, 0.71, 0.73, 0.70, 0.74]}
    plus4 = {"success_rate": [v + 0.04 for v in low["success_rate"]]}
    plus1 = {"success_rate": [v + 0.01 for v in low["success_rate"]]}
    assert margin({"bigmrta": low, "m": plus4}, "success_rate", "m", "bigmrta", 3.0).startswith("met: +4.00, p")
    assert margin({"bigmrta": low, "m": plus1}, "success_rate", "m", "bigmrta", 3.0).startswith("**not met**: +1.00")
    exp = Experiment("6", "hard", "", [Cell("hard3-complex", "basic", "m", 3), Cell("hard5-maze", "basic", "m", 5)])
    data = {
        "hard3-complex": {"bigmrta": low, "e2an-scarce": plus1, "rollout-nearest": low, "rollout-scarce": plus1},
        "hard5-maze": {"bigmrta": low, "e2an-scarce": plus1, "e2an-scarce-fast": low},
    }
    rows = learned_targets([exp], data)[2:]
    assert rows[0].startswith("| hard3-complex | **not met**: +1.00"), "three points above BiG-MRTA there"
    assert rows[0].endswith("| (not a basic cell) | met: +1.00 | pending |"), "no student row yet"
    assert (
        rows[1] == "| hard5-maze | met: +1.00 | (not a basic cell) | (no rollout-nearest on this cell) | met: -1.00 |"
    )


def test_each_result_records_its_commit_and_the_report_names_them_and_the_machine(settings, monkeypatch, tmp_path):
    s, _ = settings
    exp = Experiment("9", "tiny", "A tiny cell.", [CELL], ["routing"])
    monkeypatch.setattr(report, "EXPERIMENTS", [exp])
    for module in (runner, report):
        monkeypatch.setattr(module, "methods_for", lambda *_: ["edf", "ortools-0.1s"])
    runner.evaluate([exp], s)
    head = runner.head_commit()
    for method in ["edf", "ortools-0.1s"]:
        res = json.loads((tmp_path / "cells" / CELL.name / f"{method}.json").read_text())
        assert (res["commit"], res["machine"]) == (head, runner.machine())
    # a result from an earlier session's commit is named too
    old = tmp_path / "cells" / CELL.name / "edf.json"
    old.write_text(json.dumps(dict(json.loads(old.read_text()), commit="0000000")))
    report.report([exp], s, tmp_path / "RESULTS.md", tmp_path / "figures")
    text = (tmp_path / "RESULTS.md").read_text()
    assert f"at commit `{head}` from results computed at `0000000`, `{head}`" in text
    cores = len(os.sched_getaffinity(0))
    assert f"written on a machine with {cores} core" in text and runner.cpu_model() in text
    assert f"their machine: {runner.machine()})" in text


def test_the_papers_claims_are_judged_by_the_numbers():
    from mrta_train.suite.claims import paper_claims

    high = {"success_rate": [0.99, 0.98, 1.0, 0.97, 0.99, 0.98]}
    low = {"success_rate": [0.90, 0.91, 0.92, 0.90, 0.93, 0.91]}
    data = {"basic-maze": {"e2an-basic": high, "cam-basic": low, "capam-basic": high, "bigmrta": high, "edf": high}}
    lines = {line.split("**")[1]: line for line in paper_claims(data)}
    assert "reproduces. Ahead with p < 0.05 on 1 of 1" in lines["E2AN above CAM"]
    assert "does not reproduce" in lines["CAM above CapAM"]
    assert "partly" in lines["CapAM above BiG-MRTA"]  # equal: not significant
    assert "E2AN above BiG-MRTA" in lines and "BiG-MRTA above random (RD)" not in lines  # no random run
    assert "0.9850 to 0.9850" in lines["EDF, which the paper never ran"]


def test_a_constrained_cell_writes_its_constraints_and_ranks_by_the_weighted_rate(settings):
    s, _ = settings
    cell = Cell(
        "tiny-constrained", "basic", catalogue.MAZE, 2, 8, constraints=("--allowed-share", "0.5", "--priorities", "1,5")
    )
    assert cell.metric == "weighted_success_rate" and CELL.metric == "success_rate"
    folder = runner.instances(cell, s)
    tasks = [t for f in instance_files(folder) for t in json.loads(f.read_text())["tasks"]]
    assert any("robots" in t for t in tasks) and any(t.get("priority") == 5 for t in tasks)
    res = runner.rust_method(cell, "edf", folder, s)
    assert len(res["weighted_success_rate"]) == len(res["success_rate"]) == 4
    ref = {"success_rate": [0.5, 0.6, 0.7, 0.8], "weighted_success_rate": [0.9, 0.95, 0.92, 0.97], "ms": [1.0] * 4}
    worse = {"success_rate": [0.9, 0.95, 0.92, 0.97], "weighted_success_rate": [0.5, 0.6, 0.55, 0.65], "ms": [1.0] * 4}
    lines = report.cell_table(cell, {"e2an-basic": ref, "edf": worse}, ["nearest"])
    assert lines[0].startswith("| method | weighted median |") and "| unweighted mean |" in lines[0]
    assert all(line.count("|") == lines[0].count("|") for line in lines), lines
    edf = next(line.split(" | ") for line in lines if line.startswith("| edf "))
    assert edf[3] == "0.5750" and "**" in edf[5] and edf[6] == "0.9350"


def test_the_check_run_fails_where_a_figure_moved_from_the_recorded_one(tmp_path):
    from mrta_train.suite import check

    s = check.settings(tmp_path / "ran", tmp_path / "mrta", tmp_path / "maps", 1)
    recorded = tmp_path / "recorded"

    def write(root, method, rates):
        folder = root / "cells" / "basic-maze"
        folder.mkdir(parents=True, exist_ok=True)
        names = [f"instance-{i:04}.json" for i in range(len(rates))]
        (folder / f"{method}.json").write_text(json.dumps({"instances": names, "success_rate": rates}))

    write(s.out, "edf", [1.0, 0.98, 0.97])
    write(recorded, "edf", [1.0, 0.98, 0.97, 0.5])  # the full run has more instances
    write(s.out, "ortools-1s", [0.9, 0.9, 0.9])
    write(recorded, "ortools-1s", [0.92, 0.9, 0.9])  # a clock's difference, within the tolerance
    assert check.compare(s, recorded) == []
    write(s.out, "nearest", [0.9, 0.9, 0.9])
    write(recorded, "nearest", [0.9, 0.9, 0.91])  # a heuristic decides without a clock: exact
    write(s.out, "bigmrta", [1.0])
    failures = check.compare(s, recorded)
    assert len(failures) == 2, failures
    assert failures[0].startswith("basic-maze nearest: 0.9000, recorded 0.9033")
    assert "nothing recorded" in failures[1] and "bigmrta" in failures[1]


def test_the_plan_targets_allow_half_a_point_under_the_anytime_solve_on_hard_cells_only():
    from mrta_train.suite.targets import plan_targets

    anytime = {"success_rate": [0.80, 0.82, 0.81, 0.83, 0.80, 0.84]}
    close = {"success_rate": [x - 0.004 for x in anytime["success_rate"]]}  # 0.4 points under
    hard, plain = Experiment("6", "t", "t", [CELL], plans=True), Experiment("2", "t", "t", [CELL], plans=True)
    data = {CELL.name: {"anytime-1s": anytime, "rollout-nearest": anytime, "plan-10": close}}
    row = plan_targets([hard], data)[2].split(" | ")
    assert row[1].startswith("met: -0.40") and row[2].startswith("**not met**: -0.40"), row
    assert row[3:] == ["pending", "pending |"], row  # plan-1s-10 not run
    assert plan_targets([plain], data)[2].split(" | ")[1] == "(not a hard cell)"
    assert plan_targets([hard], {CELL.name: {"anytime-1s": anytime}})[2].split(" | ")[1] == "pending"
