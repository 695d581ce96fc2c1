//! `[env.ego]`: the options of the egocentric observations and of the explorer's frontier
//! (beyond the paper; its configs leave them off), and the layout of the inputs they make:
//! the maps' channels and scalars, the per-motion block, the frontier's default worths.
//! Plain data of the env's config: the env core carries it and checks it, and never reads
//! it; the layer on top builds what it says (`plan::ego`, the maps and the memory;
//! `plan::frontier`, the frontier; `plan::affordance`, the per-motion inputs; `obs`).

use crate::actions::{Action, MH_LENGTHS, MH_ROTATIONS};
use crate::error::ConfigError;
use serde::{Deserialize, Serialize};

/// The names of a scene list, empty for an empty one (validated by `EgoConfig::validate`).
fn scene_names(list: &str) -> Vec<String> {
    if list.trim().is_empty() {
        return Vec::new();
    }
    crate::sources::parse_scene_list(list).unwrap_or_default()
}

/// Map channels: floor seen and free, seen and blocked, visited, node deficit.
pub const MAP_CHANNELS: usize = 4;
/// Scalars after the map: t / T, collided, distance travelled / 2 m.
pub const SCALARS: usize = 3;
/// The default worth of a floor cell of the frontier, against 1 for an edge cell
/// (`floor_worth`, `plan::frontier`).
pub const FLOOR_VALUE: f32 = 1.0;
/// The default worth of a deep cell of the frontier, against 1 for an edge cell (`deep_worth`).
pub const DEEP_VALUE: f32 = 0.1;

/// Inputs per motion (without the walk, `plan::affordance`).
pub const MOTION_FEATURES: usize = 4;
/// Length of a step's per-motion block (without the walk).
pub const MOTION_INPUTS: usize = MH_ROTATIONS * MH_LENGTHS * MOTION_FEATURES;
/// The MH motions, rotation-major.
pub const MOTIONS: usize = MH_ROTATIONS * MH_LENGTHS;

/// Which inputs follow the first four per motion (`walk`, `ahead`; the look-ahead comes
/// after the walk and needs it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Extras {
    pub walk: bool,
    pub ahead: bool,
}

impl Extras {
    /// The walk alone (`walk`), without the look-ahead.
    pub fn walk(walk: bool) -> Extras {
        Extras { walk, ahead: false }
    }
}

/// Inputs per motion with the `extras`.
pub fn features_per_motion(extras: Extras) -> usize {
    MOTION_FEATURES + extras.walk as usize + extras.ahead as usize
}

/// Length of a step's per-motion block with the `extras`.
pub fn motion_inputs(extras: Extras) -> usize {
    MOTIONS * features_per_motion(extras)
}

/// The rotation-major index of an MH motion (`rotation * 21 + length`; `None` for Stop and
/// SH actions), the position of its block in the per-motion inputs.
pub fn motion_index(a: Action) -> Option<usize> {
    match a {
        Action::Multi { rotation, length, stop: false } => Some(rotation as usize * MH_LENGTHS + length as usize),
        _ => None,
    }
}

/// What the egocentric inputs are built from (`[env.ego] sensing`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sensing {
    /// From the simulator: the maps' free and blocked channels read the floor plan, the
    /// per-motion inputs the move table and the cache's views at poses not visited (the
    /// recipes; privileged).
    #[default]
    Privileged,
    /// From the agent's percepts alone (`essg-agent`: its occupancy map from depth, its
    /// detections, its odometry and bump sensor): observation-only.
    Percepts,
}

