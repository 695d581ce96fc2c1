//! Scene-graph state of an episode: soft visibility, the global aggregation with
//! redundancy control, Node Recall and edge recall (paper, appendix on soft visibility).
//!
//! `V_soft(d, s) = 1 / (1 + exp(omega * (d - (c_base + k_size * (s - s_ref)))))`; the global
//! visibility of an object is updated as `g = 1 - (1 - g)(1 - alpha * l)` (the paper has
//! no alpha, i.e. alpha = 1; the authors' code used 0.9), the first sighting sets `g = l`,
//! and an object's update is skipped when it was already observed from the same lattice
//! position (rotations in place add nothing). A node is discovered once `g >= tau`.

use crate::error::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphParams {
    pub omega: f32,
    pub c_base: f32,
    pub k_size: f32,
    pub s_ref: f32,
    /// Discovery threshold tau.
    pub tau: f32,
    /// Factor on the local visibility in the global update (paper: 1.0; reference code: 0.9).
    pub alpha: f32,
    /// Skip re-observations from an already used position.
    pub redundancy_control: bool,
}

impl Default for GraphParams {
    fn default() -> Self {
        GraphParams { omega: 1.0, c_base: 3.5, k_size: 1.5, s_ref: 0.5, tau: 0.8, alpha: 1.0, redundancy_control: true }
    }
}

impl GraphParams {
    /// An object's global visibility after one more sighting of local visibility `l`, `g`
    /// its value before (the paper's aggregation `1 - (1 - g)(1 - alpha l)`; a first
    /// sighting sets `g = l` instead, which the callers decide).
    pub fn aggregate(&self, g: f32, l: f32) -> f32 {
        1.0 - (1.0 - g) * (1.0 - self.alpha * l)
    }

    /// One more sighting of local visibility `l` of an object whose global visibility is
    /// `g` (`seen`: whether it was sighted before; a first sighting sets `g = l`): its new
    /// global visibility, and its progress toward tau, what the planners count as gain.
    pub fn sighting(&self, g: f32, seen: bool, l: f32) -> (f32, f32) {
        let new = if seen { self.aggregate(g, l) } else { l };
        (new, new.min(self.tau) - g.min(self.tau))
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |k: &str, r: &str| Err(ConfigError::invalid(format!("graph.{k}"), r));
        if !(self.omega > 0.0 && self.omega.is_finite()) {
            return bad("omega", "must be a positive number");
        }
        if !(self.c_base.is_finite() && self.k_size.is_finite() && self.s_ref.is_finite()) {
            return bad("c_base", "c_base, k_size and s_ref must be finite");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("tau", "must be in (0, 1]");
        }
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return bad("alpha", "must be in (0, 1]");
        }
        Ok(())
    }

    /// Soft visibility of an object of size proxy `s_max` at distance `d`.
    #[inline]
    pub fn soft_visibility(&self, d: f32, s_max: f32) -> f32 {
        let c = self.c_base + self.k_size * (s_max - self.s_ref);
        1.0 / (1.0 + (self.omega * (d - c)).exp())
    }
}

/// The GSSG of one episode over a scene of `n` objects and `p` lattice positions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GlobalGraph {
    /// Global visibility per object (0 until seen).
    pub g: Vec<f32>,
    seen: Vec<bool>,
    /// (object, position) pairs observed, as a bitset of `n * p` bits.
    observed: Vec<u64>,
    touched: Vec<u32>,
    positions: usize,
    edge_seen: Vec<u64>,
    edge_touched: Vec<u32>,
    gt_node: Vec<bool>,
    pub n_gt_nodes: u32,
    pub n_gt_edges: u32,
    pub n_seen: u32,
    pub n_discovered: u32,
    pub n_edges_seen: u32,
    /// Number of distinct (object, position) observations (`D_t`).
    pub diversity: u32,
    sum_g: f64,
}

/// What one observation changed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ObserveOutcome {
    pub new_objects: u32,
    pub new_discoveries: u32,
}

impl GlobalGraph {
    pub fn new(n_objects: usize, positions: usize, gt_nodes: &[u32], n_gt_edges: usize) -> Self {
        let mut gt_node = vec![false; n_objects];
        for &o in gt_nodes {
            gt_node[o as usize] = true;
        }
        GlobalGraph {
            g: vec![0.0; n_objects],
            seen: vec![false; n_objects],
            observed: vec![0; (n_objects * positions).div_ceil(64)],
            touched: Vec::new(),
            positions,
            edge_seen: vec![0; n_gt_edges.div_ceil(64)],
            edge_touched: Vec::new(),
            gt_node,
            n_gt_nodes: gt_nodes.len() as u32,
            n_gt_edges: n_gt_edges as u32,
            n_seen: 0,
            n_discovered: 0,
            n_edges_seen: 0,
            diversity: 0,
            sum_g: 0.0,
        }
    }

