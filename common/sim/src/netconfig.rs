//! Sizes of the policy network, from config: the `paper` preset is the paper's dimension
//! table (state 1888 with depth, LSTM 1024, 224 px images), `small` is sized for CPU runs.

use crate::actions::{ActionSpace, MH_LENGTHS, MH_ROTATIONS};
use crate::error::ConfigError;
use serde::{Deserialize, Serialize};

/// The default MH Stop prior (the paper is silent): one Stop per 40-step budget.
pub const STOP_PRIOR: f64 = 0.025;
/// The recurrent core of the paper (a 2-layer LSTM) or a feed-forward one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CoreKind {
    /// The paper's: an LSTM of `core_layers` layers, replayed step by step.
    #[default]
    Lstm,
    /// `core_layers` ReLU layers without memory (an option: the egocentric map carries the
    /// episode's memory). Every row of a block runs in one batch.
    Mlp,
}

/// How the MH length head depends on the rotation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LengthHead {
    /// The paper's (action branching): rotation and length are independent heads, the
    /// policy the product of their marginals.
    #[default]
    Independent,
    /// An option: the length head gives one distribution over the lengths per rotation
    /// (`24 x 21` logits), and the length is drawn given the drawn rotation, so the policy
    /// is `p(rotation) p(length | rotation)` and can say "far this way, short that way",
    /// which the free space in each direction asks for.
    PerRotation,
}

impl LengthHead {
    /// Width of each head's logits (and of each block of a teacher's targets) in `space`:
    /// the classes of each head, except a `per_rotation` MH length head, which holds one
    /// row of lengths per rotation.
    pub fn head_widths(self, space: ActionSpace) -> Vec<usize> {
        let mut w = space.head_sizes();
        if space == ActionSpace::Mh && self == LengthHead::PerRotation {
            w[1] = MH_ROTATIONS * MH_LENGTHS;
        }
        w
    }
}

