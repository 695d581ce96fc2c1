//! Scene layouts: the one scene type every later stage reads, and its loader for the
//! layout JSON schema of `../shared/data/ithor-kitchens/kitchens/FloorPlanN.json`.
//!
//! The real kitchens and the procedural kitchens (`procgen`) both end up as a [`Scene`],
//! so the cache builder and the environment have a single code path. `Scene::to_layout_json`
//! writes the same schema back, which is also the schema the AI2-THOR dump script emits.

use crate::error::LayoutError;
use crate::geom::{Aabb, Vec3};
use crate::vocab::ObjectType;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Height of the simulator's camera above the agent's position (`agent y + 0.675`).
pub const CAMERA_OFFSET_Y: f32 = 0.675;
/// Agent position height above the floor in iTHOR (the agent's `y` is about floor + 0.90).
pub const AGENT_Y_ABOVE_FLOOR: f32 = 0.901;
/// Reachable components of at most this many cells that are not the largest are treated
/// as strays and dropped (the data README lists one such cell in FloorPlan 8, 9 and 10).
pub const MAX_STRAY_COMPONENT: usize = 2;

/// An agent pose in world coordinates: position on the floor plane, heading in degrees
/// (0 = +z, 90 = +x) and camera pitch (`horizon`, positive looks down, as in AI2-THOR).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentPose {
    pub x: f32,
    pub z: f32,
    pub rotation: f32,
    #[serde(default)]
    pub horizon: f32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    pub id: String,
    pub kind: ObjectType,
    pub bbox: Aabb,
    /// Indices (into `Scene::objects`) of the receptacles this object rests in or on.
    pub parents: Vec<u32>,
    pub pickupable: bool,
    pub receptacle: bool,
    pub openable: bool,
    pub is_open: bool,
}

