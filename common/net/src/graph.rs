//! The scene-graph encoder: an HGT (heterogeneous graph transformer) with one node type and
//! one edge type per relation, over a batch of graphs held as one disjoint graph, followed
//! by attention pooling of nodes and of edges (concatenated: the graph embedding).
//!
//! Node features are the object's world position (3), its visibility (1) and a type
//! embedding; an edge is its relation embedding (64 -> 128 -> 256 in the paper preset) plus
//! the mean of its end nodes' outputs. Gradients flow through everything (the authors'
//! detached embedding cache is not reproduced).
//!
//! A batch may hold each distinct graph once ([`GraphBatch::build_unique`]): a block's
//! consecutive steps often carry the same graph (half of a block's 1,920 GSSGs and LSSGs
//! repeat one already in it), and each is then encoded once and its embedding read by
//! every row that carries it, which gives the same values and, summed over those rows, the
//! same gradients as encoding every row's copy.

use crate::obs::per_row;
use essg_sim::netconfig::NetConfig;
use essg_sim::vocab::{Relation, OBJECT_TYPES};
use std::collections::HashMap;
use tch::{nn, nn::Module, Kind, Tensor};

/// A batch of graphs as one disjoint graph. Edges are sorted by relation
/// (`rel_offsets[r]..rel_offsets[r + 1]` hold relation `r`).
#[derive(Debug, Default, Clone)]
pub struct GraphBatch {
    pub num_graphs: usize,
    /// Per input row, the index of its graph in the batch, when the batch holds each
    /// distinct graph once ([`GraphBatch::build_unique`]); `None`: graph `i` is row `i`.
    pub rows: Option<Vec<i64>>,
    /// Per node: object type id, and `[x, y, z, visibility]`.
    pub node_type: Vec<i64>,
    pub node_feat: Vec<f32>,
    pub node_graph: Vec<i64>,
    pub edge_src: Vec<i64>,
    pub edge_dst: Vec<i64>,
    pub edge_graph: Vec<i64>,
    pub rel_offsets: Vec<usize>,
}

/// One graph: nodes `(type, [x, y, z, vis])` and edges `(src, dst, relation)` over local
/// node indices.
pub struct GraphRef<'a> {
    pub nodes: &'a [(u16, [f32; 4])],
    pub edges: &'a [(u16, u16, u8)],
}

