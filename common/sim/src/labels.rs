//! Checking the visibility model against the simulator's own labels shipped with the real
//! kitchens: the objects reported visible from `agent_start` (90 degree FOV, 1.5 m), and
//! the recorded interaction poses (the object was in view and within reach there; those are
//! positives only, so they measure recall).

use crate::error::LayoutError;
use crate::freespace::{FreeSpace, LatticeParams};
use crate::scene::{AgentPose, Scene};
use crate::visibility::{ViewParams, VisibilityModel};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

/// Confusion counts of predicted against labelled visible objects.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    pub true_pos: usize,
    pub false_pos: usize,
    pub false_neg: usize,
}

impl Counts {
    pub fn precision(&self) -> f64 {
        let d = self.true_pos + self.false_pos;
        if d == 0 {
            1.0
        } else {
            self.true_pos as f64 / d as f64
        }
    }
    pub fn recall(&self) -> f64 {
        let d = self.true_pos + self.false_neg;
        if d == 0 {
            1.0
        } else {
            self.true_pos as f64 / d as f64
        }
    }
    pub fn add(&mut self, o: Counts) {
        self.true_pos += o.true_pos;
        self.false_pos += o.false_pos;
        self.false_neg += o.false_neg;
    }
}

/// Result of checking one scene.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct SceneCheck {
    pub scene: String,
    /// Against `visible_at_start.fov90_dist1.5`, when the scene has it.
    pub at_start: Option<Counts>,
    /// Interaction poses: (labelled, predicted visible).
    pub interactions: (usize, usize),
}

/// One interaction sample of the ALFRED file: a pose and the object acted on.
#[derive(Clone, Debug, Deserialize)]
pub struct InteractionSample {
    pub scene: String,
    pub x: f32,
    pub z: f32,
    pub rotation: f32,
    pub horizon: f32,
    #[serde(rename = "objectId")]
    pub object_id: String,
    #[serde(default)]
    pub target_object_id_v5: Option<String>,
}

/// Reads `alfred_interaction_poses_kitchens.json.gz`, grouped by scene.
pub fn read_interactions(path: &Path) -> Result<HashMap<String, Vec<InteractionSample>>, LayoutError> {
    let io = |source: std::io::Error| LayoutError::Io { file: path.to_path_buf(), source };
    let f = std::fs::File::open(path).map_err(io)?;
    let mut text = String::new();
    flate2::read::GzDecoder::new(f).read_to_string(&mut text).map_err(io)?;
    #[derive(Deserialize)]
    struct Raw {
        scene: String,
        x: f32,
        z: f32,
        rotation: f32,
        #[serde(default)]
        horizon: f32,
        #[serde(rename = "objectId")]
        object_id: String,
        #[serde(rename = "target_objectId_v5", default)]
        target: Option<String>,
    }
    let raw: Vec<Raw> =
        serde_json::from_str(&text).map_err(|e| LayoutError::Malformed { file: path.to_path_buf(), message: e.to_string() })?;
    let mut out: HashMap<String, Vec<InteractionSample>> = HashMap::new();
    for r in raw {
        out.entry(r.scene.clone()).or_default().push(InteractionSample {
            scene: r.scene,
            x: r.x,
            z: r.z,
            rotation: r.rotation,
            horizon: r.horizon,
            object_id: r.object_id,
            target_object_id_v5: r.target,
        });
    }
    Ok(out)
}

/// Checks one scene. `extra` are interaction samples of this scene from the ALFRED file
/// (the object is looked up by its 5.0 id, falling back to the recorded id).
pub fn check_scene(scene: &Scene, lattice: &LatticeParams, view: &ViewParams, extra: &[InteractionSample]) -> SceneCheck {
    let space = FreeSpace::build(scene, lattice);
    let model = VisibilityModel::new(scene, &space, view);
    let visible_from =
        |p: &AgentPose| -> Vec<u32> { model.visible(&model.camera(p.x, p.z, p.rotation, p.horizon)).iter().map(|s| s.object).collect() };
    let at_start = match (&scene.labels.visible_at_start, &scene.agent_start) {
        (Some(truth), Some(start)) => {
            let pred = visible_from(&AgentPose { horizon: 0.0, ..*start });
            let tp = pred.iter().filter(|o| truth.contains(o)).count();
            Some(Counts { true_pos: tp, false_pos: pred.len() - tp, false_neg: truth.len() - tp })
        }
        _ => None,
    };
    let mut labelled = 0;
    let mut hit = 0;
    let mut poses: Vec<(AgentPose, u32)> = scene.labels.interactions.iter().map(|l| (l.pose, l.object)).collect();
    for s in extra {
        let id = s.target_object_id_v5.as_deref().unwrap_or(&s.object_id);
        if let Some(o) = scene.object_index(id) {
            poses.push((AgentPose { x: s.x, z: s.z, rotation: s.rotation, horizon: s.horizon }, o));
        }
    }
    for (p, o) in poses {
        labelled += 1;
        if visible_from(&p).contains(&o) {
            hit += 1;
        }
    }
    SceneCheck { scene: scene.name.clone(), at_start, interactions: (labelled, hit) }
}
