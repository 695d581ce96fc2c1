#!/usr/bin/env python3
"""The same PPO update in PyTorch, for the learner benchmark (learner/benches/learner.rs).

The Rust benchmark writes one real block (observations as tensors, actions, advantages,
returns, old log-probs and values, recurrent state) to a safetensors file and runs this
script on it; the script builds the same architecture (the `small` or `paper` preset of
common/sim/src/netconfig.rs) and times the same update: K = 4 epochs of full-batch recurrent
replay with the clipped surrogate, clipped value loss, entropy over the admissible actions,
the collision BCE on translation steps, global-norm clipping and Adam. It prints
`ppo_update_seconds_per_block_pytorch_<preset>: S s`.

    python3 learner/benches/ppo_torch.py BLOCK.safetensors small|paper THREADS
"""
import math
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import load_file

PRESETS = {
    "small": dict(rgb=64, rgb_convs=[(16, 4, 2), (32, 3, 2), (32, 3, 1)], depth=64, depth_convs=[(16, 4, 2), (32, 3, 2), (32, 3, 1)],
                  act=16, stag_h=32, stag=16, type_dim=16, ghid=32, heads=4, layers=2, rel=16, graph=64, core=128, head=128, coll=32),
    "paper": dict(rgb=512, rgb_convs=[(32, 8, 4), (64, 4, 2), (64, 3, 1)], depth=256, depth_convs=[(32, 8, 4), (64, 4, 2), (64, 3, 1)],
                  act=64, stag_h=64, stag=32, type_dim=128, ghid=128, heads=4, layers=2, rel=64, graph=512, core=1024, head=1024, coll=128),
}
R, T = 19, 125


def scatter_softmax(s, index, n):
    mx = torch.zeros(n, s.shape[1]).index_reduce(0, index, s.detach(), "amax", include_self=False)
    e = (s - mx[index]).exp()
    den = torch.zeros(n, s.shape[1]).index_add(0, index, e)
    return e / den[index].clamp_min(1e-12)


class Hgt(nn.Module):
    def __init__(self, d, h):
        super().__init__()
        self.h, self.dk = h, d // h
        self.k, self.q, self.v, self.a = (nn.Linear(d, d) for _ in range(4))
        self.w_att = nn.Parameter(torch.randn(R, h, self.dk, self.dk) / math.sqrt(self.dk))
        self.w_msg = nn.Parameter(torch.randn(R, h, self.dk, self.dk) / math.sqrt(self.dk))
        self.mu = nn.Parameter(torch.ones(R, h))
        self.skip = nn.Parameter(torch.ones(1))
        self.norm = nn.LayerNorm(d)

    def forward(self, x, src, dst, rel):
        n = x.shape[0]
        k, q, v = (f(x).view(n, self.h, self.dk) for f in (self.k, self.q, self.v))
        # Edges are sorted by relation (as the Rust batch stores them): one transform per
        # relation over its slice, as the Rust layer does.
        ks, vs = k[src], v[src]
        counts = torch.bincount(rel, minlength=R).tolist()
        att, msgs, o = [], [], 0
        for r, c in enumerate(counts):
            if c:
                att.append(torch.einsum("ehd,hdf->ehf", ks[o:o + c], self.w_att[r]))
                msgs.append(torch.einsum("ehd,hdf->ehf", vs[o:o + c], self.w_msg[r]))
                o += c
        katt, msg = torch.cat(att), torch.cat(msgs)
        s = (katt * q[dst]).sum(-1) * self.mu[rel] / math.sqrt(self.dk)
        al = scatter_softmax(s, dst, n)
        agg = torch.zeros(n, self.h, self.dk).index_add(0, dst, msg * al[..., None])
        o = self.a(F.gelu(agg.reshape(n, -1)))
        b = torch.sigmoid(self.skip)
        return self.norm(o * b + x * (1 - b))


class GraphEnc(nn.Module):
    def __init__(self, c):
        super().__init__()
        half = c["graph"] // 2
        self.type_emb = nn.Embedding(T, c["type_dim"])
        self.inp = nn.Linear(c["type_dim"] + 4, c["ghid"])
        self.layers = nn.ModuleList(Hgt(c["ghid"], c["heads"]) for _ in range(c["layers"]))
        self.node_out = nn.Linear(c["ghid"], half)
        self.rel_emb = nn.Embedding(R, c["rel"])
        self.rel1, self.rel2 = nn.Linear(c["rel"], 2 * c["rel"]), nn.Linear(2 * c["rel"], half)
        self.ns, self.es = nn.Linear(half, 1), nn.Linear(half, 1)
        self.half = half

    def forward(self, g, p, n_graphs):
        h = F.relu(self.inp(torch.cat([g[p + "node_feat"], self.type_emb(g[p + "node_type"])], 1)))
        src, dst, rel = g[p + "src"], g[p + "dst"], g[p + "rel"]
        for l in self.layers:
            h = l(h, src, dst, rel)
        nodes = F.relu(self.node_out(h))

        def pool(items, sc, index):
            a = scatter_softmax(sc(items), index, n_graphs)
            return torch.zeros(n_graphs, self.half).index_add(0, index, items * a)

        e = F.relu(self.rel2(F.relu(self.rel1(self.rel_emb(rel)))) + (nodes[src] + nodes[dst]) * 0.5)
        return torch.cat([pool(nodes, self.ns, g[p + "node_graph"]), pool(e, self.es, g[p + "edge_graph"])], 1)


