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

/// `[env.ego] sensing = "percepts"` and `[env.ego.agent]`: bad values name their key, and a
/// cache without depth frames is refused with the key that needs them.
#[test]
fn bad_observation_only_settings_name_their_key() {
    use essg_agent::AgentConfig;
    use essg_sim::actions::ActionSpace;
    use essg_sim::cache::{build_cache, Cache};
    use essg_sim::ego_config::{EgoConfig, Sensing};
    use essg_sim::env::{EnvConfig, World};
    let on = EgoConfig { enabled: true, motions: true, walk: true, sensing: Sensing::Percepts, ..EgoConfig::default() };
    on.validate().unwrap();
    let agent = |a: AgentConfig| EgoConfig { agent: a, ..on.clone() };
    let cases = [
        (EgoConfig { enabled: false, ..on.clone() }, "ego.sensing"),
        (EgoConfig { ahead: true, ..on.clone() }, "ego.ahead"),
        (agent(AgentConfig { cell: 5.0, ..AgentConfig::default() }), "ego.agent.cell"),
        (agent(AgentConfig { clearance: -1.0, ..AgentConfig::default() }), "ego.agent.clearance"),
        (agent(AgentConfig { unknown_worth: 2.0, ..AgentConfig::default() }), "ego.agent.unknown_worth"),
        (agent(AgentConfig { side: 3, ..AgentConfig::default() }), "ego.agent.side"),
    ];
    for (cfg, key) in cases {
        let m = cfg.validate().unwrap_err().to_string();
        assert!(m.contains(key), "{key}: {m}");
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("blind.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 0;
    build_cache(&path, &essg_sim::sources::procedural(&Default::default(), 1, 3), &params, &|_| {}).unwrap();
    let cache = Cache::open(&path).unwrap();
    let m = World::new(&cache, EnvConfig { action_space: ActionSpace::Mh, ego: on, ..EnvConfig::default() }).err().unwrap().to_string();
    assert!(m.contains("env.ego.sensing") && m.contains("depth") && m.contains("blind.lmdb"), "{m}");
}
