"""Every bundled basic model gives the same per-instance success in Rust (`mrta eval --policy
e2an`) as in Python (features and environment here, the ONNX graph through onnxruntime), and
so do EDF and the payload model on instances with `robots` lists and priorities."""

import csv

import pytest
import torch

from mrta_train.data import load_instances
from mrta_train.env import Env, edf_choice, rollout
from mrta_train.evaluate import load_model
from mrta_train.instances import instance_files
from mrta_train.rollout import evaluate, policy_choice
from mrta_train.suite.catalogue import models_for

from .conftest import REPO


@pytest.mark.parametrize("name", models_for("basic"))
def test_rust_and_python_evaluations_agree(small_set, run, tmp_path, name):
    model = REPO / "models" / f"{name}.onnx"
    files = instance_files(small_set / "full")
    rates, _ = evaluate(load_model(model), load_instances(files))
    out = tmp_path / "rust.csv"
    run("eval", "--policy", "e2an", "--model", model, small_set / "full", "--csv", out)
    rust = {row["instance"]: float(row["success_rate"]) for row in csv.DictReader(out.open())}
    assert len(rust) == len(files)
    for f, r in zip(files, rates.tolist()):
        assert rust[f.name] == r, f.name


@pytest.fixture(scope="module")
def constrained_set(run, small_set):
    """The payload preset on the small set's map with 40% of the tasks restricted to 1-2 robots
    and priorities 1, 2 or 5, with distances."""
    out = small_set / "constrained"
    run("scenario", "gen", "--preset", "payload", "--map", small_set / "table" / "map.map", "--robots", "6",
        "--tasks", "30", "--count", "6", "--seed", "8", "--with-distances", "--allowed-share", "0.4",
        "--allowed-max", "2", "--priorities", "1,2,5", "--out", out)  # fmt: skip
    return out


@pytest.mark.parametrize("method", ["edf", "e2an-payload"])
def test_rust_and_python_agree_on_constrained_instances(constrained_set, run, tmp_path, method):
    files = instance_files(constrained_set)
    batch = load_instances(files)
    assert (~batch.allowed).any(), "some tasks are restricted"
    assert (batch.priority != 1).any(), "some priorities are not 1"
    if method == "edf":
        env, args = rollout(Env(batch), edf_choice), ["--policy", "edf"]
    else:
        model = REPO / "models" / f"{method}.onnx"
        choose = policy_choice(load_model(model), greedy=True)
        env, args = rollout(Env(batch), choose), ["--policy", "e2an", "--model", model]
    # no task went to a robot outside its list
    done = env.robot_of >= 0
    allowed = torch.gather(batch.allowed, 1, env.robot_of.clamp(min=0)[:, None, :]).squeeze(1)
    assert bool((allowed | ~done).all())
    out = tmp_path / "rust.csv"
    run("eval", *args, constrained_set, "--csv", out)
    rust = {row["instance"]: row for row in csv.DictReader(out.open())}
    rates, weighted = env.success_rate().tolist(), env.weighted_success_rate().tolist()
    for f, r, w in zip(files, rates, weighted):
        assert float(rust[f.name]["success_rate"]) == pytest.approx(r, abs=1e-12), f.name
        assert float(rust[f.name]["weighted_success_rate"]) == pytest.approx(w, abs=1e-12), f.name