    /// Clears the episode state in time proportional to what the episode touched.
    pub fn clear(&mut self) {
        for &w in &self.touched {
            self.observed[w as usize] = 0;
        }
        self.touched.clear();
        for &w in &self.edge_touched {
            self.edge_seen[w as usize] = 0;
        }
        self.edge_touched.clear();
        self.g.iter_mut().for_each(|v| *v = 0.0);
        self.seen.iter_mut().for_each(|v| *v = false);
        self.n_seen = 0;
        self.n_discovered = 0;
        self.n_edges_seen = 0;
        self.diversity = 0;
        self.sum_g = 0.0;
    }

    pub fn is_seen(&self, o: u32) -> bool {
        self.seen[o as usize]
    }

    /// Whether (object, position) was observed already.
    #[inline]
    pub fn was_observed(&self, o: u32, pos: u32) -> bool {
        let k = o as usize * self.positions + pos as usize;
        self.observed[k / 64] >> (k % 64) & 1 == 1
    }

    /// Integrates the LSSG of a view from lattice position `pos`: `local` are
    /// (object, local soft visibility) pairs, `edges` the view's edge ids.
    #[inline]
    pub fn observe(&mut self, params: &GraphParams, pos: u32, local: &[(u16, f32)], edges: &[u32]) -> ObserveOutcome {
        let mut out = ObserveOutcome::default();
        for &(o, l) in local {
            let o = o as usize;
            let k = o * self.positions + pos as usize;
            let (w, b) = (k / 64, 1u64 << (k % 64));
            let already = self.observed[w] & b != 0;
            if already && params.redundancy_control {
                continue;
            }
            if !already {
                if self.observed[w] == 0 {
                    self.touched.push(w as u32);
                }
                self.observed[w] |= b;
                self.diversity += 1;
            }
            let old = self.g[o];
            let new = if !self.seen[o] {
                self.seen[o] = true;
                self.n_seen += 1;
                out.new_objects += 1;
                l
            } else {
                params.aggregate(old, l)
            };
            self.g[o] = new;
            self.sum_g += (new - old) as f64;
            if self.gt_node[o] && old < params.tau && new >= params.tau {
                self.n_discovered += 1;
                out.new_discoveries += 1;
            }
        }
        for &e in edges {
            let (w, b) = (e as usize / 64, 1u64 << (e % 64));
            if self.edge_seen[w] & b == 0 {
                if self.edge_seen[w] == 0 {
                    self.edge_touched.push(w as u32);
                }
                self.edge_seen[w] |= b;
                self.n_edges_seen += 1;
            }
        }
        out
    }

    /// Node Recall: discovered ground-truth nodes over all ground-truth nodes.
    pub fn node_recall(&self) -> f32 {
        if self.n_gt_nodes == 0 {
            0.0
        } else {
            self.n_discovered as f32 / self.n_gt_nodes as f32
        }
    }

    /// Mean over ground-truth nodes of `min(g, tau) / tau`: how far the nodes are toward
    /// discovery (the `recall` reward's progress term).
    pub fn progress(&self, tau: f32) -> f32 {
        if self.n_gt_nodes == 0 || tau <= 0.0 {
            return 0.0;
        }
        let sum: f32 = self.g.iter().zip(&self.gt_node).filter(|(_, &gt)| gt).map(|(&g, _)| g.min(tau) / tau).sum();
        sum / self.n_gt_nodes as f32
    }

    /// Edge recall: ground-truth edges seen over all ground-truth edges.
    pub fn edge_recall(&self) -> f32 {
        if self.n_gt_edges == 0 {
            0.0
        } else {
            self.n_edges_seen as f32 / self.n_gt_edges as f32
        }
    }

    /// `P_node`: mean global soft visibility over the GSSG's nodes (0 while empty).
    pub fn mean_visibility(&self) -> f32 {
        if self.n_seen == 0 {
            0.0
        } else {
            (self.sum_g / self.n_seen as f64) as f32
        }
    }

    /// Whether edge `e` of the ground-truth table is in the GSSG.
    pub fn has_edge(&self, e: u32) -> bool {
        self.edge_seen[e as usize / 64] >> (e % 64) & 1 == 1
    }

    /// The GSSG nodes and their global visibility.
    /// Whether object `o` is a ground-truth node.
    #[inline]
    pub fn is_gt_node(&self, o: u32) -> bool {
        self.gt_node[o as usize]
    }

    pub fn nodes(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        self.seen.iter().enumerate().filter(|(_, &s)| s).map(|(i, _)| (i as u32, self.g[i]))
    }
}
