//! The frozen ResNet18 backbone of `essg-cache build --backbone` (`essg_net::backbone`):
//! features stored per pose equal a fresh forward pass; a bad weights file is refused with
//! its name.

use crate::support;
use essg_sim::cache::Cache;

#[test]
fn backbone_features_are_stored_per_pose() {
    use essg_net::backbone::{Backbone, FEATURE_DIM};
    use essg_sim::cache::build_cache_with;
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    // A user-supplied weights file: written here from a seeded network, read back by path.
    let weights = dir.path().join("resnet18.safetensors");
    Backbone::random(7).save(&weights).unwrap();
    let b = Backbone::load(&weights).unwrap();
    let mut p = support::tiny_params();
    p.image_size = 32;
    p.lattice.resolution = 0.5;
    p.lattice.headings = 8;
    let scenes = support::procedural(1, 21);
    let path = dir.path().join("f.lmdb");
    build_cache_with(&path, &scenes, &p, Some(&b as &dyn essg_sim::cache::FeatureExtractor), &|_| {}, None).unwrap();
    let c = Cache::open(&path).unwrap();
    assert_eq!(c.meta.feature_dim as usize, FEATURE_DIM);
    assert!(c.meta.backbone.as_deref().unwrap().ends_with("resnet18.safetensors"));
    let mut f = vec![0f32; FEATURE_DIM];
    let mut rgb = vec![0u8; 32 * 32 * 3];
    for pose in [0u32, 3] {
        c.read_features(0, pose, &mut f).unwrap();
        c.read_images(0, pose, None, Some(&mut rgb)).unwrap();
        let direct = b.features(&rgb, 1, 32).unwrap();
        assert!(f.iter().all(|v| v.is_finite()) && f.iter().any(|&v| v != 0.0));
        assert!(f.iter().zip(&direct).all(|(a, d)| (a - d).abs() <= 1e-4 * (1.0 + d.abs())), "stored features equal a fresh forward pass");
    }
    c.verify().unwrap();
    // A file that is not a weights file is refused with its name.
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not weights").unwrap();
    let e = Backbone::load(&bad).err().unwrap().to_string();
    assert!(e.contains("bad.safetensors"), "{e}");
}
