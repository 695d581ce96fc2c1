//! Cache files: round trip, and bad files refused with an error naming the file.

use crate::support;

use essg_sim::cache::{Cache, FORMAT_VERSION};
use essg_sim::error::CacheError;
use std::io::{Seek, SeekFrom, Write};

#[test]
fn a_built_cache_reads_back_and_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = support::procedural(2, 11);
    let (path, c) = support::build(dir.path(), "a.lmdb", &scenes, &support::tiny_params());
    assert_eq!(c.meta.format_version, FORMAT_VERSION);
    assert_eq!(c.scenes.len(), 2);
    for (s, cs) in scenes.iter().zip(&c.scenes) {
        assert_eq!(cs.name(), s.name);
        assert_eq!(cs.num_poses(), cs.record.space.num_poses());
        assert!(!cs.record.gt_nodes.is_empty());
        // Every sighted object is a ground-truth node, every edge id is in range.
        for p in 0..cs.num_poses() as u32 {
            for v in cs.pose_sightings(p) {
                assert!(cs.record.gt_nodes.binary_search(&v.object).is_ok());
            }
            assert!(cs.pose_edges(p).iter().all(|&e| (e as usize) < cs.record.gt_edges.len()));
        }
    }
    let mut depth = vec![0f32; 64];
    let mut rgb = vec![0u8; 192];
    c.read_images(0, 5, Some(&mut depth), Some(&mut rgb)).unwrap();
    assert!(depth.iter().all(|&d| d > 0.0 && d < 20.0), "depth in metres inside the room: {depth:?}");
    let r = c.verify().unwrap();
    assert_eq!(r.content_hash, c.meta.content_hash);
    drop(c);
    // Rebuilding the same scenes gives the same content hash (deterministic build).
    let (_, again) = support::build(dir.path(), "b.lmdb", &scenes, &support::tiny_params());
    assert_eq!(again.meta.content_hash, Cache::open(&path).unwrap().meta.content_hash);
}

#[test]
fn truncated_cache_is_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (path, c) = support::build(dir.path(), "t.lmdb", &support::procedural(1, 3), &support::tiny_params());
    drop(c);
    let len = std::fs::metadata(&path).unwrap().len();
    let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    f.set_len(len / 2).unwrap();
    drop(f);
    let e = Cache::open(&path).err().expect("truncated cache must be refused");
    let msg = e.to_string();
    assert!(matches!(e, CacheError::Corrupt { .. }), "{msg}");
    assert!(msg.contains("t.lmdb") && msg.contains("truncated"), "{msg}");
}

#[test]
fn garbage_and_missing_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("garbage.lmdb");
    std::fs::write(&g, vec![0x5au8; 64 * 1024]).unwrap();
    let e = Cache::open(&g).err().unwrap();
    assert!(matches!(e, CacheError::NotACache { .. }), "{e}");
    assert!(e.to_string().contains("garbage.lmdb"));
    let e = Cache::open(&dir.path().join("absent.lmdb")).err().unwrap();
    assert!(e.to_string().contains("absent.lmdb"), "{e}");
}

#[test]
fn corrupted_records_fail_verification() {
    let dir = tempfile::tempdir().unwrap();
    let mut p = support::tiny_params();
    p.compress_images = false; // raw pixels, so the test can find and damage them in the file
    let (path, c) = support::build(dir.path(), "c.lmdb", &support::procedural(1, 5), &p);
    drop(c);
    // Flip bytes inside the RGB region of the data pages: find a run of the renderer's
    // wall colour and damage it, leaving LMDB's own page structure alone.
    let mut bytes = std::fs::read(&path).unwrap();
    // Walls are (170, 170, 160) shaded by 0.75 (x-facing) or 0.88 (z-facing).
    let walls = [[127u8, 127, 120], [149, 149, 140]];
    // Damage every such run (LMDB keeps stale copies of pages; some runs are live).
    let runs: Vec<usize> = (0..bytes.len().saturating_sub(12))
        .filter(|&i| walls.iter().any(|c| bytes[i..i + 12].chunks(3).all(|p| p == c)))
        .step_by(7)
        .collect();
    assert!(!runs.is_empty(), "an RGB run of wall colour");
    let mut f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    for at in runs {
        bytes[at] ^= 0xff;
        f.seek(SeekFrom::Start(at as u64)).unwrap();
        f.write_all(&bytes[at..at + 1]).unwrap();
    }
    drop(f);
    let c = Cache::open(&path).expect("image damage does not break the structure");
    match c.verify() {
        Err(e @ CacheError::HashMismatch { .. }) => assert!(e.to_string().contains("c.lmdb")),
        other => panic!("expected a hash mismatch, got {other:?}"),
    }
}