impl GraphBatch {
    pub fn build(graphs: &[GraphRef<'_>]) -> GraphBatch {
        let mut b = GraphBatch { num_graphs: graphs.len(), ..Default::default() };
        let mut by_rel: Vec<Vec<(i64, i64, i64)>> = vec![Vec::new(); Relation::COUNT];
        let mut base = 0i64;
        for (g, gr) in graphs.iter().enumerate() {
            for (t, f) in gr.nodes {
                b.node_type.push(*t as i64);
                b.node_feat.extend_from_slice(f);
                b.node_graph.push(g as i64);
            }
            for &(s, d, r) in gr.edges {
                by_rel[(r as usize).min(Relation::COUNT - 1)].push((base + s as i64, base + d as i64, g as i64));
            }
            base += gr.nodes.len() as i64;
        }
        b.rel_offsets.push(0);
        for list in by_rel {
            for (s, d, g) in list {
                b.edge_src.push(s);
                b.edge_dst.push(d);
                b.edge_graph.push(g);
            }
            b.rel_offsets.push(b.edge_src.len());
        }
        b
    }

    /// As [`GraphBatch::build`] over the distinct graphs of `graphs` (the same nodes and
    /// edges in the same order), each once, with `rows` mapping every input to its graph.
    pub fn build_unique(graphs: &[GraphRef<'_>]) -> GraphBatch {
        // A graph's content as a key: its nodes with their features' bits, and its edges.
        type Key<'a> = (Vec<(u16, [u32; 4])>, &'a [(u16, u16, u8)]);
        let mut index: HashMap<Key<'_>, i64> = HashMap::new();
        let mut unique: Vec<GraphRef<'_>> = Vec::new();
        let rows = graphs
            .iter()
            .map(|g| {
                let key = (g.nodes.iter().map(|(t, f)| (*t, f.map(f32::to_bits))).collect(), g.edges);
                *index.entry(key).or_insert_with(|| {
                    unique.push(GraphRef { nodes: g.nodes, edges: g.edges });
                    unique.len() as i64 - 1
                })
            })
            .collect();
        GraphBatch { rows: Some(rows), ..GraphBatch::build(&unique) }
    }

    pub fn num_nodes(&self) -> usize {
        self.node_type.len()
    }
    pub fn num_edges(&self) -> usize {
        self.edge_src.len()
    }
}

/// Softmax of `scores` ([E, H]) over the entries sharing an `index` ([E]) among `n` groups.
pub fn scatter_softmax(scores: &Tensor, index: &Tensor, n: i64) -> Tensor {
    let h = scores.size()[1];
    let max = Tensor::zeros([n, h], (Kind::Float, scores.device())).index_reduce(0, index, &scores.detach(), "amax", false);
    let e = (scores - max.index_select(0, index)).exp();
    let denom = Tensor::zeros([n, h], (Kind::Float, scores.device())).index_add(0, index, &e);
    e / denom.index_select(0, index).clamp_min(1e-12)
}

struct HgtLayer {
    k: nn::Linear,
    q: nn::Linear,
    v: nn::Linear,
    a: nn::Linear,
    w_att: Tensor,
    w_msg: Tensor,
    mu: Tensor,
    skip: Tensor,
    norm: nn::LayerNorm,
    heads: i64,
    dk: i64,
}

impl HgtLayer {
    fn new(p: &nn::Path, d: i64, heads: i64) -> HgtLayer {
        let dk = d / heads;
        let r = Relation::COUNT as i64;
        // Relation matrices start as random rotations-ish (not all identity): with identical
        // matrices, parallel edges of different relations (B supported_by A and B on A)
        // would carry identical messages and give their attention no gradient.
        let init = nn::Init::Randn { mean: 0.0, stdev: 1.0 / (dk as f64).sqrt() };
        HgtLayer {
            k: nn::linear(p / "k", d, d, Default::default()),
            q: nn::linear(p / "q", d, d, Default::default()),
            v: nn::linear(p / "v", d, d, Default::default()),
            a: nn::linear(p / "a", d, d, Default::default()),
            w_att: p.var("w_att", &[r, heads, dk, dk], init),
            w_msg: p.var("w_msg", &[r, heads, dk, dk], init),
            mu: p.ones("mu", &[r, heads]),
            skip: p.ones("skip", &[1]),
            norm: nn::layer_norm(p / "norm", vec![d], Default::default()),
            heads,
            dk,
        }
    }

    fn forward(&self, h: &Tensor, g: &GraphTensors) -> Tensor {
        let n = h.size()[0];
        let (hh, dk) = (self.heads, self.dk);
        if g.num_edges == 0 {
            let beta = self.skip.sigmoid();
            return self.norm.forward(&(h * (1.0 - &beta) + self.a.forward(&Tensor::zeros_like(h)) * &beta));
        }
        let k = self.k.forward(h).view([n, hh, dk]);
        let q = self.q.forward(h).view([n, hh, dk]);
        let v = self.v.forward(h).view([n, hh, dk]);
        let ks = k.index_select(0, &g.src);
        let vs = v.index_select(0, &g.src);
        let mut att_parts = Vec::new();
        let mut msg_parts = Vec::new();
        for r in 0..Relation::COUNT {
            let (a, b) = (g.rel_offsets[r] as i64, g.rel_offsets[r + 1] as i64);
            if b == a {
                continue;
            }
            let kr = ks.narrow(0, a, b - a);
            let vr = vs.narrow(0, a, b - a);
            att_parts.push(Tensor::einsum("ehd,hdf->ehf", &[kr, self.w_att.get(r as i64)], None::<&[i64]>));
            msg_parts.push(Tensor::einsum("ehd,hdf->ehf", &[vr, self.w_msg.get(r as i64)], None::<&[i64]>));
        }
        let katt = Tensor::cat(&att_parts, 0);
        let msg = Tensor::cat(&msg_parts, 0);
        let qd = q.index_select(0, &g.dst);
        let mu = self.mu.index_select(0, &g.rel);
        let scores = (katt * qd).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float) * mu / (dk as f64).sqrt();
        let alpha = scatter_softmax(&scores, &g.dst, n);
        let agg = Tensor::zeros([n, hh, dk], (Kind::Float, h.device())).index_add(0, &g.dst, &(msg * alpha.unsqueeze(-1)));
        let out = self.a.forward(&agg.view([n, hh * dk]).gelu("none"));
        let beta = self.skip.sigmoid();
        self.norm.forward(&(out * &beta + h * (1.0 - &beta)))
    }
}

