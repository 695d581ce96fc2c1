//! Reading a cache: open and validate it, hold the per-pose visibility and edges of every
//! scene in compact arrays for the environment, and serve images from the memory map.

use super::format::*;
use super::lmdb::{self, Db};
use crate::error::CacheError;
use crate::error::RecordError;
use crate::visibility::Sighting;
use heed::Env;
use std::path::{Path, PathBuf};

/// One scene of an open cache.
pub struct CachedScene {
    pub index: u16,
    pub record: SceneRecord,
    /// Sightings of pose `k` are `sightings[vis_off[k]..vis_off[k + 1]]`.
    pub vis_off: Vec<u32>,
    pub sightings: Vec<Sighting>,
    /// LSSG edge ids (into `record.gt_edges`) of pose `k`: `edges[edge_off[k]..edge_off[k + 1]]`.
    pub edge_off: Vec<u32>,
    pub edges: Vec<u32>,
}

impl CachedScene {
    pub fn name(&self) -> &str {
        &self.record.scene.name
    }
    pub fn num_poses(&self) -> usize {
        self.vis_off.len() - 1
    }
    pub fn pose_sightings(&self, pose: u32) -> &[Sighting] {
        &self.sightings[self.vis_off[pose as usize] as usize..self.vis_off[pose as usize + 1] as usize]
    }
    pub fn pose_edges(&self, pose: u32) -> &[u32] {
        &self.edges[self.edge_off[pose as usize] as usize..self.edge_off[pose as usize + 1] as usize]
    }
}

/// An open, validated cache.
pub struct Cache {
    env: Env,
    poses: Db,
    pub path: PathBuf,
    pub meta: CacheMeta,
    pub scenes: Vec<CachedScene>,
}

/// Runs `f` on the decoded record of a pose of the cache at `path`, read from the memory map.
fn with_record<T>(
    env: &Env,
    poses: Db,
    path: &Path,
    scene: usize,
    pose: u32,
    f: impl FnOnce(&PoseRecord<'_>) -> Result<T, RecordError>,
) -> Result<T, CacheError> {
    let corrupt = |problem: String| CacheError::Corrupt { file: path.to_path_buf(), problem: format!("pose {scene}/{pose}: {problem}") };
    let lm = |e: heed::Error| CacheError::Lmdb { file: path.to_path_buf(), message: e.to_string() };
    let r = env.read_txn().map_err(lm)?;
    let v = poses.get(&r, &pose_key(scene as u16, pose)).map_err(lm)?.ok_or_else(|| corrupt("the record is missing".into()))?;
    let rec = decode_pose(v).map_err(|e| corrupt(e.0))?;
    f(&rec).map_err(|e| corrupt(e.0))
}

/// The depth frames of an open cache's poses (`Cache::depth_reader`), cheap to clone and
/// shared by the envs of a world.
#[derive(Clone)]
pub struct DepthReader {
    env: Env,
    poses: Db,
    path: PathBuf,
    /// Side of the square frames, pixels.
    pub size: u32,
}

impl std::fmt::Debug for DepthReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DepthReader({}, {} px)", self.path.display(), self.size)
    }
}

impl DepthReader {
    /// The depth frame of a pose in metres (row-major, `size * size` values).
    pub fn read(&self, scene: usize, pose: u32, out: &mut [f32]) -> Result<(), CacheError> {
        with_record(&self.env, self.poses, &self.path, scene, pose, |rec| {
            let block = rec.images()?;
            depth_from_mm(rec.depth_of(&block).ok_or("the cache stores no depth images")?, out)?;
            Ok(())
        })
    }
}

/// Result of `Cache::verify`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct VerifyReport {
    pub content_hash: String,
    pub scenes: usize,
    pub poses: usize,
}

