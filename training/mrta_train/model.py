"""The E2AN policy: an E2HGAT encoder over the robot/task graph and an attention decoder with a
pointer (the paper's eq. 15-25), plus the FFE and FFD ablations (eq. 27).

Dense tensors throughout ([batch, robots, tasks, ...] with masks) and no scatter ops, so the
ONNX export is a plain graph. Edge types: 0 = robot->task (tasks attend over robots),
1 = task->robot (robots attend over tasks); both carry the same edge attributes.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

NEG = -1e9  # masked attention score inside the encoder (finite: no NaN for isolated nodes)


def mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.LeakyReLU(0.2), nn.Linear(h, o))


def masked_mean(x: torch.Tensor, w: torch.Tensor, dim: int) -> torch.Tensor:
    """Weighted mean of x over `dim` with weights w (x: [..., N, ..., D], w broadcast)."""
    return (x * w).sum(dim) / w.sum(dim).clamp(min=1e-9)


def pad_tasks(x: torch.Tensor, tasks: int) -> torch.Tensor:
    """[B, P, D] -> [B, tasks, D] with zero rows for the tasks P.. that have no edges."""
    return F.pad(x, (0, 0, 0, tasks - x.shape[1]))


class RelationalAttention(nn.Module):
    """Eq. 19-20 for one edge type: receivers i attend over senders j with
    score_ij = LeakyReLU(a^T [W_q h_i || W_k h_j || W_e e~_ij]) per head.

    a^T [...] is linear, so per head it splits into a_q.(W_q h_i) + a_k.(W_k h_j) + a_e.(W_e e~_ij),
    and the edge part is e~_ij . (W_e^T a_e): a [edge_dim, heads] matrix, never materialising
    W_e e~ for every edge. That edge part depends on the edges alone, so it is computed apart
    (`edge_scores`) and cached between decisions. `literal_scores` computes the formula as
    written, for the test.

    Scores are laid out head-major and receiver-major, [B, H, receivers, senders], so the
    softmax runs over the last axis and the messages are one batched matmul.
    """

    def __init__(self, hidden: int, edge_dim: int, heads: int):
        super().__init__()
        self.heads, self.dh = heads, hidden // heads
        self.w_q = nn.Linear(hidden, hidden, bias=False)
        self.w_k = nn.Linear(hidden, hidden, bias=False)
        self.w_v = nn.Linear(hidden, hidden, bias=False)
        self.w_e = nn.Linear(edge_dim, hidden, bias=False)
        self.a = nn.Parameter(torch.randn(heads, 3 * self.dh) / math.sqrt(3 * self.dh))
        self.w_o = nn.Linear(hidden, hidden)

    def heads_first(self, x: torch.Tensor) -> torch.Tensor:
        """[B, N, H * dh] -> [B, H, N, dh]."""
        return x.unflatten(-1, (self.heads, self.dh)).transpose(1, 2)

    def edge_scores(self, e: torch.Tensor) -> torch.Tensor:
        """a_e.(W_e e~) per head: [B, H, R, T] from enhanced edges e [B, R, T, edge_dim]."""
        a_e = self.a[:, 2 * self.dh :]
        m_e = torch.einsum("hdi,hd->hi", self.w_e.weight.view(self.heads, self.dh, -1), a_e)  # [H, edge_dim]
        return torch.einsum("brti,hi->bhrt", e, m_e)

    def scores(self, h_recv: torch.Tensor, h_send: torch.Tensor, s_e: torch.Tensor) -> torch.Tensor:
        """[B, H, Rv, S] from receiver and sender embeddings and the edge part s_e [B, H, Rv, S]."""
        a_q, a_k = self.a[:, : self.dh], self.a[:, self.dh : 2 * self.dh]
        s_q = (self.heads_first(self.w_q(h_recv)) * a_q[:, None]).sum(-1)  # [B, H, Rv]
        s_k = (self.heads_first(self.w_k(h_send)) * a_k[:, None]).sum(-1)  # [B, H, S]
        return F.leaky_relu(s_q[..., None] + s_k[..., None, :] + s_e, 0.2)

    def literal_scores(self, h_recv, h_send, e) -> torch.Tensor:
        """The formula as written, sender-major: [B, S, Rv, H] for e [B, S, Rv, edge_dim]."""
        S, Rv = h_send.shape[1], h_recv.shape[1]
        split = lambda x: x.unflatten(-1, (self.heads, self.dh))
        q = split(self.w_q(h_recv))[:, None].expand(-1, S, -1, -1, -1)
        k = split(self.w_k(h_send))[:, :, None].expand(-1, -1, Rv, -1, -1)
        cat = torch.cat([q, k, split(self.w_e(e))], -1)  # [B, S, Rv, H, 3 dh]
        return F.leaky_relu((cat * self.a).sum(-1), 0.2)

    def forward(self, h_recv, h_send, s_e, bias, has_sender, receivers: int) -> torch.Tensor:
        """bias: [B, 1, Rv, S], 0 on edges and NEG elsewhere; has_sender: [B, 1, Rv, 1], 1 where
        the receiver has any edge (a receiver with none gets the zero message). Receivers
        Rv.. (up to `receivers`) have no edges at all and get the zero message too."""
        alpha = torch.softmax(self.scores(h_recv, h_send, s_e) + bias, dim=-1)
        out = (alpha @ self.heads_first(self.w_v(h_send))) * has_sender  # [B, H, Rv, dh]
        return self.w_o(pad_tasks(out.transpose(1, 2).flatten(2), receivers))


class E2HGATLayer(nn.Module):
    """One encoder layer: edge enhancement (eq. 17-18), relational attention both ways
    (eq. 19-20), the dual-path residual (eq. 21) and gated fusion (eq. 22-23).

    Edge type 0 is robot->task (tasks receive), 1 is task->robot (robots receive). What depends
    on the edges alone (`edge_terms`: the attention edge scores and the residual weights) is
    kept apart from what depends on the nodes (`forward`), so it can be cached per edge."""

    def __init__(self, hidden: int, edge_in: int, edge_dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.enc = mlp(edge_in, edge_dim, edge_dim)
        self.norm_e = nn.LayerNorm(edge_dim)
        self.type_emb = nn.Embedding(2, edge_dim)
        self.gate = nn.Linear(edge_dim + edge_in, edge_dim)
        self.att = nn.ModuleList([RelationalAttention(hidden, edge_dim, heads) for _ in range(2)])
        self.dist = nn.ModuleList([mlp(edge_in, edge_dim, 1) for _ in range(2)])
        self.proj = nn.ModuleList([mlp(hidden, hidden, hidden) for _ in range(2)])
        self.update = nn.ModuleList([nn.Linear(hidden, hidden) for _ in range(2)])
        self.norm = nn.ModuleList([nn.LayerNorm(hidden) for _ in range(2)])

    def enhanced_edges(self, e: torch.Tensor, kind: int) -> torch.Tensor:
        e1 = self.norm_e(self.enc(e)) + self.type_emb.weight[kind]
        return torch.sigmoid(self.gate(torch.cat([e1, e], -1))) * e1

    def edge_terms(self, e: torch.Tensor) -> dict[str, torch.Tensor]:
        """From raw edges e [B, R, T, edge_in], per edge type, in the orientation its receivers
        read: the H attention edge scores and the residual weight sigmoid(MLP_dist(e)).
        `_tr` tensors are [B, C, T, R] (type 0, tasks receive), `_rt` ones [B, C, R, T]."""
        w = [torch.sigmoid(self.dist[k](e)).permute(0, 3, 1, 2) for k in range(2)]  # [B, 1, R, T]
        return {
            "scores_tr": self.att[0].edge_scores(self.enhanced_edges(e, 0)).transpose(2, 3),
            "weight_tr": w[0].transpose(2, 3),
            "scores_rt": self.att[1].edge_scores(self.enhanced_edges(e, 1)),
            "weight_rt": w[1],
        }

    def forward(self, h_r, h_t, terms: dict[str, torch.Tensor], g: EdgeMasks):
        """terms: this layer's `edge_terms`, over the first P tasks (see `E2HGAT.forward`)."""
        T = h_t.shape[1]
        h_te = h_t[:, : g.m_rt.shape[2]]  # the tasks that may have edges
        conv_t = self.att[0](h_te, h_r, terms["scores_tr"], g.bias_tr, g.has_t, T)
        conv_r = self.att[1](h_r, h_te, terms["scores_rt"], g.bias_rt, g.has_r, h_r.shape[1])
        # eq. 21: aux = MLP_proj(weighted mean of the neighbours)
        w_tr = terms["weight_tr"].squeeze(1) * g.m_tr  # [B, P, R]
        w_rt = terms["weight_rt"].squeeze(1) * g.m_rt  # [B, R, P]
        aux_t = pad_tasks((w_tr @ h_r) / w_tr.sum(-1, keepdim=True).clamp(min=1e-9), T)
        aux_r = (w_rt @ h_te) / w_rt.sum(-1, keepdim=True).clamp(min=1e-9)
        return self.fuse(1, h_r, conv_r, aux_r), self.fuse(0, h_t, conv_t, aux_t)

    def fuse(self, kind: int, h, h_conv, aux) -> torch.Tensor:
        z = torch.sigmoid(self.update[kind](h_conv))
        return self.norm[kind](F.elu(z * h_conv + (1 - z) * (h + self.proj[kind](aux))))