/// Index tensors of a [`GraphBatch`] on the network's device.
pub struct GraphTensors {
    pub num_graphs: i64,
    /// Per row, its graph (`GraphBatch::rows`); `None`: graph `i` is row `i`.
    pub rows: Option<Tensor>,
    pub num_edges: i64,
    pub node_type: Tensor,
    pub node_feat: Tensor,
    pub node_graph: Tensor,
    pub src: Tensor,
    pub dst: Tensor,
    pub rel: Tensor,
    pub edge_graph: Tensor,
    pub rel_offsets: Vec<usize>,
}

impl GraphTensors {
    pub fn new(b: &GraphBatch, device: tch::Device) -> GraphTensors {
        let mut rel = Vec::with_capacity(b.num_edges());
        for r in 0..Relation::COUNT {
            rel.extend(std::iter::repeat_n(r as i64, b.rel_offsets[r + 1] - b.rel_offsets[r]));
        }
        let t = |v: &[i64]| Tensor::from_slice(v).to_device(device);
        GraphTensors {
            num_graphs: b.num_graphs as i64,
            rows: b.rows.as_deref().map(t),
            num_edges: b.num_edges() as i64,
            node_type: t(&b.node_type),
            node_feat: Tensor::from_slice(&b.node_feat).view([b.num_nodes() as i64, 4]).to_device(device),
            node_graph: t(&b.node_graph),
            src: t(&b.edge_src),
            dst: t(&b.edge_dst),
            rel: t(&rel),
            edge_graph: t(&b.edge_graph),
            rel_offsets: b.rel_offsets.clone(),
        }
    }
}

pub struct GraphEncoder {
    type_emb: nn::Embedding,
    input: nn::Linear,
    layers: Vec<HgtLayer>,
    node_out: nn::Linear,
    rel_emb: nn::Embedding,
    rel1: nn::Linear,
    rel2: nn::Linear,
    node_score: nn::Linear,
    edge_score: nn::Linear,
    out_dim: i64,
}

impl GraphEncoder {
    pub fn new(p: &nn::Path, c: &NetConfig) -> GraphEncoder {
        let hid = c.graph_hidden;
        let half = c.graph_dim / 2;
        GraphEncoder {
            type_emb: nn::embedding(p / "type_emb", OBJECT_TYPES.len() as i64, c.type_dim, Default::default()),
            input: nn::linear(p / "input", c.type_dim + 4, hid, Default::default()),
            layers: (0..c.graph_layers).map(|i| HgtLayer::new(&(p / format!("hgt{i}")), hid, c.graph_heads)).collect(),
            node_out: nn::linear(p / "node_out", hid, half, Default::default()),
            rel_emb: nn::embedding(p / "rel_emb", Relation::COUNT as i64, c.rel_dim, Default::default()),
            rel1: nn::linear(p / "rel1", c.rel_dim, 2 * c.rel_dim, Default::default()),
            rel2: nn::linear(p / "rel2", 2 * c.rel_dim, half, Default::default()),
            node_score: nn::linear(p / "node_score", half, 1, Default::default()),
            edge_score: nn::linear(p / "edge_score", half, 1, Default::default()),
            out_dim: c.graph_dim,
        }
    }