/// The uniform random policy's chance of Stop among the 505 joint MH actions: the recipe's
/// `net.stop_prior` (an option; 1/40 ends 64 % of a fresh policy's episodes before step 40).
pub const UNIFORM_STOP_PRIOR: f64 = 1.0 / 505.0;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// RGB embedding (the trainable head on cached backbone features, or the small CNN).
    pub rgb_dim: i64,
    /// Small RGB CNN when no backbone features are cached: (channels, kernel, stride) per layer.
    pub rgb_convs: Vec<[i64; 3]>,
    pub use_depth: bool,
    /// Depth CNN: (channels, kernel, stride) per layer (paper: 32/8/4, 64/4/2, 64/3/1).
    pub depth_convs: Vec<[i64; 3]>,
    pub depth_dim: i64,
    pub action_dim: i64,
    pub stagnation_hidden: i64,
    pub stagnation_dim: i64,
    pub type_dim: i64,
    pub graph_hidden: i64,
    pub graph_heads: i64,
    pub graph_layers: i64,
    pub rel_dim: i64,
    /// Graph embedding (node pool and edge pool, half each), for the LSSG and the GSSG.
    pub graph_dim: i64,
    pub core_hidden: i64,
    pub core_layers: i64,
    pub head_hidden: i64,
    pub collision_hidden: i64,
    /// Initial probability of the MH Stop head (its output layer starts near zero with this
    /// prior in the bias). 0.5 is the plain initialisation, which stops half the episodes
    /// at their first step; the default 1/40 is one Stop per step budget (the paper is
    /// silent). It ends 1 - (39/40)^40 = 64 % of a fresh policy's episodes before step 40;
    /// `UNIFORM_STOP_PRIOR` (1/505, the recipe's) ends 8 %, as the random policy's do.
    pub stop_prior: f64,
    /// Length of the egocentric input vector (`[env.ego]`; 0: none, as in the paper). The
    /// run config derives it from the env settings.
    pub ego_inputs: i64,
    /// Embedding of the egocentric inputs (a ReLU layer into the state vector).
    pub ego_dim: i64,
    /// How many of the egocentric inputs, at their end, are the per-motion block
    /// (`[env.ego] motions`: `affordance::MOTION_INPUTS`; 0: none). The run config derives
    /// it. The network scores each MH motion from its inputs and adds the score to the
    /// per-rotation length head (which it needs), the rotation head (the sum over lengths)
    /// and, from the best motion's inputs, to the Stop head.
    pub motion_inputs: i64,
    /// Columns the depth CNN's output keeps (1: global average pooling, the paper's; more:
    /// average over rows only, per column band, so "blocked straight ahead" is representable).
    pub depth_columns: i64,
    /// The core (`lstm`, the paper's, or `mlp`).
    pub core: CoreKind,
    /// Whether the state vector holds the RGB embedding (the paper's) or not (an option for
    /// the egocentric recipe: the map and the node positions say where to go).
    pub use_rgb: bool,
    /// Whether the state vector holds the LSSG and GSSG graph encoders (the paper's). Off,
    /// the stagnation signal compares the egocentric embedding instead of the GSSG's.
    pub use_graphs: bool,
    /// The MH length head (`independent`, the paper's, or `per_rotation`).
    pub length_head: LengthHead,
    /// With the per-motion inputs: the motion scorer's weights of its inputs start at this
    /// multiple of the one-step explorer's (`affordance::explorer_weights`), so that a fresh
    /// policy draws its motions from `softmax(motion_prior * explorer score)` instead of
    /// uniformly, and training starts from the explorer's choices (an option beyond the
    /// paper; 0, the default: the plain initialisation).
    pub motion_prior: f64,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl NetConfig {
    pub fn paper() -> Self {
        NetConfig {
            rgb_dim: 512,
            rgb_convs: vec![[32, 8, 4], [64, 4, 2], [64, 3, 1]],
            use_depth: true,
            depth_convs: vec![[32, 8, 4], [64, 4, 2], [64, 3, 1]],
            depth_dim: 256,
            action_dim: 64,
            stagnation_hidden: 64,
            stagnation_dim: 32,
            type_dim: 128,
            graph_hidden: 128,
            graph_heads: 4,
            graph_layers: 2,
            rel_dim: 64,
            graph_dim: 512,
            core_hidden: 1024,
            core_layers: 2,
            head_hidden: 1024,
            collision_hidden: 128,
            stop_prior: STOP_PRIOR,
            ego_inputs: 0,
            ego_dim: 128,
            motion_inputs: 0,
            depth_columns: 1,
            core: CoreKind::Lstm,
            use_rgb: true,
            use_graphs: true,
            length_head: LengthHead::Independent,
            motion_prior: 0.0,
        }
    }

    pub fn small() -> Self {
        NetConfig {
            rgb_dim: 64,
            rgb_convs: vec![[16, 4, 2], [32, 3, 2], [32, 3, 1]],
            use_depth: true,
            depth_convs: vec![[16, 4, 2], [32, 3, 2], [32, 3, 1]],
            depth_dim: 64,
            action_dim: 16,
            stagnation_hidden: 32,
            stagnation_dim: 16,
            type_dim: 16,
            graph_hidden: 32,
            graph_heads: 4,
            graph_layers: 2,
            rel_dim: 16,
            graph_dim: 64,
            core_hidden: 128,
            core_layers: 2,
            head_hidden: 128,
            collision_hidden: 32,
            stop_prior: STOP_PRIOR,
            ego_inputs: 0,
            ego_dim: 128,
            motion_inputs: 0,
            depth_columns: 1,
            core: CoreKind::Lstm,
            use_rgb: true,
            use_graphs: true,
            length_head: LengthHead::Independent,
            motion_prior: 0.0,
        }
    }

    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "small" => Some(Self::small()),
            _ => None,
        }
    }

    /// Width of each head's logits in `space`: the classes of each head, except a
    /// `per_rotation` MH length head, which holds one row of lengths per rotation.
    pub fn head_widths(&self, space: ActionSpace) -> Vec<usize> {
        self.length_head.head_widths(space)
    }

    /// Width of the concatenated state vector fed to the core.
    pub fn state_dim(&self) -> i64 {
        let on = |b: bool, d: i64| if b { d } else { 0 };
        on(self.use_rgb, self.rgb_dim)
            + on(self.use_depth, self.depth_dim)
            + self.action_dim
            + self.stagnation_dim
            + on(self.use_graphs, 2 * self.graph_dim)
            + on(self.ego_inputs > 0, self.ego_dim)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let pos = [
            ("rgb_dim", self.rgb_dim),
            ("depth_dim", self.depth_dim),
            ("action_dim", self.action_dim),
            ("stagnation_hidden", self.stagnation_hidden),
            ("stagnation_dim", self.stagnation_dim),
            ("type_dim", self.type_dim),
            ("graph_hidden", self.graph_hidden),
            ("graph_heads", self.graph_heads),
            ("graph_layers", self.graph_layers),
            ("rel_dim", self.rel_dim),
            ("graph_dim", self.graph_dim),
            ("core_hidden", self.core_hidden),
            ("core_layers", self.core_layers),
            ("head_hidden", self.head_hidden),
            ("collision_hidden", self.collision_hidden),
            ("ego_dim", self.ego_dim),
            ("depth_columns", self.depth_columns),
        ];
        for (k, v) in pos {
            if !(1..=65536).contains(&v) {
                return Err(ConfigError::invalid(format!("net.{k}"), "must be between 1 and 65536"));
            }
        }
        if !(0..=1 << 20).contains(&self.ego_inputs) {
            return Err(ConfigError::invalid("net.ego_inputs", "must be between 0 and 2^20"));
        }
        if self.motion_inputs != 0 {
            use crate::ego_config::{motion_inputs, Extras};
            let (plain, walk) = (motion_inputs(Extras::walk(false)) as i64, motion_inputs(Extras::walk(true)) as i64);
            let ahead = motion_inputs(Extras { walk: true, ahead: true }) as i64;
            if ![plain, walk, ahead].contains(&self.motion_inputs) || self.ego_inputs <= self.motion_inputs {
                return Err(ConfigError::invalid("net.motion_inputs", format!("{}: the per-motion block has {plain} inputs ({walk} with the walk, {ahead} with the look-ahead too), within the egocentric ones ({})", self.motion_inputs, self.ego_inputs)));
            }
            if self.length_head != LengthHead::PerRotation {
                return Err(ConfigError::invalid(
                    "net.length_head",
                    "the per-motion inputs ([env.ego] motions) score (rotation, length) pairs: use \"per_rotation\"",
                ));
            }
        }
        if !(self.motion_prior.is_finite() && (0.0..=1e4).contains(&self.motion_prior)) {
            return Err(ConfigError::invalid("net.motion_prior", "must be between 0 and 10000"));
        }
        if self.motion_prior > 0.0 && self.motion_inputs == 0 {
            return Err(ConfigError::invalid("net.motion_prior", "weighs the per-motion inputs: needs [env.ego] motions = true"));
        }
        if !self.use_graphs && self.ego_inputs == 0 {
            return Err(ConfigError::invalid("net.use_graphs", "false needs the egocentric inputs ([env.ego] enabled): the stagnation signal compares the GSSG embedding or the egocentric one"));
        }
        if !(self.stop_prior > 0.0 && self.stop_prior < 1.0) {
            return Err(ConfigError::invalid("net.stop_prior", "must be a probability in (0, 1)"));
        }
        if self.graph_hidden % self.graph_heads != 0 {
            return Err(ConfigError::invalid("net.graph_hidden", format!("must be a multiple of graph_heads ({})", self.graph_heads)));
        }
        if self.graph_dim % 2 != 0 {
            return Err(ConfigError::invalid("net.graph_dim", "must be even (node pool and edge pool, half each)"));
        }
        for (k, convs) in [("rgb_convs", &self.rgb_convs), ("depth_convs", &self.depth_convs)] {
            if convs.is_empty() || convs.iter().any(|c| c.iter().any(|&x| x < 1)) {
                return Err(ConfigError::invalid(format!("net.{k}"), "needs at least one layer of positive (channels, kernel, stride)"));
            }
        }
        Ok(())
    }

    /// Spatial size left after a conv stack on `size` pixels (0 when it does not fit).
    pub fn conv_output(convs: &[[i64; 3]], size: i64) -> i64 {
        convs.iter().fold(size, |s, c| if s >= c[1] { (s - c[1]) / c[2] + 1 } else { 0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_preset_matches_the_dimension_table() {
        let p = NetConfig::paper();
        assert_eq!(p.state_dim(), 1888);
        assert_eq!(NetConfig { use_depth: false, ..NetConfig::paper() }.state_dim(), 1632);
        assert_eq!(p.core_hidden, 1024);
        assert!(NetConfig::conv_output(&p.depth_convs, 224) > 0);
        assert!(NetConfig::conv_output(&NetConfig::small().depth_convs, 32) > 0);
        p.validate().unwrap();
        NetConfig::small().validate().unwrap();
        let bad = NetConfig { graph_hidden: 30, ..NetConfig::small() };
        assert_eq!(bad.validate().unwrap_err().key(), "net.graph_hidden");
        let lean = NetConfig { use_rgb: false, use_graphs: false, core: CoreKind::Mlp, ..NetConfig::small() };
        assert_eq!(lean.validate().unwrap_err().key(), "net.use_graphs", "without graphs the stagnation signal needs the ego inputs");
        let lean = NetConfig { ego_inputs: 487, ..lean };
        lean.validate().unwrap();
        // The per-motion inputs score (rotation, length) pairs: the length head per rotation.
        let n = crate::ego_config::MOTION_INPUTS as i64;
        let motions = NetConfig { ego_inputs: 487 + n, motion_inputs: n, ..lean.clone() };
        assert_eq!(motions.validate().unwrap_err().key(), "net.length_head");
        NetConfig { length_head: LengthHead::PerRotation, ..motions.clone() }.validate().unwrap();
        NetConfig { length_head: LengthHead::PerRotation, motion_prior: 100.0, ..motions.clone() }.validate().unwrap();
        assert_eq!(NetConfig { motion_prior: 100.0, ..lean.clone() }.validate().unwrap_err().key(), "net.motion_prior");
        for bad in [-1.0, f64::NAN, 1e5] {
            let c = NetConfig { length_head: LengthHead::PerRotation, motion_prior: bad, ..motions.clone() };
            assert_eq!(c.validate().unwrap_err().key(), "net.motion_prior", "{bad}");
        }
        use crate::ego_config::{motion_inputs, Extras};
        for n5 in [motion_inputs(Extras::walk(true)) as i64, motion_inputs(Extras { walk: true, ahead: true }) as i64] {
            NetConfig { length_head: LengthHead::PerRotation, ego_inputs: 487 + n5, motion_inputs: n5, ..motions.clone() }
                .validate()
                .unwrap();
        }
        let short = NetConfig { length_head: LengthHead::PerRotation, motion_inputs: n - 4, ..motions };
        assert_eq!(short.validate().unwrap_err().key(), "net.motion_inputs");
        assert_eq!(NetConfig::small().head_widths(ActionSpace::Mh), vec![24, 21, 2]);
        assert_eq!(lean.state_dim(), 64 + 16 + 16 + 128);
    }
}