/// `[env.ego]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EgoConfig {
    pub enabled: bool,
    /// Side of the map in cells (odd: the agent stands in the centre cell).
    pub map_cells: usize,
    /// Cell size, metres.
    pub cell: f32,
    /// How far a look reaches for the map, metres (the visibility distance).
    pub view_distance: f32,
    /// Side of the coarse map in cells (0: none; else odd).
    pub coarse_cells: usize,
    /// Coarse cell size, metres (sampled at about `cell` spacing).
    pub coarse_cell: f32,
    /// Append the per-motion inputs (`affordance`, MH only) after the scalars.
    pub motions: bool,
    /// With `motions`: a fifth input per motion, the explorer's walk (`affordance`): where
    /// no motion gains anything from its own view, which motions the explorer's walk to the
    /// best gain per distance would take (an option beyond the paper).
    pub walk: bool,
    /// With `walk`: a sixth input per motion, the explorer's two-step look-ahead
    /// (`affordance`): what the best second step after the motion adds to its view's score,
    /// so that a student can follow the two-step explorer (an option beyond the paper).
    pub ahead: bool,
    /// The frontier's worth of an unseen floor cell (`frontier::SceneView`), against 1 for an
    /// edge cell: what the explorer and the per-motion inputs count (an option beyond the
    /// paper; 1, the default, as before).
    pub floor_worth: f32,
    /// The frontier's worth of an unseen deep cell, against 1 for an edge cell.
    pub deep_worth: f32,
    /// The share of a cell's objects a view shows, per band of equal width over
    /// `view_distance` from the viewer (`frontier::sight_share`): the frontier then counts a
    /// cell as shown in part, and a later view of it from a better distance is still worth
    /// something (an option beyond the paper; empty, the default: every view shows all of it).
    pub sight: Vec<f32>,
    /// With `sight`: the bands are nested instead of independent (`frontier::Shown`). A view
    /// at a band's distance shows what a view at a nearer band shows and more (the camera's
    /// field reaches lower parts of a counter from farther away: drawers, low shelves), so a
    /// cell keeps the largest share any view has shown of it, and a view adds only what its
    /// share exceeds that by; many near views of a counter then never add up to the far
    /// view its drawers need. `false` (the default): each view shows its share of what is
    /// still unshown, independently of the others (an option beyond the paper).
    pub sight_nested: bool,
    /// What each object the episode has seen adds to the worth of the unseen cells within
    /// `near_cells` of its box centre, as a share of their own worth (`frontier::Shown::note`):
    /// kitchens keep their objects together (counters of drawers, rows of knobs, shelves), so
    /// an unseen cell beside a seen object holds more than one elsewhere. It reads only what
    /// the agent has seen (an option beyond the paper; 0, the default: off).
    pub near_worth: f32,
    /// The Chebyshev radius, in cells, of `near_worth` around a seen object's cell.
    pub near_cells: u32,
    /// The scenes whose labels weigh `near_worth` by the seen object's kind
    /// (`prior::NearPrior`, a scene list as `data.train_scenes` takes; empty, the default: every kind weighs 1). A kind
    /// weighs what its objects have around them in those scenes: the mean number of
    /// ground-truth nodes within `near_cells` of one of them, over the mean of all objects
    /// (stove knobs and drawers come in rows, a fridge or a light switch stands alone).
    pub near_scenes: String,
    /// With K > 0, K inputs after the scalars: the one-hot of the steps the episode has
    /// taken (the last input for K - 1 steps or more), so that a head can act on one step
    /// of the budget exactly (a Stop at a reward's deadline), where `t / T` needs a steep
    /// weight to tell step 24 from step 25. 0 (the default): none.
    pub clock: usize,
    /// What the inputs are built from: `privileged` (the default) or `percepts`
    /// (observation-only: `essg-agent` builds them from what the agent sensed). With
    /// `percepts` the frontier keys above (`floor_worth`, `deep_worth`, `near_*`) shape only
    /// an explorer teacher's privileged frontier; `sight` and `view_distance` both.
    pub sensing: Sensing,
    /// `[env.ego.agent]`: the observation-only agent's options (`sensing = "percepts"`).
    pub agent: essg_agent::AgentConfig,
}

impl Default for EgoConfig {
    fn default() -> Self {
        EgoConfig {
            enabled: false,
            map_cells: 11,
            cell: 0.25,
            view_distance: 1.5,
            coarse_cells: 0,
            coarse_cell: 1.0,
            motions: false,
            walk: false,
            ahead: false,
            floor_worth: FLOOR_VALUE,
            deep_worth: DEEP_VALUE,
            sight: Vec::new(),
            sight_nested: false,
            near_worth: 0.0,
            near_cells: 1,
            near_scenes: String::new(),
            clock: 0,
            sensing: Sensing::Privileged,
            agent: essg_agent::AgentConfig::default(),
        }
    }
}

