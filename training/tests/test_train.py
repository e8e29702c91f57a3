"""The trainer end to end on a tiny configuration, the teacher replay, export and cards."""

import json

import numpy as np
import pytest
import torch

from mrta_train import export
from mrta_train.config import Config, parse_args
from mrta_train.dagger import Dagger
from mrta_train.data import load_instances, restrict
from mrta_train.instances import instance_files
from mrta_train.teacher import follow_labels, plans_of, teacher_plans, teacher_schedules, teacher_states
from mrta_train.train import Trainer


@pytest.mark.parametrize("teacher", ["edf", "bigmrta"])
def test_replaying_the_rust_teacher_gives_its_success(small_set, run, mrta_bin, teacher):
    files = instance_files(small_set / "full")
    batch = load_instances(files)
    plans = teacher_plans(batch, small_set / "table" / "map.map", str(mrta_bin), teacher)
    feats, actions, env = teacher_states(batch, plans)
    assert len(actions) == len(feats.robot)
    assert feats.action_mask[torch.arange(len(actions)), actions].all(), "teacher actions are valid"
    for b, f in enumerate(files):
        want = json.loads(run("solve", "--policy", teacher, f))["success"]
        assert int(env.success()[b].sum()) == want, f.name


def test_labels_along_a_student_s_plans_pair_its_states_with_the_teacher_s_choices(small_set, mrta_bin):
    batch = load_instances(instance_files(small_set / "full"))
    map_file = small_set / "table" / "map.map"
    student = teacher_plans(batch, map_file, str(mrta_bin), "edf")
    _, played, env = teacher_states(batch, student)
    assert torch.equal(plans_of(env), student), "an episode's plans are the sequences it played"
    # a teacher asked along its own episode labels every decision with what it did there
    same = follow_labels(batch, student, map_file, str(mrta_bin), "edf")
    assert torch.equal(same, student)
    # another teacher: the episode is still the student's, the targets are the teacher's
    labels = follow_labels(batch, student, map_file, str(mrta_bin), "nearest")
    feats, targets, env = teacher_states(batch, student, labels)
    assert torch.equal(plans_of(env), student)
    assert feats.action_mask[torch.arange(len(targets)), targets].all(), "labels are valid tasks there"
    assert len(targets) == int((student >= 0).sum()), "a label for every decision"
    assert len(targets) == len(played) and (targets != played).any(), "the targets are the labels, not the plays"


def test_a_tie_teacher_s_plan_is_kept_where_it_finishes_as_many_tasks(small_set, mrta_bin):
    batch = load_instances(instance_files(small_set / "full"))
    map_file, mrta = small_set / "table" / "map.map", str(mrta_bin)
    (random_plans, random_success), (edf_plans, edf_success) = teacher_schedules(batch, map_file, mrta, "random", "edf")
    mixed = teacher_plans(batch, map_file, mrta, "random", tie="edf")
    for b in range(batch.shape[0]):
        want = edf_plans[b] if edf_success[b] >= random_success[b] else random_plans[b]
        assert torch.equal(mixed[b], want), b
    assert (edf_success > random_success).any(), "the small set separates the two teachers"


def test_restricted_batches_have_robots_lists_that_the_teacher_keeps_to(small_set, mrta_bin):
    batch = load_instances(instance_files(small_set / "full"))
    restricted = restrict(batch, 0.5, 1, np.random.default_rng(1))
    lists = (~restricted.allowed).any(1)  # [B, T] the tasks with a list
    assert 0.2 < lists.float().mean() < 0.8, "about half the tasks"
    assert (restricted.allowed.sum(1)[lists] == 1).all(), "lists of at most allowed_max robots"
    assert torch.equal(restricted.allowed | lists[:, None, :], torch.ones_like(batch.allowed))
    plans = teacher_plans(restricted, small_set / "table" / "map.map", str(mrta_bin), "bigmrta")
    B, R, _ = plans.shape
    for b in range(B):
        for r in range(R):
            done = plans[b, r][plans[b, r] >= 0]
            assert restricted.allowed[b, r, done].all(), "the Rust teacher reads the lists"
    assert (plans >= 0).any()


def tiny(small_set, tmp_path, mrta_bin, **over) -> Config:
    cfg = {
        "table": str(small_set / "table"),
        "val": [str(small_set / "full")],
        "out": str(tmp_path / "run"),
        "robots": [2, 3],
        "tasks": 10,
        "batch": 4,
        "hidden": 16,
        "heads": 2,
        "edge_dim": 4,
        "imitation_epochs": 1,
        "imitation_instances": 4,
        "minibatch": 64,
        "reinforce_epochs": 1,
        "reinforce_instances": 4,
        "baseline_instances": 4,
        "mrta": str(mrta_bin),
        "seed": 3,
    }
    return Config(**(cfg | over))


def test_a_list_of_task_counts_gives_batches_of_each(small_set, tmp_path, mrta_bin):
    trainer = Trainer(tiny(small_set, tmp_path, mrta_bin, tasks=[6, 10]))
    sizes = {trainer.sample(2).shape[2] for _ in range(12)}
    assert sizes == {6, 10}, "one task count per batch, every count drawn"


