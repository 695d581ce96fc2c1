//! The on-disk format of a cache: metadata, per-scene records and per-pose records.
//!
//! One LMDB file (no sub-directory) with three named databases:
//! - `meta`: key `meta`, JSON [`CacheMeta`] (format version, content hash, build parameters,
//!   scene summaries);
//! - `scenes`: key = scene index (u16, big endian), MessagePack [`SceneRecord`] (the layout,
//!   free space and lattice, ground-truth graph);
//! - `poses`: key = scene index (u16 BE) + pose index (u32 BE), a fixed little-endian binary
//!   [`PoseRecord`] (visible objects with distances, LSSG edge ids, depth, RGB, features),
//!   laid out so that readers slice images straight out of the memory map.

use crate::error::ConfigError;
use crate::error::RecordError;
use crate::freespace::{FreeSpace, LatticeParams};
use crate::relations::Edge;
use crate::scene::Scene;
use crate::visibility::{Sighting, ViewParams};
use serde::{Deserialize, Serialize};

/// Bumped whenever the layout of any record changes, or what it holds (2: the images of
/// counter tops whose boxes span free space are drawn only outside it, `render`); readers
/// refuse other versions.
pub const FORMAT_VERSION: u32 = 2;
pub const META_KEY: &[u8] = b"meta";
pub const DB_META: &str = "meta";
pub const DB_SCENES: &str = "scenes";
pub const DB_POSES: &str = "poses";

/// Everything that determines a cache's content besides the layouts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CacheParams {
    pub lattice: LatticeParams,
    pub view: ViewParams,
    /// Side of the square depth and RGB images; 0 stores no images.
    pub image_size: u32,
    pub depth: bool,
    pub rgb: bool,
    /// LZ4-compress the images of each pose record (the box renderings compress well).
    pub compress_images: bool,
}

impl Default for CacheParams {
    fn default() -> Self {
        CacheParams {
            lattice: LatticeParams::default(),
            view: ViewParams::default(),
            image_size: 224,
            depth: true,
            rgb: true,
            compress_images: true,
        }
    }
}

impl CacheParams {
    /// The paper's cache: 0.1 m lattice, 24 headings, 224 x 224 images, 90 degree FOV.
    pub fn paper() -> Self {
        CacheParams::default()
    }

    /// A CPU-sized cache: 0.25 m lattice (the simulator's grid), 24 headings, 32 x 32 images.
    pub fn small() -> Self {
        let mut p = CacheParams::default();
        p.lattice.resolution = 0.25;
        p.lattice.boundary_margin = 0.0;
        p.image_size = 32;
        p
    }

    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "small" => Some(Self::small()),
            _ => None,
        }
    }

    /// Reads parameters from a TOML file (missing keys take their defaults; unknown keys
    /// and invalid values are refused with the key and the reason).
    pub fn from_toml_file(path: &std::path::Path) -> Result<Self, crate::error::ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io { file: path.to_path_buf(), message: e.to_string() })?;
        let p: CacheParams = toml::from_str(&text).map_err(|e| ConfigError::Parse { file: path.to_path_buf(), message: e.to_string() })?;
        p.validate()?;
        Ok(p)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.lattice.validate()?;
        self.view.validate()?;
        if self.image_size > 1024 {
            return Err(ConfigError::invalid("image_size", "must be at most 1024 pixels"));
        }
        if self.image_size > 0 && !self.depth && !self.rgb {
            return Err(ConfigError::invalid("image_size", "images are requested but neither depth nor rgb is enabled"));
        }
        Ok(())
    }

    pub fn stores_depth(&self) -> bool {
        self.image_size > 0 && self.depth
    }
    pub fn stores_rgb(&self) -> bool {
        self.image_size > 0 && self.rgb
    }
}