impl EgoConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.map_cells.is_multiple_of(2) || !(3..=63).contains(&self.map_cells) {
            return Err(ConfigError::invalid("ego.map_cells", format!("{}: use an odd number from 3 to 63", self.map_cells)));
        }
        if !(self.cell >= 0.05 && self.cell <= 2.0) {
            return Err(ConfigError::invalid("ego.cell", format!("{} m: use 0.05 to 2 m", self.cell)));
        }
        if !(self.view_distance > 0.0 && self.view_distance <= 10.0) {
            return Err(ConfigError::invalid("ego.view_distance", format!("{} m: use (0, 10] m", self.view_distance)));
        }
        if self.coarse_cells != 0 && (self.coarse_cells.is_multiple_of(2) || !(3..=63).contains(&self.coarse_cells)) {
            return Err(ConfigError::invalid(
                "ego.coarse_cells",
                format!("{}: use 0 (none) or an odd number from 3 to 63", self.coarse_cells),
            ));
        }
        if self.walk && !self.motions {
            return Err(ConfigError::invalid("ego.walk", "is a per-motion input: needs motions = true"));
        }
        if self.ahead && !self.walk {
            return Err(ConfigError::invalid("ego.ahead", "is the per-motion input after the walk: needs walk = true"));
        }
        for (key, w) in [("ego.floor_worth", self.floor_worth), ("ego.deep_worth", self.deep_worth)] {
            if !(0.0..=1.0).contains(&w) {
                return Err(ConfigError::invalid(key, format!("{w}: use 0 to 1 (an edge cell is worth 1)")));
            }
        }
        if !(self.near_worth >= 0.0 && self.near_worth <= 100.0) {
            return Err(ConfigError::invalid("ego.near_worth", format!("{}: use 0 (off) to 100", self.near_worth)));
        }
        if !(1..=4).contains(&self.near_cells) {
            return Err(ConfigError::invalid("ego.near_cells", format!("{}: use 1 to 4 cells", self.near_cells)));
        }
        if self.clock > 1000 {
            return Err(ConfigError::invalid("ego.clock", format!("{}: use 0 (none) to 1000 steps", self.clock)));
        }
        if self.sight.len() > 16 {
            return Err(ConfigError::invalid("ego.sight", format!("{} bands: use at most 16", self.sight.len())));
        }
        if self.sight_nested && self.sight.is_empty() {
            return Err(ConfigError::invalid("ego.sight_nested", "nests what views show of a cell: needs `sight` bands"));
        }
        if let Some(p) = self.sight.iter().find(|p| !(**p > 0.0 && **p <= 1.0)) {
            return Err(ConfigError::invalid("ego.sight", format!("{p}: each band's share lies in (0, 1]")));
        }
        if !self.near_scenes.trim().is_empty() {
            crate::sources::parse_scene_list(&self.near_scenes).map_err(|e| ConfigError::invalid("ego.near_scenes", e.0))?;
        }
        if self.sensing == Sensing::Percepts {
            if !self.enabled {
                return Err(ConfigError::invalid("ego.sensing", "builds the egocentric inputs: needs enabled = true"));
            }
            if self.ahead {
                return Err(ConfigError::invalid(
                    "ego.ahead",
                    "is the explorer's look-ahead over the floor plan (privileged): not an input of sensing = \"percepts\"",
                ));
            }
            self.agent.check().map_err(|(k, r)| ConfigError::invalid(format!("ego.agent.{k}"), r))?;
        }
        if !(self.coarse_cell >= self.cell && self.coarse_cell <= 8.0) {
            return Err(ConfigError::invalid(
                "ego.coarse_cell",
                format!("{} m: use from `cell` ({} m) to 8 m", self.coarse_cell, self.cell),
            ));
        }
        Ok(())
    }

    /// The scenes the kinds' near weights are learned from (empty: every kind weighs 1).
    pub fn near_scene_names(&self) -> Vec<String> {
        scene_names(&self.near_scenes)
    }

    /// The first of `evaluated` whose labels the frontier reads (the near weights'), with the
    /// key that names it: what a run or an evaluation must refuse.
    pub fn label_leak(&self, evaluated: &[String]) -> Option<(&'static str, String)> {
        self.near_scene_names().into_iter().find(|n| evaluated.contains(n)).map(|n| ("near_scenes", n))
    }

    /// Length of the egocentric vector of a step (0 when off).
    pub fn len(&self) -> usize {
        if self.enabled {
            (self.map_cells * self.map_cells + self.coarse_cells * self.coarse_cells) * MAP_CHANNELS
                + SCALARS
                + self.clock
                + self.motion_len()
        } else {
            0
        }
    }

    /// Length of the per-motion block at the end of the egocentric vector (0 when off).
    pub fn motion_len(&self) -> usize {
        if self.enabled && self.motions {
            motion_inputs(self.extras())
        } else {
            0
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the inputs come from the agent's percepts alone.
    pub fn observation_only(&self) -> bool {
        self.enabled && self.sensing == Sensing::Percepts
    }

    /// The agent's input layout (`essg-agent`), the same as this config's.
    pub fn agent_layout(&self) -> essg_agent::Layout {
        essg_agent::Layout {
            map_cells: self.map_cells,
            cell: self.cell,
            coarse_cells: self.coarse_cells,
            coarse_cell: self.coarse_cell,
            view_distance: self.view_distance,
            sight: self.sight.clone(),
            clock: self.clock,
            motions: self.motions,
            walk: self.walk,
        }
    }

    /// The per-motion inputs after the first four (`walk`, `ahead`).
    pub fn extras(&self) -> Extras {
        Extras { walk: self.walk, ahead: self.ahead }
    }
}