    /// Embeds every row of the batch: `[rows, graph_dim]` (`[num_graphs, graph_dim]` when
    /// graph `i` is row `i`).
    pub fn forward(&self, g: &GraphTensors) -> Tensor {
        per_row(self.forward_graphs(g), g.rows.as_ref())
    }

    /// Embeds every graph of the batch once: `[num_graphs, graph_dim]`.
    fn forward_graphs(&self, g: &GraphTensors) -> Tensor {
        let dev = g.node_feat.device();
        let half = self.out_dim / 2;
        if g.node_type.size()[0] == 0 {
            return Tensor::zeros([g.num_graphs, self.out_dim], (Kind::Float, dev));
        }
        let x = Tensor::cat(&[g.node_feat.shallow_clone(), self.type_emb.forward(&g.node_type)], 1);
        let mut h = self.input.forward(&x).relu();
        for l in &self.layers {
            h = l.forward(&h, g);
        }
        let nodes = self.node_out.forward(&h).relu();
        let pool = |items: &Tensor, score: &nn::Linear, index: &Tensor| {
            let a = scatter_softmax(&score.forward(items), index, g.num_graphs);
            Tensor::zeros([g.num_graphs, half], (Kind::Float, dev)).index_add(0, index, &(items * a))
        };
        let node_pool = pool(&nodes, &self.node_score, &g.node_graph);
        let edge_pool = if g.num_edges > 0 {
            // The relation's MLP depends on the relation only: run once per relation, then
            // read per edge (the same values and, summed over the edges, gradients).
            let per_rel = self.rel2.forward(&self.rel1.forward(&self.rel_emb.ws).relu());
            let r = per_rel.index_select(0, &g.rel);
            let ends = (nodes.index_select(0, &g.src) + nodes.index_select(0, &g.dst)) * 0.5;
            pool(&(r + ends).relu(), &self.edge_score, &g.edge_graph)
        } else {
            Tensor::zeros([g.num_graphs, half], (Kind::Float, dev))
        };
        Tensor::cat(&[node_pool, edge_pool], 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scatter_softmax_normalises_per_group_and_has_gradients() {
        let s = Tensor::from_slice(&[1.0f32, 2.0, 0.5, 3.0, -1.0, 0.0]).view([3, 2]).set_requires_grad(true);
        let idx = Tensor::from_slice(&[0i64, 0, 1]);
        let a = scatter_softmax(&s, &idx, 2);
        let sums = Tensor::zeros([2, 2], (Kind::Float, tch::Device::Cpu)).index_add(0, &idx, &a);
        assert!((sums - 1.0).abs().max().double_value(&[]) < 1e-6);
        let w = Tensor::from_slice(&[1.0f32, -2.0, 0.3, 0.7, 2.0, 5.0]).view([3, 2]);
        (a * w).sum(Kind::Float).backward();
        let g = s.grad();
        // Group 0 has two entries: both get gradients; the single entry of group 1 does not.
        assert!(g.get(0).abs().sum(Kind::Float).double_value(&[]) > 1e-3);
        assert!(g.get(2).abs().sum(Kind::Float).double_value(&[]) < 1e-9);
    }
}

#[cfg(test)]
mod unique_tests {
    use super::*;
    use essg_sim::netconfig::NetConfig;
    use tch::Device;

    /// A batch holding each distinct graph once gives every row the embedding, and the
    /// weights the gradients, of the batch with one graph per row.
    #[test]
    fn distinct_graphs_once_embed_and_learn_as_one_per_row() {
        let vs = nn::VarStore::new(Device::Cpu);
        let enc = GraphEncoder::new(&vs.root(), &NetConfig::small());
        let a_nodes = [(2u16, [0.0f32, 1.0, 0.0, 0.5]), (5, [1.0, 0.5, 0.0, 0.9]), (7, [0.2, 0.1, 1.0, 0.3])];
        let a_edges = [(0u16, 1u16, 0u8), (2, 1, 11), (1, 0, 1)];
        // b: a's nodes with one visibility changed; c: a's nodes without one edge.
        let mut b_nodes = a_nodes;
        b_nodes[1].1[3] = 0.8;
        let g = |n: &'static [(u16, [f32; 4])], e: &'static [(u16, u16, u8)]| GraphRef { nodes: n, edges: e };
        let (a_nodes, b_nodes): (&'static [_], &'static [_]) = (Box::leak(Box::new(a_nodes)), Box::leak(Box::new(b_nodes)));
        let a_edges: &'static [_] = Box::leak(Box::new(a_edges));
        let rows = vec![
            g(a_nodes, a_edges),
            g(b_nodes, a_edges),
            g(a_nodes, a_edges),
            g(a_nodes, &a_edges[..2]),
            g(&[], &[]),
            g(b_nodes, a_edges),
            g(&[], &[]),
        ];
        let unique = GraphBatch::build_unique(&rows);
        assert_eq!(unique.num_graphs, 4);
        assert_eq!(unique.rows.as_deref(), Some(&[0i64, 1, 0, 2, 3, 1, 3][..]));
        let (gu, gp) = (GraphTensors::new(&unique, Device::Cpu), GraphTensors::new(&GraphBatch::build(&rows), Device::Cpu));
        let (yu, yp) = (enc.forward(&gu), enc.forward(&gp));
        assert_eq!(yu.size(), yp.size());
        let diff = |a: &Tensor, b: &Tensor| f64::try_from((a - b).abs().max()).unwrap();
        // The same values up to float rounding (products over other row counts).
        let d = diff(&yu, &yp);
        assert!(d < 1e-5 * (1.0 + f64::try_from(yp.abs().max()).unwrap()), "embeddings differ by {d}");
        let w = Tensor::randn(yp.size(), (Kind::Float, Device::Cpu));
        let vars: Vec<Tensor> = vs.trainable_variables();
        let grads = |y: &Tensor| Tensor::run_backward(&[(y * &w).sum(Kind::Float)], &vars, false, false);
        for (a, b) in grads(&yu).iter().zip(&grads(&yp)) {
            assert!(diff(a, b) < 1e-5 * (1.0 + f64::try_from(b.abs().max()).unwrap()));
        }
    }
}

#[cfg(test)]
mod grad_tests {
    use super::*;
    use essg_sim::netconfig::NetConfig;

    #[test]
    fn attention_parameters_receive_gradients() {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let enc = GraphEncoder::new(&vs.root(), &NetConfig::small());
        let nodes = [(2u16, [0.0f32, 1.0, 0.0, 0.5]), (5, [1.0, 0.5, 0.0, 0.9]), (7, [0.2, 0.1, 1.0, 0.3])];
        let edges = [(0u16, 1u16, 0u8), (2, 1, 11), (1, 0, 1)];
        let b = GraphBatch::build(&[GraphRef { nodes: &nodes, edges: &edges }]);
        let g = GraphTensors::new(&b, tch::Device::Cpu);
        let y = enc.forward(&g);
        let w = Tensor::arange(y.size()[1], (Kind::Float, tch::Device::Cpu));
        (y * w).sum(Kind::Float).backward();
        for (name, v) in vs.variables() {
            if name.contains("hgt0.k.weight") || name.contains("hgt0.q.weight") {
                let n = v.grad().abs().sum(Kind::Float).double_value(&[]);
                eprintln!("{name}: {n}");
                assert!(n > 0.0, "{name} has no gradient");
            }
        }
    }
}