impl Cache {
    /// Opens and validates the cache at `path`: format version, every scene and pose
    /// record decodes, indices are in range, and image sizes match the parameters.
    pub fn open(path: &Path) -> Result<Cache, CacheError> {
        let env = lmdb::open_read(path)?;
        let meta = lmdb::read_meta(&env, path)?;
        let corrupt = |problem: String| CacheError::Corrupt { file: path.to_path_buf(), problem };
        let scenes_db = lmdb::open_db(&env, path, DB_SCENES)?.ok_or_else(|| corrupt("no scene database".into()))?;
        let poses = lmdb::open_db(&env, path, DB_POSES)?.ok_or_else(|| corrupt("no pose database".into()))?;
        let r = env.read_txn().map_err(|e| CacheError::Lmdb { file: path.to_path_buf(), message: e.to_string() })?;
        let lm = |e: heed::Error| CacheError::Lmdb { file: path.to_path_buf(), message: e.to_string() };
        let mut scenes = Vec::with_capacity(meta.scenes.len());
        let size = meta.params.image_size as u16;
        for (si, summary) in meta.scenes.iter().enumerate() {
            let si16 = si as u16;
            let bytes = scenes_db
                .get(&r, &scene_key(si16))
                .map_err(lm)?
                .ok_or_else(|| corrupt(format!("scene record {si} ({}) is missing", summary.name)))?;
            let record: SceneRecord =
                rmp_serde::from_slice(bytes).map_err(|e| corrupt(format!("scene record {si} ({}): {e}", summary.name)))?;
            record.space.check().map_err(|p| corrupt(format!("scene {}: {p}", summary.name)))?;
            let n_obj = record.scene.objects.len() as u32;
            let n_edges = record.gt_edges.len() as u32;
            if record.gt_nodes.iter().any(|&o| o >= n_obj) || record.gt_edges.iter().any(|e| e.0 >= n_obj || e.1 >= n_obj) {
                return Err(corrupt(format!("scene {}: ground-truth graph names an object outside the scene", summary.name)));
            }
            let n = record.space.num_poses();
            let mut vis_off = Vec::with_capacity(n + 1);
            let mut edge_off = Vec::with_capacity(n + 1);
            let mut sightings = Vec::new();
            let mut edges = Vec::new();
            vis_off.push(0);
            edge_off.push(0);
            let mut expect = 0u32;
            for item in poses.prefix_iter(&r, &scene_key(si16)).map_err(lm)? {
                let (k, v) = item.map_err(lm)?;
                if k.len() != 6 {
                    return Err(corrupt(format!("scene {}: pose key of {} bytes", summary.name, k.len())));
                }
                let pose = u32::from_be_bytes([k[2], k[3], k[4], k[5]]);
                if pose != expect {
                    return Err(corrupt(format!("scene {}: pose record {expect} is missing (next key is pose {pose})", summary.name)));
                }
                let rec = decode_pose(v).map_err(|p| corrupt(format!("scene {} pose {pose}: {p}", summary.name)))?;
                if rec.sightings.iter().any(|s| s.object >= n_obj) || rec.edges.iter().any(|&e| e >= n_edges) {
                    return Err(corrupt(format!("scene {} pose {pose}: names an object or edge outside the scene", summary.name)));
                }
                let nf = rec.features.map_or(0, |f| f.len() / 4);
                if nf != meta.feature_dim as usize {
                    return Err(corrupt(format!("scene {} pose {pose}: {nf} features, the cache says {}", summary.name, meta.feature_dim)));
                }
                if (rec.has_depth || rec.has_rgb) && (rec.width != size || rec.height != size) {
                    return Err(corrupt(format!(
                        "scene {} pose {pose}: {}x{} image, the cache says {size}",
                        summary.name, rec.width, rec.height
                    )));
                }
                sightings.extend_from_slice(&rec.sightings);
                edges.extend_from_slice(&rec.edges);
                vis_off.push(sightings.len() as u32);
                edge_off.push(edges.len() as u32);
                expect += 1;
            }
            if expect as usize != n {
                return Err(corrupt(format!("scene {}: {expect} pose records, its lattice has {n} poses", summary.name)));
            }
            scenes.push(CachedScene { index: si16, record, vis_off, sightings, edge_off, edges });
        }
        drop(r);
        Ok(Cache { env, poses, path: path.to_path_buf(), meta, scenes })
    }