#[test]
fn other_format_versions_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (path, c) = support::build(dir.path(), "v.lmdb", &support::procedural(1, 9), &support::tiny_params());
    drop(c);
    // Rewrite the version in the metadata JSON in place (same length).
    let mut bytes = std::fs::read(&path).unwrap();
    let key = format!("\"format_version\":{FORMAT_VERSION}");
    let at = bytes.windows(key.len()).position(|w| w == key.as_bytes()).expect("metadata record");
    // Another version of the same width (the versions so far are single digits).
    let other = (FORMAT_VERSION + 7) % 10;
    let new = format!("\"format_version\":{other}");
    assert_eq!(new.len(), key.len());
    bytes[at..at + key.len()].copy_from_slice(new.as_bytes());
    std::fs::write(&path, &bytes).unwrap();
    match Cache::open(&path) {
        Err(e @ CacheError::Version { .. }) => {
            let m = e.to_string();
            assert!(m.contains("v.lmdb") && m.contains(&format!("{other}")), "{m}");
        }
        other => panic!("expected a version error, got {:?}", other.err()),
    }
}

#[test]
fn compressed_images_read_back_exactly_and_smaller() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = support::procedural(1, 13);
    let mut raw = support::tiny_params();
    raw.image_size = 32;
    raw.compress_images = false;
    let mut lz = raw.clone();
    lz.compress_images = true;
    let (pa, a) = support::build(dir.path(), "raw.lmdb", &scenes, &raw);
    let (pb, b) = support::build(dir.path(), "lz4.lmdb", &scenes, &lz);
    let (mut d1, mut d2) = (vec![0f32; 1024], vec![0f32; 1024]);
    let (mut c1, mut c2) = (vec![0u8; 3072], vec![0u8; 3072]);
    for pose in (0..a.scenes[0].num_poses() as u32).step_by(97) {
        a.read_images(0, pose, Some(&mut d1), Some(&mut c1)).unwrap();
        b.read_images(0, pose, Some(&mut d2), Some(&mut c2)).unwrap();
        assert_eq!((&d1, &c1), (&d2, &c2), "pose {pose}");
    }
    let (sa, sb) = (std::fs::metadata(pa).unwrap().len(), std::fs::metadata(pb).unwrap().len());
    assert!(sb * 2 < sa, "compressed {sb} bytes vs raw {sa}");
}

/// Two processes (here threads, each with its own lock file handle) that find the same
/// cache missing at once: one builds it while the other waits for its build lock and then
/// builds nothing, and the cache is intact. Before, the second removed the first's partial file and
/// wrote its own in its place, so the first renamed a half-written file into place.
#[test]
fn concurrent_builders_of_one_cache_wait_for_each_other() {
    use essg_sim::cache::Progress;
    use essg_sim::sources::{ensure_built, SceneSource};
    use std::sync::atomic::{AtomicUsize, Ordering};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("shared.lmdb");
    let scenes_built = AtomicUsize::new(0);
    let progress = |p: Progress| {
        if let Progress::Scene { .. } = p {
            scenes_built.fetch_add(1, Ordering::SeqCst);
        }
    };
    let source = SceneSource::Procedural { count: 2 };
    std::thread::scope(|t| {
        let runs: Vec<_> = (0..2).map(|_| t.spawn(|| ensure_built(&path, &support::tiny_params(), &source, &progress, None))).collect();
        for r in runs {
            r.join().unwrap().expect("each builder returns once the cache is there");
        }
    });
    assert_eq!(scenes_built.load(Ordering::SeqCst), 2, "one build of its two scenes, not two builds");
    let c = Cache::open(&path).unwrap();
    c.verify().expect("the cache is intact");
    assert_eq!(c.scenes.len(), 2);
    assert!(!path.with_extension("partial").exists(), "no partial file is left");
}

/// Regression (a cache in a folder that does not exist cannot be built): `lock_build` created
/// `<cache>.build-lock` before the cache's folder existed, so a fresh clone, which has no
/// `runs/`, could not build the quick start's cache. The folders are made first now.
#[test]
fn a_cache_in_a_folder_that_does_not_exist_is_built() {
    use essg_sim::sources::{ensure_built, SceneSource};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs").join("deeper").join("fresh.lmdb");
    ensure_built(&path, &support::tiny_params(), &SceneSource::Procedural { count: 1 }, &|_| {}, None).expect("the folders are made");
    assert_eq!(Cache::open(&path).unwrap().scenes.len(), 1);
}

