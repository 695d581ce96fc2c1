//! Config overlays: a run config may name another as its base (`base = "other.toml"`, a path
//! relative to the file that names it). The base is read first (itself possibly an overlay),
//! then the overlay's keys replace the base's: tables merge key by key, any other value
//! (numbers, strings, arrays) is replaced whole. A chain that comes back to a file already in
//! it is refused with the chain spelled out. The result is one TOML table, deserialised and
//! validated by `RunConfig::load`; the run folder gets the resolved config, with no `base`.

use essg_sim::error::ConfigError;
use std::path::{Path, PathBuf};

/// The longest chain of bases followed (a guard beside the cycle check).
const MAX_DEPTH: usize = 16;

/// The config at `path` with every base merged under it.
pub fn resolve(path: &Path) -> Result<toml::Table, ConfigError> {
    let mut chain = Vec::new();
    read(path, &mut chain)
}

fn read(path: &Path, chain: &mut Vec<PathBuf>) -> Result<toml::Table, ConfigError> {
    let io = |message: String| ConfigError::Io { file: path.to_path_buf(), message };
    let text = std::fs::read_to_string(path).map_err(|e| io(e.to_string()))?;
    let mut table: toml::Table =
        text.parse().map_err(|e: toml::de::Error| ConfigError::Parse { file: path.to_path_buf(), message: e.to_string() })?;
    let Some(base) = table.remove("base") else { return Ok(table) };
    let toml::Value::String(base) = base else {
        return Err(ConfigError::Parse {
            file: path.to_path_buf(),
            message: "`base` must be a string: the path of the base config".into(),
        });
    };
    let here = std::fs::canonicalize(path).map_err(|e| io(e.to_string()))?;
    chain.push(here);
    let base_path = path.parent().unwrap_or(Path::new(".")).join(&base);
    let canonical = std::fs::canonicalize(&base_path)
        .map_err(|e| ConfigError::Parse { file: path.to_path_buf(), message: format!("base {base:?} ({}): {e}", base_path.display()) })?;
    if chain.contains(&canonical) {
        let names: Vec<String> = chain.iter().chain(std::iter::once(&canonical)).map(|p| p.display().to_string()).collect();
        return Err(ConfigError::Parse { file: path.to_path_buf(), message: format!("its bases form a cycle: {}", names.join(" -> ")) });
    }
    if chain.len() >= MAX_DEPTH {
        return Err(ConfigError::Parse { file: path.to_path_buf(), message: format!("more than {MAX_DEPTH} bases in a chain") });
    }
    let mut merged = read(&base_path, chain)?;
    merge(&mut merged, table);
    Ok(merged)
}

/// `over`'s keys into `base`: tables merge recursively, other values replace.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn an_overlay_replaces_values_and_merges_tables_through_a_chain() {
        let d = tempfile::tempdir().unwrap();
        write(d.path(), "a.toml", "seed = 1\n[train]\nenvs = 8\nrollout = 20\n[env.reward]\nkind = \"paper\"\nscale = 2.0\n");
        write(d.path(), "sub/b.toml", "base = \"../a.toml\"\n[train]\nenvs = 16\n[env.reward]\nkind = \"recall\"\n");
        let c = write(d.path(), "c.toml", "base = \"sub/b.toml\"\nseed = 3\nlist = [1, 2]\n");
        let t = resolve(&c).unwrap();
        assert_eq!(t["seed"].as_integer(), Some(3));
        assert_eq!(t["train"]["envs"].as_integer(), Some(16), "the nearer file wins");
        assert_eq!(t["train"]["rollout"].as_integer(), Some(20), "keys the overlay leaves alone stay");
        assert_eq!(t["env"]["reward"]["kind"].as_str(), Some("recall"));
        assert_eq!(t["env"]["reward"]["scale"].as_float(), Some(2.0));
        assert!(!t.contains_key("base"), "the resolved table names no base");
    }

    #[test]
    fn cycles_missing_bases_and_bad_base_values_are_refused_by_name() {
        let d = tempfile::tempdir().unwrap();
        write(d.path(), "x.toml", "base = \"y.toml\"\n");
        let y = write(d.path(), "y.toml", "base = \"x.toml\"\n");
        let e = resolve(&y).unwrap_err().to_string();
        assert!(e.contains("cycle") && e.contains("x.toml") && e.contains("y.toml"), "{e}");
        let selfish = write(d.path(), "self.toml", "base = \"self.toml\"\n");
        assert!(resolve(&selfish).unwrap_err().to_string().contains("cycle"));
        let missing = write(d.path(), "m.toml", "base = \"nowhere.toml\"\n");
        let e = resolve(&missing).unwrap_err().to_string();
        assert!(e.contains("m.toml") && e.contains("nowhere.toml"), "{e}");
        let number = write(d.path(), "n.toml", "base = 3\n");
        assert!(resolve(&number).unwrap_err().to_string().contains("must be a string"));
    }
}