/// Summary of one cached scene, kept in the metadata for `inspect`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneSummary {
    pub name: String,
    pub objects: usize,
    pub positions: usize,
    pub poses: usize,
    pub gt_nodes: usize,
    pub gt_edges: usize,
    pub free_area_m2: f32,
    pub build_seconds: f32,
    pub notes: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CacheMeta {
    pub format_version: u32,
    /// blake3 of every scene and pose record in key order (hex).
    pub content_hash: String,
    pub params: CacheParams,
    pub scenes: Vec<SceneSummary>,
    /// Dimension of the frozen-backbone features stored per pose (0: none).
    pub feature_dim: u32,
    /// The weights file the features were computed with.
    #[serde(default)]
    pub backbone: Option<String>,
    pub builder: String,
}

/// Per-scene record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    pub scene: Scene,
    pub space: FreeSpace,
    /// Ground-truth nodes: every object visible from some cached pose (sorted indices).
    pub gt_nodes: Vec<u32>,
    /// Ground-truth edges: the union of the LSSG edges over all cached poses (sorted);
    /// pose records refer to edges by their index here.
    pub gt_edges: Vec<Edge>,
}

pub fn scene_key(scene: u16) -> [u8; 2] {
    scene.to_be_bytes()
}

pub fn pose_key(scene: u16, pose: u32) -> [u8; 6] {
    let mut k = [0u8; 6];
    k[..2].copy_from_slice(&scene.to_be_bytes());
    k[2..].copy_from_slice(&pose.to_be_bytes());
    k
}

const HEADER: usize = 12;
const FLAG_DEPTH: u8 = 1;
const FLAG_RGB: u8 = 2;
const FLAG_LZ4: u8 = 4;

/// A decoded view of a pose record that borrows from the record's bytes; images are
/// decompressed on demand.
#[derive(Debug, PartialEq)]
pub struct PoseRecord<'a> {
    pub sightings: Vec<Sighting>,
    pub edges: Vec<u32>,
    pub width: u16,
    pub height: u16,
    pub has_depth: bool,
    pub has_rgb: bool,
    compressed: bool,
    /// Depth (u16 LE, millimetres) then RGB bytes, possibly LZ4-compressed.
    images: &'a [u8],
    /// Little-endian f32 features.
    pub features: Option<&'a [u8]>,
}

impl<'a> PoseRecord<'a> {
    fn image_bytes(&self) -> usize {
        let px = self.width as usize * self.height as usize;
        (if self.has_depth { px * 2 } else { 0 }) + (if self.has_rgb { px * 3 } else { 0 })
    }

    /// The image block, depth bytes first, then RGB.
    pub fn images(&self) -> Result<std::borrow::Cow<'a, [u8]>, RecordError> {
        if !self.compressed {
            return Ok(std::borrow::Cow::Borrowed(self.images));
        }
        let raw = lz4_flex::block::decompress_size_prepended(self.images).map_err(|e| format!("image block does not decompress: {e}"))?;
        if raw.len() != self.image_bytes() {
            return Err(format!("image block decompresses to {} bytes, expected {}", raw.len(), self.image_bytes()).into());
        }
        Ok(std::borrow::Cow::Owned(raw))
    }

    /// Depth bytes (u16 LE millimetres) out of an image block from [`PoseRecord::images`].
    pub fn depth_of<'b>(&self, block: &'b [u8]) -> Option<&'b [u8]> {
        let px = self.width as usize * self.height as usize;
        self.has_depth.then(|| &block[..px * 2])
    }

    /// RGB bytes out of an image block from [`PoseRecord::images`].
    pub fn rgb_of<'b>(&self, block: &'b [u8]) -> Option<&'b [u8]> {
        let px = self.width as usize * self.height as usize;
        let off = if self.has_depth { px * 2 } else { 0 };
        self.has_rgb.then(|| &block[off..off + px * 3])
    }
}