def convs(spec, cin):
    mods = []
    for co, k, s in spec:
        mods += [nn.Conv2d(cin, co, k, stride=s), nn.ReLU()]
        cin = co
    return nn.Sequential(*mods), cin


class Policy(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.rgb_cnn, rc = convs(c["rgb_convs"], 3)
        self.rgb_out = nn.Linear(rc, c["rgb"])
        self.depth_cnn, dc = convs(c["depth_convs"], 1)
        self.depth_out = nn.Linear(dc, c["depth"])
        self.coll = nn.Sequential(nn.Linear(c["depth"], c["coll"]), nn.ReLU(), nn.Linear(c["coll"], 1))
        self.rot_emb, self.len_emb = nn.Embedding(25, c["act"]), nn.Embedding(22, c["act"])
        self.stag = nn.Sequential(nn.Linear(3, c["stag_h"]), nn.ReLU(), nn.Linear(c["stag_h"], c["stag"]))
        self.lssg, self.gssg = GraphEnc(c), GraphEnc(c)
        state = c["rgb"] + c["depth"] + c["act"] + c["stag"] + 2 * c["graph"]
        self.core = nn.LSTM(state, c["core"], num_layers=2, batch_first=True)
        self.post, self.post_norm = nn.Linear(c["core"], c["core"]), nn.LayerNorm(c["core"])
        self.heads = nn.ModuleList(nn.Sequential(nn.Linear(c["core"], c["head"]), nn.ReLU(), nn.Linear(c["head"], n)) for n in (24, 21, 2))
        self.value = nn.Sequential(nn.Linear(c["core"], c["head"]), nn.ReLU(), nn.Linear(c["head"], 1))

    def forward(self, g, t, b):
        n = t * b
        rgb = F.relu(self.rgb_out(self.rgb_cnn(g["rgb"]).mean((2, 3))))
        dfeat = F.relu(self.depth_out(self.depth_cnn(g["depth"].clamp(0, 10) / 10).mean((2, 3))))
        act = self.rot_emb(g["prev_action"][:, 0]) + self.len_emb(g["prev_action"][:, 1])
        x = torch.cat([rgb, dfeat, act, self.lssg(g, "lssg.", n), self.gssg(g, "gssg.", n), self.stag(g["stagnation"])], 1).view(t, b, -1)
        keep = (1 - g["starts"].float()).view(t, 1, b, 1)
        h, c = g["h0"], g["c0"]
        ys = []
        for k in range(t):
            h, c = h * keep[k], c * keep[k]
            y, (h, c) = self.core(x[k].unsqueeze(1), (h, c))
            ys.append(y.squeeze(1))
        z = F.relu(self.post_norm(self.post(torch.cat(ys, 0))))
        return [hd(z) for hd in self.heads], self.value(z).squeeze(1), self.coll(dfeat).squeeze(1)


def main():
    path, preset, threads = sys.argv[1], sys.argv[2], int(sys.argv[3])
    torch.set_num_threads(threads)
    g = load_file(path)
    t, b = int(g["t"].item()), int(g["b"].item())
    net = Policy(PRESETS[preset])
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    acts, adv, ret = g["actions"], g["adv"], g["ret"]
    old_lp, old_v = g["old_logp"], g["old_v"]
    masks = [g["mask_rot"], g["mask_len"], torch.ones(2, dtype=torch.bool)]
    trans, coll = g["translation"].float(), g["collided"].float()
    a = (adv - adv.mean()) / (adv.std() + 1e-8)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        with torch.no_grad():
            net(g, t, b)  # the old log-probs and values, recomputed before the first epoch
        for _ in range(4):
            logits, v, zc = net(g, t, b)
            lp = torch.zeros(t * b)
            ent = torch.zeros(t * b)
            for h, (l, m) in enumerate(zip(logits, masks)):
                ll = l.masked_fill(~m, -float("inf")).log_softmax(-1)
                lp = lp + ll.gather(1, acts[:, h:h + 1]).squeeze(1)
                safe = ll.masked_fill(~m, 0)
                ent = ent - (safe.exp() * safe).masked_fill(~m, 0).sum(-1)
            ratio = (lp - old_lp).exp()
            pl = -torch.min(ratio * a, ratio.clamp(0.85, 1.15) * a).mean()
            vc = old_v + (v - old_v).clamp(-0.15, 0.15)
            vl = 0.5 * torch.max((v - ret) ** 2, (vc - ret) ** 2).mean()
            cl = (F.binary_cross_entropy_with_logits(zc, coll, reduction="none") * trans).sum() / trans.sum().clamp_min(1)
            loss = pl + 0.5 * vl - 0.05 * ent.mean() + 0.3 * cl
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), 0.5)
            opt.step()
        times.append(time.perf_counter() - t0)
    times.sort()
    print(f"ppo_update_seconds_per_block_pytorch_{preset}_{threads}threads: {times[1]:.2f} s")


if __name__ == "__main__":
    main()