/// What became of one corrupted copy of a cache.
#[derive(Debug, Default)]
struct SweepCounts {
    refused_at_open: usize,
    refused_by_verify: usize,
    unchanged_content: usize,
}

/// Opens, reads every image of and verifies the cache at `path`: an error (which must name
/// the file) or the content verified.
fn open_read_verify(path: &std::path::Path, counts: &mut SweepCounts, case: &str) {
    let name = path.file_name().unwrap().to_string_lossy().to_string();
    let c = match Cache::open(path) {
        Ok(c) => c,
        Err(e) => {
            assert!(e.to_string().contains(&name), "{case}: the error does not name the file: {e}");
            counts.refused_at_open += 1;
            return;
        }
    };
    let side = c.meta.params.image_size as usize;
    let (mut d, mut rgb) = (vec![0f32; side * side], vec![0u8; side * side * 3]);
    for s in 0..c.scenes.len() {
        for p in 0..c.scenes[s].num_poses() as u32 {
            if let Err(e) = c.read_images(s, p, Some(&mut d), Some(&mut rgb)) {
                assert!(e.to_string().contains(&name), "{case}: the error does not name the file: {e}");
            }
        }
    }
    match c.verify() {
        Ok(r) => {
            assert_eq!(r.content_hash, c.meta.content_hash);
            counts.unchanged_content += 1;
        }
        Err(e) => {
            assert!(e.to_string().contains(&name), "{case}: the error does not name the file: {e}");
            counts.refused_by_verify += 1;
        }
    }
}

/// Issue 38 item 6, and the corruption sweep of caches: 4 KiB flipped at an offset of a
/// cache made `essg-cache inspect`, `verify` and `essg-eval` exit 139 with no word (LMDB
/// follows its page pointers wherever they point). 600 seeded corruptions of a two-scene
/// cache (200 runs of flipped bytes, 200 zeroed runs, 200 truncations, each at a uniformly
/// drawn offset, up to 4 KiB long) are opened, read image by image and verified in this
/// process: each ends in an error naming the file, or opens and verifies (bytes that no
/// record of the newest snapshot uses). A segfault would end the test binary.
#[test]
fn corrupted_caches_are_refused_and_never_crash_the_reader() {
    use rand::{Rng, SeedableRng};
    let dir = tempfile::tempdir().unwrap();
    let mut params = support::tiny_params();
    params.image_size = 16;
    let (path, c) = support::build(dir.path(), "sweep.lmdb", &support::procedural(2, 21), &params);
    drop(c);
    let good = std::fs::read(&path).unwrap();
    let len = good.len();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(38);
    let mut counts = SweepCounts::default();
    for kind in ["flip", "zero", "truncate"] {
        for i in 0..200 {
            let at = rng.gen_range(0..len);
            let n = rng.gen_range(1..=4096usize).min(len - at);
            let mut bad = good.clone();
            match kind {
                "flip" => bad[at..at + n].iter_mut().for_each(|b| *b ^= rng.gen_range(1..=255u8)),
                "zero" => bad[at..at + n].iter_mut().for_each(|b| *b = 0),
                _ => bad.truncate(at),
            }
            std::fs::write(&path, &bad).unwrap();
            open_read_verify(&path, &mut counts, &format!("{kind} {i}: {n} bytes at {at}"));
        }
    }
    // The issue's own case: 4 KiB flipped in the middle of the file's data pages.
    let mut bad = good.clone();
    let at = len / 2;
    bad[at..at + 4096].iter_mut().for_each(|b| *b = !*b);
    std::fs::write(&path, &bad).unwrap();
    open_read_verify(&path, &mut counts, "4 KiB inverted at the middle");
    println!(
        "cache corruption sweep: 601 cases of a {len}-byte cache: {} refused at open, {} refused by verify, {} unchanged content",
        counts.refused_at_open, counts.refused_by_verify, counts.unchanged_content
    );
    assert_eq!(counts.refused_at_open + counts.refused_by_verify + counts.unchanged_content, 601);
    assert!(counts.refused_at_open > 200, "most corruptions are refused at open: {counts:?}");
}
