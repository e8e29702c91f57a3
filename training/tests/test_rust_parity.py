"""Every bundled basic model gives the same per-instance success in Rust (`mrta eval --policy
e2an`) as in Python (features and environment here, the ONNX graph through onnxruntime)."""

import csv

import pytest

from mrta_train.data import load_instances
from mrta_train.evaluate import load_model
from mrta_train.instances import instance_files
from mrta_train.rollout import evaluate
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