    /// Index of the scene named `name`.
    pub fn scene_index(&self, name: &str) -> Result<usize, CacheError> {
        self.scenes.iter().position(|s| s.name() == name).ok_or_else(|| CacheError::UnknownScene {
            file: self.path.clone(),
            scene: name.to_string(),
            available: self.scenes.iter().map(|s| s.name()).collect::<Vec<_>>().join(", "),
        })
    }

    /// Runs `f` on the decoded record of a pose, read from the memory map.
    fn with_record<T>(&self, scene: usize, pose: u32, f: impl FnOnce(&PoseRecord<'_>) -> Result<T, RecordError>) -> Result<T, CacheError> {
        with_record(&self.env, self.poses, &self.path, scene, pose, f)
    }

    /// A handle on the depth frames of the cache's poses, for the agent's depth sensor
    /// (`sensors`): `None` when the cache stores no depth.
    pub fn depth_reader(&self) -> Option<DepthReader> {
        self.meta.params.stores_depth().then(|| DepthReader {
            env: self.env.clone(),
            poses: self.poses,
            path: self.path.clone(),
            size: self.meta.params.image_size,
        })
    }

    /// Copies the images of a pose out of the memory map: depth in metres (row-major) and
    /// RGB bytes. Either output may be skipped by passing `None`.
    pub fn read_images(&self, scene: usize, pose: u32, depth_m: Option<&mut [f32]>, rgb: Option<&mut [u8]>) -> Result<(), CacheError> {
        self.with_record(scene, pose, |rec| {
            let block = rec.images()?;
            if let Some(out) = depth_m {
                depth_from_mm(rec.depth_of(&block).ok_or("the cache stores no depth images")?, out)?;
            }
            if let Some(out) = rgb {
                let c = rec.rgb_of(&block).ok_or("the cache stores no RGB images")?;
                if out.len() != c.len() {
                    return Err(format!("RGB buffer of {} bytes for a {}-byte image", out.len(), c.len()).into());
                }
                out.copy_from_slice(c);
            }
            Ok(())
        })
    }

    /// Copies the frozen-backbone features of a pose (`meta.feature_dim` floats).
    pub fn read_features(&self, scene: usize, pose: u32, out: &mut [f32]) -> Result<(), CacheError> {
        self.with_record(scene, pose, |rec| features_from_le(rec.features.ok_or("the cache stores no backbone features")?, out))
    }

    /// The stored bytes of a pose's inputs, decompressed: depth (u16 LE millimetres), RGB and
    /// features (f32 LE), each empty when not wanted or not stored.
    pub fn read_stored(
        &self,
        scene: usize,
        pose: u32,
        depth: bool,
        rgb: bool,
        features: bool,
    ) -> Result<(Vec<u8>, Vec<u8>, Vec<u8>), CacheError> {
        self.with_record(scene, pose, |rec| {
            let block = if depth || rgb { rec.images()? } else { Default::default() };
            let d = if depth { rec.depth_of(&block).ok_or("the cache stores no depth images")?.to_vec() } else { Vec::new() };
            let c = if rgb { rec.rgb_of(&block).ok_or("the cache stores no RGB images")?.to_vec() } else { Vec::new() };
            let f = if features { rec.features.ok_or("the cache stores no backbone features")?.to_vec() } else { Vec::new() };
            Ok((d, c, f))
        })
    }

    /// Recomputes the content hash and compares it with the metadata.
    pub fn verify(&self) -> Result<VerifyReport, CacheError> {
        let computed = lmdb::content_hash(&self.env, &self.path)?;
        if computed != self.meta.content_hash {
            return Err(CacheError::HashMismatch { file: self.path.clone(), stored: self.meta.content_hash.clone(), computed });
        }
        Ok(VerifyReport { content_hash: computed, scenes: self.scenes.len(), poses: self.scenes.iter().map(|s| s.num_poses()).sum() })
    }

    /// Size of the cache file on disk, bytes.
    pub fn file_bytes(&self) -> u64 {
        std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0)
    }
}