def test_tiny_training_logs_checkpoints_and_resumes(small_set, tmp_path, mrta_bin):
    Trainer(tiny(small_set, tmp_path, mrta_bin)).fit()
    run_dir = tmp_path / "run"
    rows = (run_dir / "log.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,phase,loss,seconds,val_full_median")
    assert [r.split(",")[1] for r in rows[1:]] == ["imitation", "reinforce"]
    assert (run_dir / "best.pt").exists() and (run_dir / "last.pt").exists()
    best = torch.load(run_dir / "best.pt", weights_only=False)["card"]["validation_success_rate"]
    assert torch.load(run_dir / "last.pt", weights_only=False)["best"] == best, "a resumed run knows the best so far"
    # resuming continues from the last epoch instead of starting over
    Trainer(tiny(small_set, tmp_path, mrta_bin, reinforce_epochs=2)).fit()
    rows = (run_dir / "log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3"]


def test_dagger_rounds_write_shards_and_a_log_and_resume_without_labelling_again(small_set, tmp_path, mrta_bin):
    cfg = tiny(
        small_set, tmp_path, mrta_bin, dagger_iterations=2, dagger_instances=4, dagger_epochs=1, teacher="bigmrta"
    )
    Dagger(cfg).fit()
    run_dir = tmp_path / "run"
    rows = (run_dir / "log.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,phase,loss,states,agreement,label_seconds,seconds,val_full_median")
    assert [r.split(",")[:2] for r in rows[1:]] == [["1", "dagger"], ["2", "dagger"]]
    first = run_dir / "shards" / "round00-00.pt"
    assert first.exists() and (run_dir / "shards" / "round01-00.pt").exists()
    states = [int(r.split(",")[3]) for r in rows[1:]]
    assert states[1] > states[0], "round 2 trains on its states and round 1's (dagger_replay)"
    stamp = first.stat().st_mtime_ns
    Dagger(
        tiny(small_set, tmp_path, mrta_bin, dagger_iterations=3, dagger_instances=4, dagger_epochs=1, teacher="bigmrta")
    ).fit()
    rows = (run_dir / "log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3"]
    assert first.stat().st_mtime_ns == stamp, "a shard already written is kept"
    # a smaller student of the trained model learns its soft choices in the same states
    # (its second round in its own episodes' states, the teacher model answering there)
    student = tiny(small_set, tmp_path, mrta_bin, dagger_iterations=2, dagger_instances=4, teacher="bigmrta")
    student.out, student.distill, student.hidden = str(tmp_path / "student"), str(run_dir / "best.pt"), 8
    student.dagger_student_from = 1
    Dagger(student).fit()
    rows = (tmp_path / "student" / "log.csv").read_text().splitlines()[1:]
    for row in rows:
        loss, agreement = float(row.split(",")[2]), float(row.split(",")[4])
        assert 0.0 < loss < 10.0, f"soft targets give a finite cross-entropy, not {loss}"
        assert 0.0 <= agreement <= 1.0
    own = torch.load(tmp_path / "student" / "shards" / "round01-00.pt", weights_only=False)
    assert own["labels"] is None, "the teacher model labels the student's states: no mrta label run"


def test_export_writes_onnx_card_and_golden_vectors(small_set, tmp_path, mrta_bin):
    Trainer(tiny(small_set, tmp_path, mrta_bin, reinforce_epochs=0)).fit()
    onnx_path = tmp_path / "e2an-test.onnx"
    files = instance_files(small_set / "full")[:2]
    export.main([str(tmp_path / "run" / "best.pt"), "--out", str(onnx_path), "--golden", *map(str, files)])
    card = json.loads(onnx_path.with_suffix(".json").read_text())
    assert card["feature_spec_version"] == 1
    assert card["inputs"] == export.INPUTS + card["edge_terms"]
    assert card["edge_graph"] == "e2an-test.edges.onnx" and len(card["edge_terms"]) == 8
    assert export.load_weights(onnx_path.with_suffix(".pt")).config == card["architecture"]
    assert 0.0 <= card["validation_success_rate"] <= 1.0
    assert [row["phase"] for row in card["curve"]] == ["imitation"], "the run's learning curve"
    assert all(0.0 <= row["val_full_mean"] <= 1.0 for row in card["curve"])
    golden = json.loads((tmp_path / "e2an-test-golden" / "golden.json").read_text())
    assert {c["instance"] for c in golden["cases"]} == {f"full-{f.name}" for f in files}
    assert len(golden["cases"]) == 6
    onnx_model = export.OnnxModel(onnx_path)
    for case in golden["cases"]:
        feeds = [
            torch.tensor([case["robot_x"]]),
            torch.tensor([case["task_x"]]),
            torch.tensor([case["edge_x"]]),
            torch.tensor([case["edge_mask"]]),
            torch.tensor([case["action_mask"]]),
            torch.tensor([case["robot"]]),
        ]
        got = onnx_model(*feeds).numpy()[0]
        want = np.array([-np.inf if v is None else v for v in case["logits"]])
        assert np.array_equal(np.isfinite(got), np.isfinite(want))
        assert np.abs(got[np.isfinite(want)] - want[np.isfinite(want)]).max() <= 1e-4


def test_unknown_config_fields_are_refused():
    with pytest.raises(SystemExit):
        parse_args(["--set", "hiden=3"])