/// Depth in metres out of the stored u16 little-endian millimetres (the one decoding of
/// depth, shared by the cache reader and pixels carried by rollout chunks).
pub fn depth_from_mm(stored: &[u8], out: &mut [f32]) -> Result<(), RecordError> {
    if out.len() * 2 != stored.len() {
        return Err(format!("depth buffer of {} values for a {}-value image", out.len(), stored.len() / 2).into());
    }
    for (o, c) in out.iter_mut().zip(stored.chunks_exact(2)) {
        *o = u16::from_le_bytes([c[0], c[1]]) as f32 / 1000.0;
    }
    Ok(())
}

/// Features out of their stored little-endian f32 bytes.
pub fn features_from_le(stored: &[u8], out: &mut [f32]) -> Result<(), RecordError> {
    if out.len() * 4 != stored.len() {
        return Err(format!("feature buffer of {} values for {} features", out.len(), stored.len() / 4).into());
    }
    for (o, c) in out.iter_mut().zip(stored.chunks_exact(4)) {
        *o = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    Ok(())
}

/// Encodes a pose record.
pub fn encode_pose(
    sightings: &[Sighting],
    edges: &[u32],
    size: u32,
    depth_mm: Option<&[u16]>,
    rgb: Option<&[u8]>,
    features: Option<&[f32]>,
    compress: bool,
) -> Vec<u8> {
    let px = (size * size) as usize;
    let feat = features.map_or(0, |f| f.len());
    let has_images = depth_mm.is_some() || rgb.is_some();
    let mut block = Vec::with_capacity(px * 5);
    if let Some(d) = depth_mm {
        for v in d {
            block.extend_from_slice(&v.to_le_bytes());
        }
    }
    if let Some(c) = rgb {
        block.extend_from_slice(c);
    }
    let compress = compress && has_images;
    let block = if compress { lz4_flex::block::compress_prepend_size(&block) } else { block };
    let mut out = Vec::with_capacity(HEADER + sightings.len() * 6 + edges.len() * 4 + 4 + block.len() + feat * 4);
    out.extend_from_slice(&(sightings.len() as u16).to_le_bytes());
    out.extend_from_slice(&(edges.len() as u16).to_le_bytes());
    let (w, h) = if has_images { (size as u16, size as u16) } else { (0, 0) };
    out.extend_from_slice(&w.to_le_bytes());
    out.extend_from_slice(&h.to_le_bytes());
    out.extend_from_slice(&(feat as u16).to_le_bytes());
    let flags =
        if depth_mm.is_some() { FLAG_DEPTH } else { 0 } | if rgb.is_some() { FLAG_RGB } else { 0 } | if compress { FLAG_LZ4 } else { 0 };
    out.push(flags);
    out.push(0);
    for s in sightings {
        out.extend_from_slice(&(s.object as u16).to_le_bytes());
        out.extend_from_slice(&s.distance.to_le_bytes());
    }
    for e in edges {
        out.extend_from_slice(&e.to_le_bytes());
    }
    if compress {
        out.extend_from_slice(&(block.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(&block);
    if let Some(f) = features {
        for v in f {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Decodes a pose record, checking every length against the header (compressed images
/// are checked when they are decompressed).
pub fn decode_pose(b: &[u8]) -> Result<PoseRecord<'_>, RecordError> {
    if b.len() < HEADER {
        return Err(format!("pose record of {} bytes is shorter than its {HEADER}-byte header", b.len()).into());
    }
    let u16at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
    let (nv, ne, w, h, nf, flags) = (u16at(0) as usize, u16at(2) as usize, u16at(4), u16at(6), u16at(8) as usize, b[10]);
    if flags & !(FLAG_DEPTH | FLAG_RGB | FLAG_LZ4) != 0 || b[11] != 0 {
        return Err(format!("pose record has unknown flags {flags:#x}/{:#x}", b[11]).into());
    }
    let px = w as usize * h as usize;
    let has_depth = flags & FLAG_DEPTH != 0;
    let has_rgb = flags & FLAG_RGB != 0;
    let compressed = flags & FLAG_LZ4 != 0;
    if (has_depth || has_rgb) != (px > 0) || (compressed && px == 0) {
        return Err(format!("pose record flags {flags:#x} disagree with its {w}x{h} image size").into());
    }
    let fixed = HEADER + nv * 6 + ne * 4;
    if b.len() < fixed + if compressed { 4 } else { 0 } {
        return Err(format!("pose record is {} bytes, its header implies at least {fixed}", b.len()).into());
    }
    let block_len = if compressed {
        u32::from_le_bytes([b[fixed], b[fixed + 1], b[fixed + 2], b[fixed + 3]]) as usize
    } else {
        (if has_depth { px * 2 } else { 0 }) + (if has_rgb { px * 3 } else { 0 })
    };
    let block_at = fixed + if compressed { 4 } else { 0 };
    let need = block_at.checked_add(block_len).and_then(|n| n.checked_add(nf * 4)).unwrap_or(usize::MAX);
    if b.len() != need {
        return Err(format!("pose record is {} bytes, its header implies {need}", b.len()).into());
    }
    let mut o = HEADER;
    let mut sightings = Vec::with_capacity(nv);
    for _ in 0..nv {
        let object = u16at(o) as u32;
        let distance = f32::from_le_bytes([b[o + 2], b[o + 3], b[o + 4], b[o + 5]]);
        if !(distance.is_finite() && distance >= 0.0) {
            return Err(format!("pose record has a non-finite or negative distance {distance}").into());
        }
        sightings.push(Sighting { object, distance });
        o += 6;
    }
    let mut edges = Vec::with_capacity(ne);
    for _ in 0..ne {
        edges.push(u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]));
        o += 4;
    }
    let images = &b[block_at..block_at + block_len];
    let features = (nf > 0).then(|| &b[block_at + block_len..]);
    Ok(PoseRecord { sightings, edges, width: w, height: h, has_depth, has_rgb, compressed, images, features })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_records_round_trip_and_refuse_damage() {
        let s = vec![Sighting { object: 3, distance: 1.25 }, Sighting { object: 7, distance: 0.5 }];
        let e = vec![0u32, 5, 9];
        let d: Vec<u16> = (0..16).collect();
        let c: Vec<u8> = (0..48).collect();
        for compress in [false, true] {
            let b = encode_pose(&s, &e, 4, Some(&d), Some(&c), Some(&[1.5, -2.0]), compress);
            let r = decode_pose(&b).unwrap();
            assert_eq!(r.sightings, s);
            assert_eq!(r.edges, e);
            let block = r.images().unwrap();
            assert_eq!(r.rgb_of(&block).unwrap(), &c[..]);
            let depth: Vec<u16> = r.depth_of(&block).unwrap().chunks(2).map(|x| u16::from_le_bytes([x[0], x[1]])).collect();
            assert_eq!(depth, d);
            assert_eq!(r.features.unwrap().len(), 8);
            for cut in [0, 5, HEADER, b.len() - 1] {
                assert!(decode_pose(&b[..cut]).is_err(), "cut at {cut}");
            }
            let mut longer = b.clone();
            longer.push(0);
            assert!(decode_pose(&longer).is_err());
            let mut flags = b.clone();
            flags[10] = 0x80;
            assert!(decode_pose(&flags).is_err());
        }
        // A damaged compressed block is refused when decompressed.
        let mut b = encode_pose(&s, &e, 4, Some(&d), Some(&c), None, true);
        let n = b.len();
        b[n - 3] ^= 0xff;
        b[n - 9] ^= 0xff;
        if let Ok(r) = decode_pose(&b) {
            assert!(r
                .images()
                .map(|x| x.len() != 80 || x[..] != [d.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>(), c.clone()].concat()[..])
                .unwrap_or(true));
        }
        let none = encode_pose(&s, &e, 0, None, None, None, true);
        let r = decode_pose(&none).unwrap();
        assert!(!r.has_depth && r.images().unwrap().is_empty());
    }
}
