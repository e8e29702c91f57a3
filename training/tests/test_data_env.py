"""The trainer's data and environment against the Rust side (the reference)."""

import json

import numpy as np
import pytest
import torch

from mrta_train.data import DistanceTable, load_instances, sample_basic
from mrta_train.env import Env, edf_choice, rollout
from mrta_train.instances import instance_files


def test_table_distances_match_scenario_gen_with_distances(small_set):
    table = DistanceTable(small_set / "table")
    full = load_instances(instance_files(small_set / "full"))
    from_table = load_instances(instance_files(small_set / "plain"), table=table)
    assert torch.equal(full.robot_cell, from_table.robot_cell)
    # the table is float32: equal to the exact distances within 1e-4 of a cell
    for a, b in ((full.robot_task, from_table.robot_task), (full.task_task, from_table.task_task)):
        finite = torch.isfinite(a)
        assert torch.equal(finite, torch.isfinite(b))
        assert (a[finite] - b[finite]).abs().max() <= 1e-4


def test_sampled_instances_follow_the_basic_preset(small_set):
    table = DistanceTable(small_set / "table")
    b = sample_basic(table, batch=16, robots=5, tasks=40, rng=np.random.default_rng(0))
    assert b.shape == (16, 5, 40)
    assert ((b.deadline >= 36) & (b.deadline <= 540)).all()
    assert ((b.capacity >= 1) & (b.capacity <= 2)).all()
    assert ((b.workload >= 10) & (b.workload <= 15)).all()
    cells = torch.cat([b.robot_cell, b.task_cell], 1)
    for inst in cells:
        assert len({tuple(c.tolist()) for c in inst}) == 45, "distinct cells"
    # gathered distances are the table's
    i, j = table.index[tuple(b.robot_cell[3, 2].tolist())], table.index[tuple(b.task_cell[3, 7].tolist())]
    assert b.robot_task[3, 2, 7].item() == pytest.approx(float(table.dist[i, j]))


def test_torch_env_reproduces_the_rust_simulator(small_set, run):
    files = instance_files(small_set / "full")
    env = rollout(Env(load_instances(files)), edf_choice)
    for b, path in enumerate(files):
        schedule = json.loads(run("solve", "--policy", "edf", path))
        inst = json.loads(path.read_text())
        task_index = {t["id"]: i for i, t in enumerate(inst["tasks"])}
        for r, plan in enumerate(schedule["robots"]):
            tasks = [task_index[v["task"]] for v in plan["visits"]]
            ours = sorted((int(env.order[b, t]), t) for t in range(len(task_index)) if env.robot_of[b, t] == r)
            assert [t for _, t in ours] == tasks, f"{path.name}, robot {r}: task order"
            for v, t in zip(plan["visits"], tasks):
                assert env.finish[b, t].item() == pytest.approx(v["finish"], abs=1e-9)
        assert env.success()[b].sum().item() == schedule["success"]
        assert env.reward()[b].item() == pytest.approx(schedule["reward"], abs=1e-9)


def test_payload_instances_have_typed_robots_and_run_in_the_env(small_set):
    from mrta_train.data import sample_payload

    table = DistanceTable(small_set / "table")
    b = sample_payload(table, batch=8, robots=15, tasks=40, rng=np.random.default_rng(1))
    assert b.capacity.shape == (8, 15, 6)
    assert (b.capacity[..., :2] >= 1).all(), "every robot carries both basic types"
    specific = (b.capacity[..., 2:] > 0).sum(-1)
    assert (specific == 1).all(), "exactly one specific type each"
    per_type = (b.capacity[..., 2:] > 0).sum(1)
    assert ((per_type >= 2) & (per_type <= 6)).all()
    assert ((b.payload < 2).sum(-1) == 10).all(), "a quarter of the tasks are basic"
    env = rollout(Env(b), edf_choice)
    # every task is compatible with some robot, so every task gets done
    assert (env.robot_of >= 0).all()
    assert (env.cap.gather(1, env.robot_of[:, None, :]) > 0).all(), "only equipped robots serve"
