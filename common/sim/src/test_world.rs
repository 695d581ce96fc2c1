//! Unit tests' worlds: a small cache (0.25 m lattice, no images) of some of the shared real
//! kitchens in a temporary folder, and the world of an environment config over it.

use crate::cache::{build_cache, Cache, CacheParams};
use crate::env::{EnvConfig, World};
use crate::scene::Scene;
use std::path::Path;
use std::sync::Arc;

/// The world of `cfg` over kitchens `FloorPlanN` for each N of `kitchens` (the cache's folder
/// lives as long as the returned guard).
pub(crate) fn real_kitchens(kitchens: &[u32], cfg: EnvConfig) -> (tempfile::TempDir, Arc<World>) {
    let dir = tempfile::tempdir().unwrap();
    let layouts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ithor-kitchens/kitchens");
    let scenes: Vec<Scene> = kitchens
        .iter()
        .map(|n| Scene::load(&layouts.join(format!("FloorPlan{n}.json"))).expect("the shared kitchens beside the checkout"))
        .collect();
    let mut p = CacheParams::small();
    p.image_size = 0;
    let path = dir.path().join("kitchens.lmdb");
    build_cache(&path, &scenes, &p, &|_| {}).unwrap();
    let world = World::new(&Cache::open(&path).unwrap(), cfg).unwrap();
    (dir, world)
}
