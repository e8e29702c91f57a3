"""Every bundled basic model gives the same per-instance success in Rust (`mrta eval --policy
e2an`) as in Python (features and environment here, the ONNX graph through onnxruntime)."""

import csv
import json

import pytest

from mrta_train.data import load_instances
from mrta_train.evaluate import load_model
from mrta_train.train import evaluate

from .conftest import REPO


BASIC = sorted(p.stem for p in (REPO / "models").glob("*.json")
               if json.loads(p.read_text()).get("payload_types", 1) == 1 and p.with_suffix(".onnx").exists())


@pytest.mark.parametrize("name", BASIC)
def test_rust_and_python_evaluations_agree(small_set, run, tmp_path, name):
    model = REPO / "models" / f"{name}.onnx"
    files = sorted((small_set / "full").glob("instance-*.json"))
    rates, _ = evaluate(load_model(model), load_instances(files))
    out = tmp_path / "rust.csv"
    run("eval", "--policy", "e2an", "--model", model, small_set / "full", "--csv", out)
    rust = {row["instance"]: float(row["success_rate"]) for row in csv.DictReader(out.open())}
    assert len(rust) == len(files)
    for f, r in zip(files, rates.tolist()):
        assert rust[f.name] == r, f.name
