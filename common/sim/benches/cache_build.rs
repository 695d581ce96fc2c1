//! Benchmark: cache build time per scene (all cores), the time to open a cache and the part
//! of it that checks the file's structure, and the render time of one frame at the paper's
//! 224 x 224. Prints `name: value unit` lines. Uses FloorPlan1-3 when
//! `../shared` is beside the checkout, else procedural kitchens.
//! Run: `cargo bench -p essg-sim --bench cache_build`.

use essg_sim::cache::format::encode_pose;
use essg_sim::cache::{build_cache, check_file, Cache, CacheParams};
use essg_sim::freespace::FreeSpace;
use essg_sim::render::Renderer;
use essg_sim::visibility::VisibilityModel;
use essg_sim::{procgen, sources};
use std::path::Path;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let kitchens = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ithor-kitchens/kitchens");
    let scenes = if kitchens.exists() {
        sources::load_layouts(&kitchens, &sources::parse_scene_list("1-3").unwrap()).unwrap()
    } else {
        sources::procedural(&procgen::ProcgenConfig::default(), 3, 0)
    };
    let threads = rayon::current_num_threads();
    let mut paper_noimg = CacheParams::paper();
    paper_noimg.image_size = 0;
    let mut paper_64 = CacheParams::paper();
    paper_64.image_size = 64;
    for (name, params) in [("small", CacheParams::small()), ("paper_lattice_no_images", paper_noimg), ("paper_lattice_64px", paper_64)] {
        let mut per_scene = Vec::new();
        for rep in 0..3 {
            let path = dir.path().join(format!("{name}{rep}.lmdb"));
            let t = Instant::now();
            build_cache(&path, &scenes, &params, &|_| {}).unwrap();
            per_scene.push(t.elapsed().as_secs_f64() / scenes.len() as f64);
        }
        println!("cache_build_seconds_per_scene_{name}_{threads}threads: {:.2} s", median(per_scene));
        // Opening a cache (every record decoded and checked) and the structural check of
        // its file that comes first (every B-tree page LMDB may follow).
        let path = dir.path().join(format!("{name}0.lmdb"));
        let (mut open, mut check) = (Vec::new(), Vec::new());
        for _ in 0..5 {
            let t = Instant::now();
            check_file(&path).unwrap();
            check.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            drop(Cache::open(&path).unwrap());
            open.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let mib = std::fs::metadata(&path).unwrap().len() as f64 / (1 << 20) as f64;
        println!("cache_open_ms_{name}: {:.1} ms ({mib:.0} MiB, 3 scenes)", median(open));
        println!("cache_structure_check_ms_{name}: {:.1} ms", median(check));
    }
    // One 224 x 224 frame, single thread.
    let s = &scenes[0];
    let p = CacheParams::paper();
    let space = FreeSpace::build(s, &p.lattice);
    let model = VisibilityModel::new(s, &space, &p.view);
    let r = Renderer::new(s, &model, &space);
    let mut times = Vec::new();
    let (mut raw, mut lz4) = (Vec::new(), Vec::new());
    for k in 0..20u32 {
        let (x, z) = space.position_xz(k * 7 % space.num_positions() as u32);
        let cam = model.camera(x, z, (k * 15) as f32, 0.0);
        let t = Instant::now();
        let f = std::hint::black_box(r.render(&cam, 224, 224));
        times.push(t.elapsed().as_secs_f64() * 1000.0);
        for (compress, out) in [(false, &mut raw), (true, &mut lz4)] {
            out.push(encode_pose(&[], &[], 224, Some(&f.depth_mm), Some(&f.rgb), None, compress).len() as f64);
        }
    }
    println!("render_ms_per_frame_224px_1thread: {:.2} ms", median(times));
    println!("pose_record_kib_224px_raw: {:.1} KiB", median(raw) / 1024.0);
    println!("pose_record_kib_224px_lz4: {:.1} KiB", median(lz4) / 1024.0);
    let mut vt = Vec::new();
    for k in 0..200u32 {
        let (x, z) = space.position_xz(k * 13 % space.num_positions() as u32);
        let cam = model.camera(x, z, (k * 15 % 360) as f32, 0.0);
        let t = Instant::now();
        std::hint::black_box(model.visible(&cam));
        vt.push(t.elapsed().as_secs_f64() * 1e6);
    }
    println!("visibility_us_per_pose_1thread: {:.1} us", median(vt));
}