/// A detector's track id for an object of layout id `id` (FNV-1a): the same object keeps
/// it in every view and in a scene changed elsewhere.
pub fn track_id(id: &str) -> u64 {
    id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

impl SceneObject {
    /// The size proxy `s_max` of the soft-visibility model: the largest box extent.
    pub fn max_extent(&self) -> f32 {
        self.bbox.size().max_elem()
    }
}

/// Simulator ground truth shipped with a real kitchen, used to check the visibility model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneLabels {
    /// Objects the simulator reported visible from `agent_start` (90 degree FOV, 1.5 m).
    pub visible_at_start: Option<Vec<u32>>,
    /// Poses from which a recorded trajectory opened an object (it was in view and reach).
    pub interactions: Vec<LabelledPose>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabelledPose {
    pub pose: AgentPose,
    pub object: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub name: String,
    /// Spacing of the `reachable` grid in metres (0.25 for iTHOR).
    pub grid_size: f32,
    /// Room bounding box.
    pub bounds: Aabb,
    /// Height of the floor surface.
    pub floor_y: f32,
    /// The agent's position height (`agent_start.y` in the simulator).
    pub agent_y: f32,
    pub objects: Vec<SceneObject>,
    /// Reachable agent positions `(x, z)` after dropping suspect and stray cells.
    pub reachable: Vec<(f32, f32)>,
    pub agent_start: Option<AgentPose>,
    pub labels: SceneLabels,
    /// What loading dropped or repaired, for `essg-cache inspect`.
    pub notes: Vec<String>,
}

impl Scene {
    /// Camera height in world coordinates.
    pub fn camera_y(&self) -> f32 {
        self.agent_y + CAMERA_OFFSET_Y
    }

    pub fn object_index(&self, id: &str) -> Option<u32> {
        self.objects.iter().position(|o| o.id == id).map(|i| i as u32)
    }

    /// Loads a layout file of the shared iTHOR kitchen schema.
    pub fn load(path: &Path) -> Result<Scene, LayoutError> {
        let text = std::fs::read_to_string(path).map_err(|source| LayoutError::Io { file: path.to_path_buf(), source })?;
        Scene::from_json_str(&text, path)
    }

    /// Parses and validates layout JSON; `file` only names the source in errors.
    pub fn from_json_str(text: &str, file: &Path) -> Result<Scene, LayoutError> {
        let raw: RawLayout = serde_json::from_str(text).map_err(|e| json_error(e, file))?;
        raw.into_scene(file)
    }

    /// Writes the scene in the layout schema it was read from (the subset this project reads).
    pub fn to_layout_json(&self) -> serde_json::Value {
        let objects: Vec<serde_json::Value> = self
            .objects
            .iter()
            .map(|o| {
                serde_json::json!({
                    "objectId": o.id,
                    "objectType": o.kind.name(),
                    "aabb": box_json(&o.bbox),
                    "parentReceptacles": o.parents.iter().map(|&p| self.objects[p as usize].id.clone()).collect::<Vec<_>>(),
                    "pickupable": o.pickupable,
                    "receptacle": o.receptacle,
                    "openable": o.openable,
                    "isOpen": o.is_open,
                })
            })
            .collect();
        let mut v = serde_json::json!({
            "scene": self.name,
            "grid_size": self.grid_size,
            "scene_bounds": box_json(&self.bounds),
            "reachable": self.reachable.iter().map(|&(x, z)| serde_json::json!([x, z, "G"])).collect::<Vec<_>>(),
            "reachable_inside_v5_floor_object_aabb": [],
            "objects": objects,
        });
        if let Some(a) = self.agent_start {
            v["agent_start"] = serde_json::json!({"x": a.x, "y": self.agent_y, "z": a.z, "rotation": a.rotation, "horizon": a.horizon});
        }
        v
    }
}

fn json_error(e: serde_json::Error, file: &Path) -> LayoutError {
    if e.is_eof() {
        LayoutError::Truncated { file: file.to_path_buf(), line: e.line(), column: e.column() }
    } else {
        LayoutError::Malformed { file: file.to_path_buf(), message: e.to_string() }
    }
}

// ---- raw schema -------------------------------------------------------------------------

#[derive(Deserialize)]
struct RawXyz {
    x: f64,
    y: f64,
    z: f64,
}

impl From<&RawXyz> for Vec3 {
    fn from(r: &RawXyz) -> Vec3 {
        Vec3::new(r.x as f32, r.y as f32, r.z as f32)
    }
}

/// A box from a centre and size read in double precision, so that boxes written by
/// `to_layout_json` (centre and size computed in f64 from the f32 corners) read back exactly.
fn box_from(c: &RawXyz, s: &RawXyz) -> Aabb {
    let lo = |c: f64, s: f64| (c - s / 2.0) as f32;
    let hi = |c: f64, s: f64| (c + s / 2.0) as f32;
    Aabb { min: Vec3::new(lo(c.x, s.x), lo(c.y, s.y), lo(c.z, s.z)), max: Vec3::new(hi(c.x, s.x), hi(c.y, s.y), hi(c.z, s.z)) }
}

fn box_json(b: &Aabb) -> serde_json::Value {
    let c = |a: f32, b: f32| (a as f64 + b as f64) / 2.0;
    let s = |a: f32, b: f32| b as f64 - a as f64;
    serde_json::json!({
        "center": {"x": c(b.min.x, b.max.x), "y": c(b.min.y, b.max.y), "z": c(b.min.z, b.max.z)},
        "size": {"x": s(b.min.x, b.max.x), "y": s(b.min.y, b.max.y), "z": s(b.min.z, b.max.z)},
    })
}

#[derive(Deserialize)]
struct RawBox {
    center: RawXyz,
    size: RawXyz,
}

#[derive(Deserialize)]
struct RawStart {
    x: f32,
    y: f32,
    z: f32,
    #[serde(default)]
    rotation: f32,
    #[serde(default)]
    horizon: f32,
}

#[derive(Deserialize)]
struct RawObject {
    #[serde(rename = "objectId")]
    id: String,
    #[serde(rename = "objectType")]
    kind: String,
    aabb: RawBox,
    #[serde(rename = "parentReceptacles", default)]
    parents: Option<Vec<String>>,
    #[serde(default)]
    pickupable: bool,
    #[serde(default)]
    receptacle: bool,
    #[serde(default)]
    openable: bool,
    #[serde(rename = "isOpen", default)]
    is_open: bool,
}

#[derive(Deserialize)]
struct RawInteraction {
    #[serde(rename = "objectId_v5")]
    object: Option<String>,
    x: f32,
    z: f32,
    rotation: f32,
    #[serde(default)]
    horizon: f32,
}

#[derive(Deserialize)]
struct RawLayout {
    scene: String,
    grid_size: f32,
    #[serde(default)]
    agent_start: Option<RawStart>,
    #[serde(default)]
    scene_bounds: Option<RawBox>,
    reachable: Vec<Vec<serde_json::Value>>,
    #[serde(default)]
    reachable_inside_v5_floor_object_aabb: Vec<Vec<serde_json::Value>>,
    #[serde(default)]
    visible_at_start: HashMap<String, Vec<String>>,
    #[serde(default)]
    alfred_openable_interaction_poses: Vec<RawInteraction>,
    objects: Vec<RawObject>,
}

fn cell_xz(v: &[serde_json::Value]) -> Option<(f32, f32)> {
    let x = v.first()?.as_f64()? as f32;
    let z = v.get(1)?.as_f64()? as f32;
    (x.is_finite() && z.is_finite()).then_some((x, z))
}

impl RawLayout {
    fn into_scene(self, file: &Path) -> Result<Scene, LayoutError> {
        let invalid = |problem: String| LayoutError::Invalid { file: file.to_path_buf(), problem };
        if !(self.grid_size.is_finite() && self.grid_size > 0.01) {
            return Err(invalid(format!("grid_size {} is not a positive length", self.grid_size)));
        }
        let mut notes = Vec::new();

        // Objects: types from the vocabulary, finite non-negative boxes, unique ids.
        let mut index: HashMap<String, u32> = HashMap::new();
        for (i, o) in self.objects.iter().enumerate() {
            if index.insert(o.id.clone(), i as u32).is_some() {
                return Err(LayoutError::BadObject {
                    file: file.to_path_buf(),
                    object_id: o.id.clone(),
                    problem: "the id appears twice".into(),
                });
            }
        }
        let mut objects = Vec::with_capacity(self.objects.len());
        for o in &self.objects {
            let kind = ObjectType::from_name(&o.kind).ok_or_else(|| LayoutError::UnknownObjectType {
                file: file.to_path_buf(),
                object_id: o.id.clone(),
                object_type: o.kind.clone(),
            })?;
            let c: Vec3 = (&o.aabb.center).into();
            let s: Vec3 = (&o.aabb.size).into();
            if !c.is_finite() || !s.is_finite() || s.x < 0.0 || s.y < 0.0 || s.z < 0.0 {
                return Err(LayoutError::BadObject {
                    file: file.to_path_buf(),
                    object_id: o.id.clone(),
                    problem: format!("box centre {c:?} size {s:?} is not finite and non-negative"),
                });
            }
            let mut parents = Vec::new();
            for p in o.parents.iter().flatten() {
                match index.get(p) {
                    Some(&j) => parents.push(j),
                    None => notes.push(format!("{}: parent {p} is not in the layout; ignored", o.id)),
                }
            }
            objects.push(SceneObject {
                id: o.id.clone(),
                kind,
                bbox: box_from(&o.aabb.center, &o.aabb.size),
                parents,
                pickupable: o.pickupable,
                receptacle: o.receptacle,
                openable: o.openable,
                is_open: o.is_open,
            });
        }
        if objects.is_empty() {
            return Err(invalid("the layout has no objects".into()));
        }

        let floor_y = objects.iter().filter(|o| o.kind.is("Floor")).map(|o| o.bbox.max.y).fold(f32::NAN, f32::max);
        let bounds = match &self.scene_bounds {
            Some(b) => {
                let (c, s): (Vec3, Vec3) = ((&b.center).into(), (&b.size).into());
                if !c.is_finite() || !s.is_finite() || s.x <= 0.0 || s.z <= 0.0 {
                    return Err(invalid(format!("scene_bounds centre {c:?} size {s:?} is not a box")));
                }
                box_from(&b.center, &b.size)
            }
            None => {
                notes.push("no scene_bounds: using the union of the object boxes".into());
                objects.iter().skip(1).fold(objects[0].bbox, |a, o| Aabb {
                    min: Vec3::new(a.min.x.min(o.bbox.min.x), a.min.y.min(o.bbox.min.y), a.min.z.min(o.bbox.min.z)),
                    max: Vec3::new(a.max.x.max(o.bbox.max.x), a.max.y.max(o.bbox.max.y), a.max.z.max(o.bbox.max.z)),
                })
            }
        };
        let floor_y = if floor_y.is_finite() { floor_y } else { bounds.min.y };
        let agent_y = self.agent_start.as_ref().map(|a| a.y).unwrap_or(floor_y + AGENT_Y_ABOVE_FLOOR);

        // Reachable cells: parse, drop the suspect ones, keep the main component.
        let mut cells = Vec::with_capacity(self.reachable.len());
        for (i, c) in self.reachable.iter().enumerate() {
            cells.push(cell_xz(c).ok_or_else(|| invalid(format!("reachable[{i}] is not an [x, z, ...] pair of numbers")))?);
        }
        if cells.is_empty() {
            return Err(LayoutError::EmptyReachable { file: file.to_path_buf(), detail: String::new() });
        }
        let suspect: Vec<(f32, f32)> = self.reachable_inside_v5_floor_object_aabb.iter().filter_map(|c| cell_xz(c)).collect();
        let before = cells.len();
        cells.retain(|c| !suspect.iter().any(|s| (s.0 - c.0).abs() < 1e-3 && (s.1 - c.1).abs() < 1e-3));
        if cells.len() < before {
            notes.push(format!("dropped {} reachable cells inside floor-standing object boxes", before - cells.len()));
        }
        if cells.is_empty() {
            return Err(LayoutError::EmptyReachable {
                file: file.to_path_buf(),
                detail: " after dropping the cells inside floor-standing object boxes".into(),
            });
        }
        let reachable = main_component(&cells, self.grid_size, file, &mut notes)?;

        let agent_start = self.agent_start.as_ref().map(|a| AgentPose { x: a.x, z: a.z, rotation: a.rotation, horizon: a.horizon });

        let mut labels = SceneLabels::default();
        if let Some(ids) = self.visible_at_start.get("fov90_dist1.5") {
            let mut v = Vec::new();
            for id in ids {
                match index.get(id) {
                    Some(&j) => v.push(j),
                    None => notes.push(format!("visible_at_start names {id}, not in the layout; ignored")),
                }
            }
            labels.visible_at_start = Some(v);
        }
        for p in &self.alfred_openable_interaction_poses {
            if let Some(&object) = p.object.as_ref().and_then(|id| index.get(id)) {
                labels
                    .interactions
                    .push(LabelledPose { pose: AgentPose { x: p.x, z: p.z, rotation: p.rotation, horizon: p.horizon }, object });
            }
        }

        Ok(Scene { name: self.scene, grid_size: self.grid_size, bounds, floor_y, agent_y, objects, reachable, agent_start, labels, notes })
    }
}

/// Keeps the largest 4-connected component of the reachable grid; smaller components of
/// at most [`MAX_STRAY_COMPONENT`] cells are dropped with a note, larger ones are an error.
fn main_component(cells: &[(f32, f32)], grid: f32, file: &Path, notes: &mut Vec<String>) -> Result<Vec<(f32, f32)>, LayoutError> {
    let key = |c: (f32, f32)| ((c.0 / grid).round() as i64, (c.1 / grid).round() as i64);
    let mut at: HashMap<(i64, i64), usize> = HashMap::new();
    for (i, &c) in cells.iter().enumerate() {
        at.entry(key(c)).or_insert(i);
    }
    let mut comp = vec![usize::MAX; cells.len()];
    let mut sizes = Vec::new();
    for start in 0..cells.len() {
        if comp[start] != usize::MAX || at.get(&key(cells[start])) != Some(&start) {
            continue;
        }
        let id = sizes.len();
        let mut stack = vec![start];
        comp[start] = id;
        let mut n = 0;
        while let Some(i) = stack.pop() {
            n += 1;
            let (kx, kz) = key(cells[i]);
            for (dx, dz) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                if let Some(&j) = at.get(&(kx + dx, kz + dz)) {
                    if comp[j] == usize::MAX {
                        comp[j] = id;
                        stack.push(j);
                    }
                }
            }
        }
        sizes.push(n);
    }
    let main = (0..sizes.len()).max_by_key(|&i| sizes[i]).unwrap_or(0);
    let others: Vec<usize> = (0..sizes.len()).filter(|&i| i != main).map(|i| sizes[i]).collect();
    if others.iter().any(|&s| s > MAX_STRAY_COMPONENT) {
        let mut all = sizes.clone();
        all.sort_unstable_by(|a, b| b.cmp(a));
        return Err(LayoutError::DisconnectedReachable { file: PathBuf::from(file), sizes: all, max_stray: MAX_STRAY_COMPONENT });
    }
    let dropped: usize = others.iter().sum();
    if dropped > 0 {
        notes.push(format!("dropped {dropped} stray reachable cells not connected to the main area"));
    }
    Ok((0..cells.len()).filter(|&i| comp[i] == main && at.get(&key(cells[i])) == Some(&i)).map(|i| cells[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINI: &str = r#"{"scene":"Mini","grid_size":0.25,
      "scene_bounds":{"center":{"x":0,"y":1.25,"z":0},"size":{"x":4,"y":2.5,"z":4}},
      "agent_start":{"x":0,"y":0.9,"z":0,"rotation":90,"horizon":0},
      "reachable":[[0,0,"L"],[0.25,0,"L"],[0.5,0,"L"]],
      "objects":[{"objectId":"Floor|1","objectType":"Floor","aabb":{"center":{"x":0,"y":-0.05,"z":0},"size":{"x":4,"y":0.1,"z":4}}},
                 {"objectId":"Apple|1","objectType":"Apple","parentReceptacles":["Floor|1"],"aabb":{"center":{"x":1,"y":0.05,"z":1},"size":{"x":0.1,"y":0.1,"z":0.1}}}]}"#;

    #[test]
    fn loads_a_minimal_layout() {
        let s = Scene::from_json_str(MINI, Path::new("mini.json")).unwrap();
        assert_eq!(s.objects.len(), 2);
        assert_eq!(s.objects[1].parents, vec![0]);
        assert_eq!(s.reachable.len(), 3);
        assert!((s.floor_y - 0.0).abs() < 1e-6);
        assert!((s.camera_y() - 1.575).abs() < 1e-5);
    }

    #[test]
    fn truncated_json_is_named_truncated() {
        let cut = &MINI[..MINI.len() / 2];
        match Scene::from_json_str(cut, Path::new("cut.json")) {
            Err(e @ LayoutError::Truncated { .. }) => assert!(e.to_string().contains("cut.json")),
            other => panic!("expected Truncated, got {other:?}"),
        }
    }

    #[test]
    fn unknown_type_is_refused_with_its_name() {
        let bad = MINI.replace("\"Apple\"", "\"Spaceship\"");
        let e = Scene::from_json_str(&bad, Path::new("x.json")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("Spaceship") && msg.contains("Apple|1") && msg.contains("x.json"), "{msg}");
    }

    #[test]
    fn empty_and_disconnected_reachable_sets_are_refused() {
        let empty = MINI.replace(r#"[[0,0,"L"],[0.25,0,"L"],[0.5,0,"L"]]"#, "[]");
        assert!(matches!(Scene::from_json_str(&empty, Path::new("e.json")), Err(LayoutError::EmptyReachable { .. })));
        let split = MINI.replace(
            r#"[[0,0,"L"],[0.25,0,"L"],[0.5,0,"L"]]"#,
            r#"[[0,0,"L"],[0.25,0,"L"],[0.5,0,"L"],[1.5,1.5,"L"],[1.75,1.5,"L"],[1.5,1.75,"L"]]"#,
        );
        match Scene::from_json_str(&split, Path::new("d.json")) {
            Err(LayoutError::DisconnectedReachable { sizes, .. }) => assert_eq!(sizes, vec![3, 3]),
            other => panic!("expected DisconnectedReachable, got {other:?}"),
        }
        let stray = MINI.replace(r#"[0.5,0,"L"]]"#, r#"[0.5,0,"L"],[1.5,1.5,"L"]]"#);
        let s = Scene::from_json_str(&stray, Path::new("s.json")).unwrap();
        assert_eq!(s.reachable.len(), 3);
        assert!(s.notes.iter().any(|n| n.contains("stray")));
    }

    #[test]
    fn malformed_fields_are_named() {
        let bad = MINI.replace(r#""grid_size":0.25"#, r#""grid_size":"big""#);
        let e = Scene::from_json_str(&bad, Path::new("m.json")).unwrap_err();
        assert!(matches!(e, LayoutError::Malformed { .. }), "{e}");
        let neg = MINI.replace(r#""size":{"x":0.1,"y":0.1,"z":0.1}"#, r#""size":{"x":-0.1,"y":0.1,"z":0.1}"#);
        let e = Scene::from_json_str(&neg, Path::new("m.json")).unwrap_err();
        assert!(e.to_string().contains("Apple|1"), "{e}");
    }

    #[test]
    fn layout_json_round_trips() {
        let s = Scene::from_json_str(MINI, Path::new("mini.json")).unwrap();
        let text = s.to_layout_json().to_string();
        let t = Scene::from_json_str(&text, Path::new("again.json")).unwrap();
        assert_eq!(s.objects, t.objects);
        assert_eq!(s.reachable, t.reachable);
    }
}
