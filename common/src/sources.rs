//! Where scenes come from: the real kitchens read by path, or procedural kitchens.
//!
//! Scene lists are written as ranges of FloorPlan numbers (`1-27`, `28-30`, `1,5,9-12`) or
//! as explicit names (`FloorPlan28,Proc0003`).

use crate::error::LayoutError;
use crate::procgen::{self, ProcgenConfig};
use crate::scene::Scene;
use std::path::{Path, PathBuf};

/// The paper's split.
pub const TRAIN_SCENES: &str = "1-27";
pub const HELDOUT_SCENES: &str = "28-30";

/// Expands a scene list into names (`12` and ranges become `FloorPlanN`).
pub fn parse_scene_list(spec: &str) -> Result<Vec<String>, String> {
    let mut out = Vec::new();
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        if let Some((a, b)) = part.split_once('-') {
            let (a, b): (u32, u32) = match (a.trim().parse(), b.trim().parse()) {
                (Ok(a), Ok(b)) if a <= b => (a, b),
                _ => return Err(format!("scene range {part:?} is not `first-last` with first <= last")),
            };
            out.extend((a..=b).map(|i| format!("FloorPlan{i}")));
        } else if let Ok(i) = part.parse::<u32>() {
            out.push(format!("FloorPlan{i}"));
        } else if part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            out.push(part.to_string());
        } else {
            return Err(format!("scene {part:?} is neither a number, a range nor a name"));
        }
    }
    if out.is_empty() {
        return Err(format!("scene list {spec:?} names no scene"));
    }
    Ok(out)
}

/// Loads `DIR/NAME.json` for every name.
pub fn load_layouts(dir: &Path, names: &[String]) -> Result<Vec<Scene>, LayoutError> {
    names.iter().map(|n| Scene::load(&dir.join(format!("{n}.json")))).collect()
}

/// The folder of the real kitchens next to a checkout (`../shared/data/ithor-kitchens/kitchens`).
pub fn default_kitchens_dir() -> PathBuf {
    PathBuf::from("../shared/data/ithor-kitchens/kitchens")
}

/// `count` procedural kitchens `Proc0000..` from `seed`.
pub fn procedural(cfg: &ProcgenConfig, count: usize, seed: u64) -> Vec<Scene> {
    (0..count as u64).map(|i| procgen::generate_named(cfg, seed.wrapping_add(i), &procgen::proc_name(i))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_lists_expand() {
        assert_eq!(parse_scene_list("28-30").unwrap(), vec!["FloorPlan28", "FloorPlan29", "FloorPlan30"]);
        assert_eq!(parse_scene_list("1, Proc0002").unwrap(), vec!["FloorPlan1", "Proc0002"]);
        assert!(parse_scene_list("5-2").is_err());
        assert!(parse_scene_list("a/b").is_err());
        assert!(parse_scene_list(" , ").is_err());
    }
}
