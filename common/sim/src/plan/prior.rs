//! The kinds' near weights learnt from the labels of training scenes (an option beyond the
//! paper, `[env.ego] near_scenes`): how much what a seen object of each kind adds around it
//! (`frontier::Shown::note`) counts.
//!
//! They read the labels of their own scenes only: a run's `near_scenes` must not include a
//! scene it evaluates on (`essg-learner` and `essg-eval` refuse that).
//!
//! Measured (README, "The kinds of seen objects"): with `near_worth = 2`, `near_cells = 2`
//! and the `sight` bands, learnt on FloorPlan1-18 the explorer finds 0.941 on
//! FloorPlan19-27 after 25 steps instead of 0.929, learnt on FloorPlan1-27 0.917 on
//! FloorPlan28-30 instead of 0.906. (The object prior and the sight model learnt the same
//! way did not carry over to the held-out kitchens and were removed.)

use crate::env::EnvScene;
use crate::plan::frontier::SceneView;

/// How many objects' worth of evidence pull a kind's near weight toward 1.
pub const NEAR_SHRINK: f64 = 5.0;

/// The kinds' weights of what a seen object adds to the worth of the unseen cells around it
/// (`[env.ego] near_scenes`, `frontier::Shown::note`), learnt from the labels of the
/// prior's scenes: per object kind, the mean number of ground-truth nodes (the object
/// itself left out) whose box centre's cell lies within `near_cells` (Chebyshev) of the
/// cell of an object of that kind, over the same mean for all objects; shrunk toward 1 by
/// [`NEAR_SHRINK`] objects. Stove knobs and drawers come in rows and weigh more than 1; a
/// fridge, a window or a light switch stands alone and weighs less.
#[derive(Clone, Debug, PartialEq)]
pub struct NearPrior {
    weights: Vec<f32>,
    /// Objects counted, and the mean number of nodes around one.
    objects: usize,
    mean: f64,
}

impl NearPrior {
    /// Learns the weights from `scenes` (each with its frontier grid) for radius `near_cells`.
    pub fn fit<'a>(scenes: impl Iterator<Item = (&'a EnvScene, &'a SceneView)>, near_cells: i32) -> NearPrior {
        // Per kind: (objects, nodes around them).
        let mut per: Vec<(f64, f64)> = Vec::new();
        for (s, v) in scenes {
            let cell = |o: u32| {
                let c = s.objects[o as usize].1;
                v.key_at(c[0], c[2])
            };
            let nodes: Vec<(u32, (i32, i32))> = s.gt_nodes.iter().map(|&o| (o, cell(o))).collect();
            for o in 0..s.n_objects as u32 {
                let (i, j) = cell(o);
                let around =
                    nodes.iter().filter(|&&(q, (a, b))| q != o && (a - i).abs() <= near_cells && (b - j).abs() <= near_cells).count();
                let kind = s.objects[o as usize].0 as usize;
                if per.len() <= kind {
                    per.resize(kind + 1, (0.0, 0.0));
                }
                per[kind].0 += 1.0;
                per[kind].1 += around as f64;
            }
        }
        let (n, sum) = per.iter().fold((0.0, 0.0), |a, x| (a.0 + x.0, a.1 + x.1));
        let mean = if n > 0.0 { sum / n } else { 0.0 };
        let weights =
            per.iter().map(|&(k, m)| if mean > 0.0 { ((m + NEAR_SHRINK * mean) / (k + NEAR_SHRINK) / mean) as f32 } else { 1.0 }).collect();
        NearPrior { weights, objects: n as usize, mean }
    }

    /// Per object kind (the vocabulary's index), its weight.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// The number of objects the weights were learnt from.
    pub fn objects(&self) -> usize {
        self.objects
    }

    /// The mean number of ground-truth nodes around an object of the prior's scenes.
    pub fn mean(&self) -> f64 {
        self.mean
    }
}
