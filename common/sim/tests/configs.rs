//! Every config file under configs/ parses and validates; bad values name their key.

use essg_sim::cache::CacheParams;
use essg_sim::error::ConfigError;
use std::path::Path;

#[test]
fn cache_configs_parse_and_match_the_presets() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/cache");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let c = CacheParams::from_toml_file(&p).unwrap_or_else(|e| panic!("{e}"));
            let name = p.file_stem().unwrap().to_str().unwrap();
            if let Some(preset) = CacheParams::preset(name) {
                assert_eq!(c, preset, "{} differs from the {name} preset", p.display());
            }
            n += 1;
        }
    }
    assert!(n >= 2);
}

#[test]
fn bad_cache_configs_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("[lattice]\nresolution = 5.0\n", "lattice.resolution"),
        ("[lattice]\nheadings = 7\n", "lattice.headings"),
        ("[view]\nhfov = 400.0\n", "view.hfov"),
        ("image_size = 99999\n", "image_size"),
        ("colour = true\n", "colour"),
        ("[view]\nvisibility_distance = \"far\"\n", "visibility_distance"),
    ];
    for (i, (text, key)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&p, text).unwrap();
        let e = CacheParams::from_toml_file(&p).unwrap_err();
        let m = e.to_string();
        assert!(m.contains(key), "{text:?}: {m}");
        if let ConfigError::Parse { .. } = e {
            assert!(m.contains(&format!("bad{i}.toml")), "{m}");
        }
    }
}
