"""The E2AN model: the attention shortcut, masks, equivariance, and ONNX parity."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from torch.nn import functional as F

from mrta_train.export import OnnxModel, dummy_inputs, edges_path, export_onnx
from mrta_train.model import E2AN, RelationalAttention


def test_edge_term_shortcut_equals_the_literal_formula():
    torch.manual_seed(0)
    att = RelationalAttention(hidden=32, edge_dim=8, heads=4)
    h_recv, h_send, e = torch.randn(2, 5, 32), torch.randn(2, 3, 32), torch.randn(2, 3, 5, 8)  # e sender-major
    got = att.scores(h_recv, h_send, att.edge_scores(e.transpose(1, 2)))  # [B, H, Rv, S]
    assert torch.allclose(got, att.literal_scores(h_recv, h_send, e).permute(0, 3, 2, 1), atol=1e-5)


@pytest.mark.parametrize(
    "encoder,decoder",
    [("e2hgat", "attention"), ("ffe", "attention"), ("e2hgat", "ffd"), ("capam", "attention"), ("cam", "attention")],
)
def test_logits_are_masked_and_finite_elsewhere(encoder, decoder):
    torch.manual_seed(1)
    model = E2AN(robot_in=10, task_in=6, hidden=32, heads=4, edge_dim=8, encoder=encoder, decoder=decoder)
    inputs = dummy_inputs(model, batch=3, robots=4, tasks=9)
    logits = model(*inputs)
    mask = inputs[4]
    assert logits.shape == (3, 9)
    assert torch.isinf(logits[~mask]).all() and (logits[~mask] < 0).all()
    assert torch.isfinite(logits[mask]).all()
    if decoder == "attention":
        assert logits[mask].abs().max() <= 10.0, "tanh clipping at 10"


@pytest.mark.parametrize("encoder", ["e2hgat", "capam", "cam"])
def test_permuting_tasks_permutes_logits(encoder):
    torch.manual_seed(2)
    model = E2AN(robot_in=10, task_in=6, hidden=32, heads=4, edge_dim=8, encoder=encoder).eval()
    rx, tx, ex, em, am, r = dummy_inputs(model, batch=2, robots=3, tasks=7)
    perm = torch.randperm(7)
    a = model(rx, tx, ex, em, am, r)
    b = model(rx, tx[:, perm], ex[:, :, perm], em[:, :, perm], am[:, perm], r)
    assert torch.allclose(a[:, perm], b, atol=1e-5)


@pytest.mark.parametrize(
    "encoder,decoder",
    [("e2hgat", "attention"), ("ffe", "attention"), ("e2hgat", "ffd"), ("capam", "attention"), ("cam", "attention")],
)
def test_onnx_export_matches_pytorch_up_to_100_robots_and_1000_tasks(tmp_path, encoder, decoder):
    torch.manual_seed(3)
    model = E2AN(robot_in=10, task_in=6, encoder=encoder, decoder=decoder).eval()
    path = tmp_path / "m.onnx"
    written = export_onnx(model, path)
    assert edges_path(path).exists() == (encoder == "e2hgat") == (len(written) == 2)
    for graph in map(onnx.load, written):
        constants = {i.name for i in graph.graph.initializer}
        computed = [n.name for n in graph.graph.node if n.op_type == "Reshape" and n.input[1] not in constants]
        assert computed == [], f"Reshape targets computed at run time: {computed}"
    onnx_model = OnnxModel(path)
    sizes = [(1, 1, 1), (4, 7, 100), (2, 14, 200)] + ([(1, 100, 1000)] if decoder == "attention" else [])
    for batch, robots, tasks in sizes:
        inputs = dummy_inputs(model, batch, robots, tasks, seed=robots)
        with torch.no_grad():
            want = model(*inputs).numpy()
        got = onnx_model(*inputs).numpy()
        finite = np.isfinite(want)
        assert np.array_equal(finite, np.isfinite(got)), (batch, robots, tasks)
        assert np.abs(want[finite] - got[finite]).max() <= 1e-4, (batch, robots, tasks)


def test_pending_tasks_first_with_their_edge_columns_only_gives_the_same_logits(tmp_path):
    """What the Rust policy does: order the tasks with edges first and pass only their columns."""
    torch.manual_seed(6)
    model = E2AN(robot_in=10, task_in=6, hidden=32, heads=4, edge_dim=8).eval()
    robot_x, task_x, edge_x, edge_mask, action_mask, robot = dummy_inputs(model, 1, 5, 12, seed=6)
    done = torch.tensor([1, 4, 5, 9, 10])  # tasks no longer pending: no edges, not valid
    edge_mask[:, :, done] = False
    edge_x[:, :, done] = 0
    action_mask[:, done] = False
    order = torch.tensor([t for t in range(12) if t not in done.tolist()] + done.tolist())
    P = 12 - len(done)
    with torch.no_grad():
        dense = model(robot_x, task_x, edge_x, edge_mask, action_mask, robot)
        packed = model(
            robot_x, task_x[:, order], edge_x[:, :, order[:P]], edge_mask[:, :, order[:P]], action_mask[:, order], robot
        )
    back = torch.empty_like(packed)
    back[:, order] = packed
    finite = torch.isfinite(dense)
    assert torch.equal(finite, torch.isfinite(back))
    assert torch.allclose(dense[finite], back[finite], atol=1e-5)
    path = tmp_path / "m.onnx"
    export_onnx(model, path)
    got = OnnxModel(path)(
        robot_x, task_x[:, order], edge_x[:, :, order[:P]], edge_mask[:, :, order[:P]], action_mask[:, order], robot
    )
    assert np.abs(got.numpy()[torch.isfinite(packed).numpy()] - packed[torch.isfinite(packed)].numpy()).max() <= 1e-4


def test_edge_graph_on_a_few_rows_equals_those_rows_of_the_whole(tmp_path):
    """What the Rust policy relies on: the edge terms of a robot row depend on that row alone."""
    torch.manual_seed(4)
    model = E2AN(robot_in=10, task_in=6).eval()
    path = tmp_path / "m.onnx"
    export_onnx(model, path)
    edges = ort.InferenceSession(str(edges_path(path)), providers=["CPUExecutionProvider"])
    names = [o.name for o in edges.get_outputs()]
    assert names == [
        "scores_tr_0",
        "weight_tr_0",
        "scores_rt_0",
        "weight_rt_0",
        "scores_tr_1",
        "weight_tr_1",
        "scores_rt_1",
        "weight_rt_1",
    ]
    edge_x = dummy_inputs(model, 1, 9, 50)[2].numpy()
    whole = edges.run(names, {"edge_x": edge_x})
    rows = edges.run(names, {"edge_x": edge_x[:, [2, 7]]})
    for name, w, r in zip(names, whole, rows):
        robot_axis = 2 if "_rt_" in name else 3
        assert w.shape[robot_axis] == 9 and w.shape[1] == (8 if name.startswith("scores") else 1), name
        assert np.abs(r - np.take(w, [2, 7], axis=robot_axis)).max() <= 1e-6, name


def literal_layer(layer, h_r, h_t, e, mask):
    """E2HGATLayer as the paper writes it (eq. 17-23), with no caching or layout tricks: the
    reference the split edge/node computation must equal."""
    outs = []
    for kind, (h, h_send, m) in enumerate([(h_t, h_r, mask), (h_r, h_t, mask.transpose(1, 2))]):
        ee = layer.enhanced_edges(e, kind)
        ee, ew = (ee, e) if kind == 0 else (ee.transpose(1, 2), e.transpose(1, 2))  # sender-major
        att = layer.att[kind]
        s = att.literal_scores(h, h_send, ee).masked_fill(~m[..., None], -1e9)  # [B, S, Rv, H]
        alpha = torch.softmax(s, 1) * m[..., None]
        v = att.w_v(h_send).unflatten(-1, (att.heads, att.dh))
        conv = att.w_o(torch.einsum("bsrh,bshd->brhd", alpha, v).flatten(2))
        w = torch.sigmoid(layer.dist[kind](ew)).squeeze(-1) * m  # [B, S, Rv]
        aux = torch.einsum("bsr,bsd->brd", w, h_send) / w.sum(1)[..., None].clamp(min=1e-9)
        z = torch.sigmoid(layer.update[kind](conv))
        outs.append(layer.norm[kind](torch.nn.functional.elu(z * conv + (1 - z) * (h + layer.proj[kind](aux)))))
    return outs[1], outs[0]


def test_split_encoder_equals_the_literal_layers():
    torch.manual_seed(5)
    model = E2AN(robot_in=10, task_in=6, hidden=32, heads=4, edge_dim=8).eval()
    robot_x, task_x, edge_x, edge_mask, _, _ = dummy_inputs(model, 2, 4, 9, seed=5)
    edge_mask[0, :, 3] = False  # a task no robot reaches
    enc = model.encoder
    with torch.no_grad():
        got_r, got_t = enc(robot_x, task_x, edge_x, edge_mask)
        m = edge_mask.float()[..., None]
        h_r = F.leaky_relu(enc.proj_r(robot_x), 0.2) + enc.pre_r((edge_x * m).sum(2) / m.sum(2).clamp(min=1e-9))
        h_t = F.leaky_relu(enc.proj_t(task_x), 0.2) + enc.pre_t((edge_x * m).sum(1) / m.sum(1).clamp(min=1e-9))
        for layer in enc.layers:
            h_r, h_t = literal_layer(layer, h_r, h_t, edge_x, edge_mask)
    assert torch.allclose(got_r, h_r, atol=1e-5) and torch.allclose(got_t, h_t, atol=1e-5)


@pytest.mark.parametrize("encoder", ["capam", "cam"])
def test_the_learned_baselines_see_straight_lines_not_paths(encoder):
    """CapAM and CAM read task positions (Euclidean), never the grid-path edge attributes."""
    torch.manual_seed(8)
    model = E2AN(robot_in=10, task_in=6, hidden=32, heads=4, edge_dim=8, encoder=encoder).eval()
    rx, tx, ex, em, am, r = dummy_inputs(model, batch=2, robots=3, tasks=11)
    with torch.no_grad():
        a = model(rx, tx, ex, em, am, r)
        b = model(rx, tx, torch.rand_like(ex), em, am, r)
        moved = tx.clone()
        moved[:, 3, :2] += 0.3  # one task elsewhere changes the others' embeddings
        c = model(rx, moved, ex, em, am, r)
    assert torch.equal(a, b)
    finite = torch.isfinite(a)
    assert not torch.allclose(a[finite], c[finite])