class EdgeMasks:
    """The edge mask in the forms the layers use, made once per forward: float masks and
    additive attention biases in both orientations, and which nodes have any edge."""

    def __init__(self, edge_mask: torch.Tensor, dtype: torch.dtype):
        self.m_rt = edge_mask.to(dtype)  # [B, R, T]
        self.m_tr = self.m_rt.transpose(1, 2)
        self.bias_rt = ((1 - self.m_rt) * NEG)[:, None]
        self.bias_tr = ((1 - self.m_tr) * NEG)[:, None]
        self.has_r = self.m_rt.amax(-1)[:, None, :, None]  # [B, 1, R, 1]
        self.has_t = self.m_tr.amax(-1)[:, None, :, None]  # [B, 1, T, 1]


class E2HGAT(nn.Module):
    def __init__(self, robot_in, task_in, edge_in, hidden, heads, layers, edge_dim):
        super().__init__()
        self.proj_r = nn.Linear(robot_in, hidden)
        self.proj_t = nn.Linear(task_in, hidden)
        self.pre_r = mlp(edge_in, hidden, hidden)
        self.pre_t = mlp(edge_in, hidden, hidden)
        self.layers = nn.ModuleList([E2HGATLayer(hidden, edge_in, edge_dim, heads) for _ in range(layers)])

    def edge_terms(self, edge_x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Every layer's edge terms, named `{name}_{layer}`."""
        return {f"{k}_{i}": v for i, layer in enumerate(self.layers) for k, v in layer.edge_terms(edge_x).items()}

    def forward(self, robot_x, task_x, edge_x, edge_mask, terms=None):
        """terms: `edge_terms(edge_x)`, or None to compute them here.

        The edge tensors may cover only the first P tasks (edge_x [B, R, P, 4], P <= T): tasks
        P.. then have no edges. A caller that orders the pending tasks first passes only their
        columns, which gives the same embeddings as the whole masked tensors for less work."""
        if terms is None:
            terms = self.edge_terms(edge_x)
        m = edge_mask.to(edge_x.dtype)[..., None]
        # eq. 15: type-specific projections; eq. 16: spatial pre-injection
        h_r = F.leaky_relu(self.proj_r(robot_x), 0.2) + self.pre_r(masked_mean(edge_x, m, 2))
        pre_t = pad_tasks(masked_mean(edge_x, m, 1), task_x.shape[1])
        h_t = F.leaky_relu(self.proj_t(task_x), 0.2) + self.pre_t(pre_t)
        g = EdgeMasks(edge_mask, edge_x.dtype)
        for i, layer in enumerate(self.layers):
            mine = {k.rsplit("_", 1)[0]: v for k, v in terms.items() if k.endswith(f"_{i}")}
            h_r, h_t = layer(h_r, h_t, mine, g)
        return h_r, h_t


class FFE(nn.Module):
    """Ablation: per-type two-layer MLPs, no message passing."""

    def __init__(self, robot_in, task_in, hidden):
        super().__init__()
        self.r = mlp(robot_in, hidden, hidden)
        self.t = mlp(task_in, hidden, hidden)

    def edge_terms(self, edge_x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {}

    def forward(self, robot_x, task_x, edge_x, edge_mask, terms=None):
        return self.r(robot_x), self.t(task_x)


def euclidean(task_x: torch.Tensor) -> torch.Tensor:
    """[B, T, T] straight-line distances between tasks, in normalised map units: what the
    CapAM and CAM baselines see instead of grid paths."""
    pos = task_x[..., :2]
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    return (diff * diff).sum(-1).clamp(min=1e-12).sqrt()


class CapAM(nn.Module):
    """Learned baseline (Paul et al., capsule attention): graph capsule convolutions over a
    homogeneous graph of the pending tasks, weighted by Euclidean proximity; each layer stacks
    the Laplacian's powers 1..K applied to the features' statistical moments 1..P. Robots are
    embedded by an MLP (the decoder's context sees them as in E2AN)."""

    def __init__(self, robot_in, task_in, hidden, layers=2, orders=2, moments=2, scale=0.1):
        super().__init__()
        self.r = mlp(robot_in, hidden, hidden)
        self.t = nn.Linear(task_in, hidden)
        self.orders, self.moments, self.scale = orders, moments, scale
        self.mix = nn.ModuleList(nn.Linear((1 + orders * moments) * hidden, hidden) for _ in range(layers))
        self.norm = nn.ModuleList(nn.LayerNorm(hidden) for _ in range(layers))

    def edge_terms(self, edge_x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {}

    def forward(self, robot_x, task_x, edge_x, edge_mask, terms=None):
        pending = task_x[..., 4]
        eye = torch.eye(task_x.shape[1], dtype=task_x.dtype, device=task_x.device)
        w = torch.exp(-euclidean(task_x) / self.scale) * pending[:, :, None] * pending[:, None, :] * (1 - eye)
        inv = w.sum(-1).clamp(min=1e-6).rsqrt()
        # the symmetric normalised Laplacian I - D^-1/2 W D^-1/2
        lap = eye - inv[:, :, None] * w * inv[:, None, :]
        h = self.t(task_x)
        for mix, norm in zip(self.mix, self.norm):
            feats = [h]
            for p in range(1, self.moments + 1):
                x = h if p == 1 else h**p
                for _ in range(self.orders):
                    x = lap @ x
                    feats.append(x)
            h = norm(h + F.leaky_relu(mix(torch.cat(feats, -1))))
        return self.r(robot_x), h


class CAM(nn.Module):
    """Learned baseline (covariant compositional network): each task gathers its k nearest
    pending tasks by Euclidean distance, in distance order (so the features are covariant with
    the neighbourhood), with their relative positions; messages are summed and maxed over the
    neighbourhood. Robots are embedded by an MLP."""

    def __init__(self, robot_in, task_in, hidden, layers=2, k=8):
        super().__init__()
        self.r = mlp(robot_in, hidden, hidden)
        self.t = nn.Linear(task_in, hidden)
        self.k = k
        # the message MLP's first layer on [h_i || h_j || geometry], split by its inputs so h_i and
        # h_j are projected once per task rather than once per (task, neighbour) pair
        self.own = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(layers))
        self.nbr = nn.ModuleList(nn.Linear(hidden, hidden, bias=False) for _ in range(layers))
        self.geo = nn.ModuleList(nn.Linear(3 + k, hidden, bias=False) for _ in range(layers))
        self.out = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(layers))
        self.mix = nn.ModuleList(nn.Linear(2 * hidden, hidden) for _ in range(layers))
        self.norm = nn.ModuleList(nn.LayerNorm(hidden) for _ in range(layers))

    def edge_terms(self, edge_x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {}

    def forward(self, robot_x, task_x, edge_x, edge_mask, terms=None):
        B, T, _ = task_x.shape
        k = self.k
        pending = task_x[..., 4] > 0.5
        eye = torch.eye(T, dtype=task_x.dtype, device=task_x.device) > 0.5  # (ONNX Runtime has no bool EyeLike)
        far = 1e6
        d = euclidean(task_x).masked_fill(~pending[:, None, :] | eye, far)
        # k padding columns at the far distance, so top-k is defined for any T
        d = torch.cat([d, torch.full_like(d[:, :, :1], far).expand(-1, -1, k)], -1)
        dist, idx = torch.topk(d, k, dim=-1, largest=False)  # [B, T, k], nearest first
        valid = (dist < far / 2).to(task_x.dtype)[..., None]
        pos = torch.cat([task_x[..., :2], torch.zeros_like(task_x[:, :1, :2]).expand(-1, k, -1)], 1)
        rel = pos.gather(1, idx.reshape(B, T * k, 1).expand(-1, -1, 2)).reshape(B, T, k, 2) - task_x[:, :, None, :2]
        rank = torch.eye(k, dtype=task_x.dtype, device=task_x.device).expand(B, T, k, k)
        geo = torch.cat([rel, dist.clamp(max=2.0)[..., None], rank], -1)
        h = self.t(task_x)
        for own, nbr, geo_in, out, mix, norm in zip(self.own, self.nbr, self.geo, self.out, self.mix, self.norm):
            hn = nbr(h)
            hp = torch.cat([hn, torch.zeros_like(hn[:, :1]).expand(-1, k, -1)], 1)
            nb = hp.gather(1, idx.reshape(B, T * k, 1).expand(-1, -1, hn.shape[-1])).reshape(B, T, k, -1)
            m = out(F.leaky_relu(own(h)[:, :, None] + nb + geo_in(geo), 0.2)) * valid
            agg = torch.cat([m.sum(2), (m + (valid - 1) * 1e4).amax(2).clamp(min=0)], -1)
            h = norm(h + F.leaky_relu(mix(agg)))
        return self.r(robot_x), h


# Encoders that ignore the edges, beside E2HGAT: the ablation and the learned baselines.
NODE_ENCODERS = {"ffe": FFE, "capam": CapAM, "cam": CAM}


class E2AN(nn.Module):
    """Inputs (all batched): robot_x [B, R, Fr], task_x [B, T, Ft], edge_x [B, R, T, Fe],
    edge_mask [B, R, T] bool, action_mask [B, T] bool, robot [B] long. Output: task logits
    [B, T], -inf where the action mask is false.

    `edge_terms(edge_x)` is the part of the encoder that depends on the edges alone; passing
    its result to `forward` skips recomputing it (the Rust policy caches it per edge)."""

    def __init__(
        self,
        robot_in: int,
        task_in: int,
        edge_in: int = 4,
        hidden: int = 128,
        heads: int = 8,
        layers: int = 2,
        edge_dim: int = 32,
        clip: float = 10.0,
        encoder: str = "e2hgat",
        decoder: str = "attention",
    ):
        super().__init__()
        self.config = {
            "robot_in": robot_in,
            "task_in": task_in,
            "edge_in": edge_in,
            "hidden": hidden,
            "heads": heads,
            "layers": layers,
            "edge_dim": edge_dim,
            "clip": clip,
            "encoder": encoder,
            "decoder": decoder,
        }
        self.hidden, self.heads, self.clip, self.decoder = hidden, heads, clip, decoder
        if encoder == "e2hgat":
            self.encoder = E2HGAT(robot_in, task_in, edge_in, hidden, heads, layers, edge_dim)
        elif encoder in NODE_ENCODERS:
            self.encoder = NODE_ENCODERS[encoder](robot_in, task_in, hidden)
        else:
            raise ValueError(f"encoder must be e2hgat, {', '.join(NODE_ENCODERS)}, got {encoder!r}")
        self.context = nn.Linear(3 * hidden, hidden)
        if decoder == "attention":
            self.glimpse_q = nn.Linear(hidden, hidden, bias=False)
            self.glimpse_kv = nn.Linear(hidden, 2 * hidden, bias=False)
            self.glimpse_o = nn.Linear(hidden, hidden)
            self.pointer_q = nn.Linear(hidden, hidden, bias=False)
            self.pointer_k = nn.Linear(hidden, hidden, bias=False)
        elif decoder == "ffd":
            self.ffd = mlp(2 * hidden, hidden, 1)
        else:
            raise ValueError(f"decoder must be attention or ffd, got {decoder!r}")

    def edge_terms(self, edge_x: torch.Tensor) -> dict[str, torch.Tensor]:
        """The encoder's per-edge terms from edge_x [B, R, T, 4], by name: `*_rt_*` tensors are
        [B, C, R, T], `*_tr_*` ones [B, C, T, R]; robot r's slice of each depends on row r of
        edge_x alone. Empty when the encoder ignores edges (FFE)."""
        return self.encoder.edge_terms(edge_x)

    def forward(self, robot_x, task_x, edge_x, edge_mask, action_mask, robot, terms=None):
        h_r, h_t = self.encoder(robot_x, task_x, edge_x, edge_mask, terms)
        D = self.hidden
        me = h_r.gather(1, robot.view(-1, 1, 1).expand(-1, 1, D)).squeeze(1)
        # the robot count as a tensor, so the exported graph stays correct for any count
        n_others = (torch.ones_like(h_r[:, :, :1]).sum(1) - 1).clamp(min=1)
        others = (h_r.sum(1) - me) / n_others
        q = self.context(torch.cat([me, others, h_t.mean(1)], -1))  # eq. 24
        if self.decoder == "ffd":
            x = torch.cat([h_t, q[:, None].expand_as(h_t)], -1)
            logits = self.ffd(x).squeeze(-1)  # eq. 27
        else:
            dh = D // self.heads
            k, v = self.glimpse_kv(h_t).unflatten(-1, (2, self.heads, dh)).unbind(2)
            qh = self.glimpse_q(q).unflatten(-1, (self.heads, dh))
            s = torch.einsum("bhd,bthd->bht", qh, k) / math.sqrt(dh)
            s = s.masked_fill(~action_mask[:, None, :], NEG)
            g = torch.einsum("bht,bthd->bhd", torch.softmax(s, -1), v).flatten(1)
            g = self.glimpse_o(g)
            u = torch.einsum("bd,btd->bt", self.pointer_q(g), self.pointer_k(h_t)) / math.sqrt(D)
            logits = self.clip * torch.tanh(u)  # eq. 25
        return logits.masked_fill(~action_mask, float("-inf"))
