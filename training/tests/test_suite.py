"""The evaluation suite's bookkeeping: solver plans resume per instance, parallel workers give
the same plans file as one, and the report says what is pending, not built or significant."""

import argparse
import json

import pytest

from mrta_train import suite

from .conftest import REPO

CELL = suite.Cell("tiny", "basic", "maze-100-c10", 2, 6)


@pytest.fixture
def settings(run, mrta_bin, tmp_path):
    s = suite.Settings(tmp_path, True, mrta_bin, None, 4, [0.1], 2.0)
    folder = tmp_path / "cells" / CELL.name / "instances"
    run("scenario", "gen", "--preset", "basic", "--map", REPO / "maps" / "maze-100-c10.map", "--fit", "30x30",
        "--robots", "2", "--tasks", "6", "--count", "4", "--seed", "5", "--with-distances", "--out", folder)
    return s, folder


def plan_instances(folder) -> list[str]:
    lines = (folder.parent / "ortools-0.1s.plans.jsonl").read_text().splitlines()
    return [json.loads(line)["instance"] for line in lines]


def test_solver_plans_resume_per_instance_and_workers_change_nothing(settings):
    s, folder = settings
    s.jobs = 2
    first = suite.solver_method(CELL, "ortools-0.1s", folder, s, lambda _: None)
    assert sorted(plan_instances(folder)) == sorted(f.name for f in folder.glob("*.json"))
    assert len(first["success_rate"]) == 4 and all(0 <= x <= 1 for x in first["success_rate"])
    # an interrupted run: the last instance's line is lost; only that one is solved again
    plans = folder.parent / "ortools-0.1s.plans.jsonl"
    kept = plans.read_text().splitlines()[:-1]
    plans.write_text("\n".join(kept) + "\n")
    seen = []
    s.jobs = 1
    again = suite.solver_method(CELL, "ortools-0.1s", folder, s, seen.append)
    assert len(seen) == 1 and len(plan_instances(folder)) == 4
    assert again["instances"] == first["instances"]


def test_a_milp_too_big_to_build_is_reported_not_run(settings):
    s, folder = settings
    s.milp_rows = 10  # every tiny instance is over it
    assert not s.slow(CELL, "milp-2s")  # so --skip-slow does not leave it pending
    res = suite.solver_method(CELL, "milp-2s", folder, s, lambda _: None)
    assert res["skipped"].startswith("not built:")
    table = "\n".join(suite.cell_table(CELL, {"milp-2s": res}, ["milp-2s", "ortools-10s"]))
    assert "| milp-2s | not run: not built:" in table
    assert "| ortools-10s | pending: not run yet |" in table


def test_the_table_marks_significant_differences_against_e2an():
    ref = {"success_rate": [0.9, 0.95, 0.92, 0.97, 0.93, 0.96], "ms": [10.0] * 6}
    worse = {"success_rate": [0.80, 0.86, 0.81, 0.88, 0.82, 0.87], "ms": [1.0] * 6}
    same = {"success_rate": list(ref["success_rate"]), "ms": [1.0] * 6}
    rows = {r.split(" | ")[0].strip("| *"): r for r in
            suite.cell_table(CELL, {"e2an-basic": ref, "edf": worse, "nearest": same}, [])[2:]}
    assert "**" in rows["edf"].split(" | ")[5]  # p < 0.05 in bold
    assert rows["nearest"].split(" | ")[5] == "1"


def test_ablations_compare_models_trained_on_the_cells_preset():
    basic, payload = CELL, suite.Cell("tiny-payload", "payload", "den520d", 15)
    ref = {"success_rate": [0.9, 0.95, 0.92, 0.97]}
    worse = {"success_rate": [0.5, 0.6, 0.55, 0.65]}
    data = {basic.name: {"e2an-basic": ref, "ffe-basic": worse, "ffe-payload": ref},
            payload.name: {"e2an-payload": ref, "ffd-payload": worse, "ffd-basic": ref}}
    exp = suite.Experiment("9", "tiny", "Tiny cells.", [basic, payload])
    rows = {r.split(" | ")[0].strip("| "): r.split(" | ") for r in suite.ablation_table([exp], data)[2:]}
    assert rows["tiny (basic)"][2:4] == ["0.5750", "n/a"]  # FFE trained on basic; no FFD
    assert rows["tiny-payload (payload)"][2:4] == ["n/a", "0.5750"]
    assert float(rows["tiny-payload (payload)"][5].strip(" |")) < 0.05


@pytest.mark.parametrize("text", ["1,x", "0", "-1,10", ""])
def test_bad_budgets_are_refused_with_the_value(text):
    with pytest.raises(argparse.ArgumentTypeError, match=repr(text)):
        suite.budgets(text)


def test_budgets_parse():
    assert suite.budgets("1,10") == [1.0, 10.0]


def test_methods_are_listed_heuristics_first_and_budgets_in_increasing_order():
    got = suite.order(["ortools-10s", "e2an-basic", "ortools-1s", "edf", "random", "milp-60s", "ortools-0.2s"])
    assert got == ["random", "edf", "e2an-basic", "milp-60s", "ortools-0.2s", "ortools-1s", "ortools-10s"]


def test_each_result_records_its_commit_and_the_report_names_them(settings, monkeypatch, tmp_path):
    s, _ = settings
    exp = suite.Experiment("9", "tiny", "A tiny cell.", [CELL], ["ortools"])
    monkeypatch.setattr(suite, "EXPERIMENTS", [exp])
    monkeypatch.setattr(suite, "methods_for", lambda *_: ["edf", "ortools-0.1s"])
    suite.evaluate([exp], s)
    head = suite.head_commit()
    for method in ["edf", "ortools-0.1s"]:
        assert json.loads((tmp_path / "cells" / CELL.name / f"{method}.json").read_text())["commit"] == head
    # a result from an earlier session's commit is named too
    old = tmp_path / "cells" / CELL.name / "edf.json"
    old.write_text(json.dumps(dict(json.loads(old.read_text()), commit="0000000")))
    suite.report([exp], s, tmp_path / "RESULTS.md", tmp_path / "figures")
    text = (tmp_path / "RESULTS.md").read_text()
    assert f"at commit `{head}` from results computed at `0000000`, `{head}`" in text
