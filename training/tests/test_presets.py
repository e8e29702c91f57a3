"""The presets and constants the sidecar reads (mrta_train/presets.json) are the ones the Rust
side has: regenerate the file with `mrta scenario presets --json > training/mrta_train/presets.json`."""

import json
from importlib import resources

from mrta_train import presets


def test_presets_json_is_what_the_binary_prints(run):
    committed = json.loads(resources.files("mrta_train").joinpath("presets.json").read_text())
    assert json.loads(run("scenario", "presets", "--json")) == committed


def test_the_module_exposes_the_file():
    assert presets.BASIC_TYPES + presets.SPECIFIC_TYPES == presets.preset("payload").payload_types
    assert presets.preset("basic").payload_types == 1
    assert "edf" in presets.HEURISTICS
