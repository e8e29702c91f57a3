"""ONNX export of a policy, model cards, and golden vectors for the Rust side.

A model NAME is exported as up to two graphs, so that a server can cache what depends on the
edges alone (docs/graph-features.md, "Model graphs"):
- `NAME.edges.onnx`: edge_x [B, R, T, 4] -> every encoder layer's edge scores and residual
  weights (`scores_tr_0`, `weight_tr_0`, `scores_rt_0`, ...), `*_rt_*` as [B, C, R, T] and
  `*_tr_*` as [B, C, T, R]; robot r's slice depends on row r of edge_x alone, so it runs only
  for the robot rows whose edges changed.
- `NAME.onnx`: the node graph, the features plus those tensors -> masked task logits.
An encoder that ignores edges (FFE) has K = 0 and no edge graph. Batch, robots and tasks are
dynamic axes; every Reshape takes a constant target all the same (`static_reshapes`). `NAME.json` is the model card and `NAME.pt` the PyTorch weights (state dict and
architecture only, for the Python-side evaluation and benchmark).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn

from .data import load_instances
from .env import Env, edf_choice
from .features import SPEC_VERSION, build, robot_feature_count
from .model import E2AN

INPUTS = ["robot_x", "task_x", "edge_x", "edge_mask", "action_mask", "robot"]
OUTPUTS = ["logits"]
OPSET = 17
AXES = {
    "robot_x": {0: "batch", 1: "robots"},
    "task_x": {0: "batch", 1: "tasks"},
    "edge_x": {0: "batch", 1: "robots", 2: "edge_tasks"},
    "edge_mask": {0: "batch", 1: "robots", 2: "edge_tasks"},
    "action_mask": {0: "batch", 1: "tasks"},
    "robot": {0: "batch"},
    "logits": {0: "batch", 1: "tasks"},
}


def term_axes(name: str) -> dict[int, str]:
    """Dynamic axes of an edge-term tensor by its orientation."""
    if "_rt_" in name:
        return {0: "batch", 2: "robots", 3: "edge_tasks"}
    return {0: "batch", 2: "edge_tasks", 3: "robots"}


def dummy_inputs(model: E2AN, batch=2, robots=3, tasks=5, seed=0, edge_tasks=None):
    """Random but well-formed inputs: every robot joined to a random subset of tasks, the
    decision robot with at least one valid task. With `edge_tasks` = P < tasks, the edge
    tensors cover the first P tasks only (the rest have no edges)."""
    g = torch.Generator().manual_seed(seed)
    c = model.config
    P = tasks if edge_tasks is None else edge_tasks
    robot_x = torch.rand(batch, robots, c["robot_in"], generator=g)
    task_x = torch.rand(batch, tasks, c["task_in"], generator=g)
    edge_mask = torch.rand(batch, robots, P, generator=g) < 0.7
    edge_x = torch.rand(batch, robots, P, c["edge_in"], generator=g) * edge_mask[..., None]
    robot = torch.randint(0, robots, (batch,), generator=g)
    action_mask = torch.zeros(batch, tasks, dtype=torch.bool)
    action_mask[:, :P] = edge_mask[torch.arange(batch), robot]
    action_mask[:, 0] = True
    return robot_x, task_x, edge_x, edge_mask, action_mask, robot


class _EdgeGraph(nn.Module):
    def __init__(self, model: E2AN):
        super().__init__()
        self.model = model

    def forward(self, edge_x):
        return tuple(self.model.edge_terms(edge_x).values())


class _NodeGraph(nn.Module):
    def __init__(self, model: E2AN, term_names: list[str]):
        super().__init__()
        self.model, self.term_names = model, term_names

    def forward(self, robot_x, task_x, edge_x, edge_mask, action_mask, robot, *terms):
        return self.model(robot_x, task_x, edge_x, edge_mask, action_mask, robot, dict(zip(self.term_names, terms)))


def edges_path(path: str | Path) -> Path:
    """NAME.onnx -> NAME.edges.onnx."""
    return Path(path).with_suffix(".edges.onnx")


# Unrelated sizes (batch, robots, tasks, edge tasks) at which `static_reshapes` watches the graph run:
# no axis is 1 and no two axes are equal, so a dimension that follows an input's never looks constant.
WATCH_SIZES = [(2, 3, 11, 5), (3, 5, 13, 7), (5, 2, 7, 3)]


def _feeds(model: E2AN, batch: int, robots: int, tasks: int, edge_tasks: int) -> dict[str, np.ndarray]:
    """Every input of either graph, by name, for `dummy_inputs` of that size."""
    x = dummy_inputs(model, batch, robots, tasks, edge_tasks=edge_tasks)
    with torch.no_grad():
        terms = model.edge_terms(x[2])
    return dict(zip(INPUTS, (v.numpy() for v in x))) | {k: v.numpy() for k, v in terms.items()}


def static_reshapes(path: Path, model: E2AN) -> int:
    """Rewrites the graph at `path` so that every Reshape takes a constant target, and drops the
    Shape, Gather, Unsqueeze and Concat chains that computed them at run time (a third of the
    nodes left after onnxruntime's optimiser, 8% of a 7/100 decision; docs/BENCHMARKS.md).

    The exporter builds each target from the input's run-time shape because the axes are
    dynamic. The targets are read off the graph running at `WATCH_SIZES`: a dimension equal at
    every size is a constant, one equal to the same dimension of the Reshape's input is 0
    (ONNX: keep the input's), and at most one other is -1 (inferred). A Reshape that fits none
    is left as it was. Returns how many were made constant."""
    import onnxruntime as ort

    graph = onnx.load(str(path))
    reshapes = [n for n in graph.graph.node if n.op_type == "Reshape"]
    watched = onnx.ModelProto()
    watched.CopyFrom(graph)
    known = {o.name for o in watched.graph.output}
    names = sorted({t for n in reshapes for t in (n.input[0], n.output[0])} - known)
    watched.graph.output.extend(onnx.helper.make_empty_tensor_value_info(t) for t in names)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    session = ort.InferenceSession(watched.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    wanted = [o.name for o in session.get_outputs()]
    runs = []
    for size in WATCH_SIZES:
        feeds = _feeds(model, *size)
        values = session.run(wanted, {i.name: feeds[i.name] for i in session.get_inputs()})
        runs.append({n: v.shape for n, v in zip(wanted, values)})
    made = 0
    for node in reshapes:
        ins, outs = [r[node.input[0]] for r in runs], [r[node.output[0]] for r in runs]
        target = []
        for k in range(len(outs[0])):
            seen = {o[k] for o in outs}
            if len(seen) == 1:
                target.append(seen.pop())
            elif all(k < len(i) and i[k] == o[k] for i, o in zip(ins, outs)):
                target.append(0)
            else:
                target.append(-1)
        if target.count(-1) > 1 or any(a.name == "allowzero" and a.i for a in node.attribute):
            continue
        name = f"{node.output[0]}/target"
        graph.graph.initializer.append(numpy_helper.from_array(np.array(target, np.int64), name))
        node.input[1] = name
        made += 1
    _drop_unused(graph.graph)
    onnx.save(graph, str(path))
    return made


def _drop_unused(g: onnx.GraphProto) -> None:
    """Removes the nodes and initializers nothing reads any more."""
    while True:
        read = {i for n in g.node for i in n.input} | {o.name for o in g.output}
        kept = [n for n in g.node if any(o in read for o in n.output)]
        if len(kept) == len(g.node):
            break
        del g.node[:]
        g.node.extend(kept)
    read = {i for n in g.node for i in n.input}
    kept = [i for i in g.initializer if i.name in read]
    del g.initializer[:]
    g.initializer.extend(kept)


def _export(module: nn.Module, args: tuple, path: Path, inputs: list[str], outputs: list[str]) -> None:
    with torch.no_grad():
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=inputs,
            output_names=outputs,
            dynamic_axes={n: AXES.get(n) or term_axes(n) for n in inputs + outputs},
            opset_version=OPSET,
            dynamo=False,
        )


def export_onnx(model: E2AN, path: str | Path) -> list[Path]:
    """Writes the node graph to `path` and, when the encoder uses edges, the edge graph
    beside it; returns the files written."""
    model.eval()
    x = dummy_inputs(model, edge_tasks=3)  # fewer edge tasks than tasks, so both axes stay dynamic
    with torch.no_grad():
        terms = model.edge_terms(x[2])
    if not terms:
        _export(model, x, Path(path), INPUTS, OUTPUTS)
        written = [Path(path)]
    else:
        names = list(terms)
        _export(_EdgeGraph(model), (x[2],), edges_path(path), ["edge_x"], names)
        _export(_NodeGraph(model, names), (*x, *terms.values()), Path(path), INPUTS + names, OUTPUTS)
        written = [edges_path(path), Path(path)]
    for graph in written:
        static_reshapes(graph, model)
    return written


class OnnxModel:
    """An exported model (one or two graphs) behind the same call as E2AN (inputs in, logits
    out), run by onnxruntime: evaluating it here is the Python side of the Rust parity check."""

    def __init__(self, path: str | Path, threads: int = 1):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        self.nodes = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        e = edges_path(path)
        self.edges = ort.InferenceSession(str(e), opts, providers=["CPUExecutionProvider"]) if e.exists() else None
        self.inputs = [i.name for i in self.nodes.get_inputs()]

    def eval(self):
        return self

    def __call__(self, robot_x, task_x, edge_x, edge_mask, action_mask, robot):
        feeds = {
            "robot_x": robot_x.numpy(),
            "task_x": task_x.numpy(),
            "edge_x": edge_x.numpy(),
            "edge_mask": edge_mask.numpy(),
            "action_mask": action_mask.numpy(),
            "robot": robot.numpy(),
        }
        if self.edges is not None:
            names = [o.name for o in self.edges.get_outputs()]
            feeds.update(zip(names, self.edges.run(names, {"edge_x": feeds["edge_x"]})))
        return torch.from_numpy(self.nodes.run(None, {n: feeds[n] for n in self.inputs})[0])


def save_weights(model: E2AN, path: str | Path) -> Path:
    """NAME.pt beside NAME.onnx: the state dict and the architecture, nothing else."""
    out = Path(path).with_suffix(".pt")
    torch.save({"model_config": model.config, "model": model.state_dict()}, out)
    return out


def load_weights(path: str | Path) -> E2AN:
    """A model in eval mode from NAME.pt (`save_weights`) or a trainer checkpoint (best.pt);
    both are files this package wrote, so the full unpickler is fine."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    model = E2AN(**ck["model_config"])
    model.load_state_dict(ck["model"])
    return model.eval()


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_card(onnx_path: str | Path, model: E2AN, **facts) -> Path:
    """The model card beside the ONNX file: feature spec version, architecture, and whatever
    the trainer knows (config, data, epochs, validation success)."""
    with torch.no_grad():
        terms = list(model.edge_terms(dummy_inputs(model)[2]))
    card = {
        "name": Path(onnx_path).stem,
        "file": Path(onnx_path).name,
        "feature_spec_version": SPEC_VERSION,
        "payload_types": model.config["robot_in"] - robot_feature_count(0),
        "inputs": INPUTS + terms,
        "outputs": OUTPUTS,
        "edge_graph": edges_path(onnx_path).name if terms else None,
        "edge_terms": terms,
        "opset": OPSET,
        "architecture": model.config,
        "commit": git_commit(),  # the exporter's; `trained_from_commit` is the trainer's
        **facts,
    }
    out = Path(onnx_path).with_suffix(".json")
    out.write_text(json.dumps(card, indent=2) + "\n")
    return out


def write_golden(model: E2AN, instance_files: list[Path], out_dir: Path, steps=(0, 5, 20)) -> Path:
    """Golden vectors for the Rust side: for a few decision states of a few instances (reached
    by replaying EDF), the features this module builds and the logits the model gives. The
    instances (with distances) are copied beside `golden.json`, so the Rust test can replay the
    same history, build its own features and compare both."""
    out_dir.mkdir(parents=True, exist_ok=True)
    model.eval()
    cases = []
    for path in instance_files:
        # copies named by their set, each pointing at a copy of its own map
        inst = json.loads(path.read_text())
        name, map_name = f"{path.parent.name}-{path.name}", f"{path.parent.name}.map"
        (out_dir / map_name).write_text((path.parent / inst["map"]).read_text())
        inst["map"] = map_name
        (out_dir / name).write_text(json.dumps(inst))
        env = Env(load_instances([out_dir / name]))
        history = []
        for step in range(max(steps) + 1):
            robot, mask, done = env.decision()
            if done.all():
                break
            if step in steps:
                f = build(env, robot, mask)
                with torch.no_grad():
                    logits = model(f.robot_x, f.task_x, f.edge_x, f.edge_mask, f.action_mask, f.robot)
                cases.append(
                    {
                        "instance": name,
                        "history": list(history),
                        "robot": int(robot[0]),
                        "robot_x": f.robot_x[0].tolist(),
                        "task_x": f.task_x[0].tolist(),
                        "edge_x": f.edge_x[0].tolist(),
                        "edge_mask": f.edge_mask[0].tolist(),
                        "action_mask": f.action_mask[0].tolist(),
                        "logits": [None if not np.isfinite(v) else v for v in logits[0].tolist()],
                    }
                )
            task = edf_choice(env, robot, mask)
            history.append([int(robot[0]), int(task[0])])
            env.step(robot, task, done)
    golden = out_dir / "golden.json"
    golden.write_text(json.dumps({"feature_spec_version": SPEC_VERSION, "cases": cases}) + "\n")
    return golden


def curve(log: Path) -> dict:
    """The training run's learning curve for the card, from its log.csv when it has one: per
    epoch (a DAgger round), the phase, the loss, the agreement with the teacher and each
    validation set's mean success."""
    if not log.exists():
        return {}
    keep = ("epoch", "phase", "loss", "agreement", "states")
    rows = []
    for row in csv.DictReader(log.open()):
        picked = {k: v for k, v in row.items() if k in keep or k.endswith("_mean")}
        rows.append({k: v if k == "phase" else round(float(v), 4) for k, v in picked.items() if v != ""})
    return {"curve": rows}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="Export a trained checkpoint to ONNX with its model card.")
    ap.add_argument("checkpoint", help="a checkpoint written by mrta-train (best.pt)")
    ap.add_argument("--out", required=True, help="the .onnx file to write (its card goes beside it)")
    ap.add_argument("--golden", nargs="*", default=[], help="instance files to write golden vectors from")
    ap.add_argument("--trained-from", help="the commit the checkpoint was trained from, when its card lacks it")
    ap.add_argument("--golden-dir", help="where the golden vectors go (default: OUT without .onnx + -golden)")
    args = ap.parse_args(argv)
    ck = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    model = load_weights(args.checkpoint)
    files = export_onnx(model, args.out)
    facts = dict(ck.get("card", {}))
    facts.update(curve(Path(args.checkpoint).parent / "log.csv"))
    if args.trained_from:
        facts.setdefault("trained_from_commit", args.trained_from)
    files += [write_card(args.out, model, **facts), save_weights(model, args.out)]
    print("wrote " + ", ".join(map(str, files)))
    if args.golden:
        out_dir = Path(args.golden_dir or str(Path(args.out).with_suffix("")) + "-golden")
        print(f"wrote {write_golden(model, [Path(p) for p in args.golden], out_dir)}")


if __name__ == "__main__":
    main()
