//! Zenoh key expressions of a run, all in one place. Everything of run `R` lives under
//! `essg/R/`:
//!
//! | key | who | what |
//! |---|---|---|
//! | `essg/R/rollout/<actor>` | actor puts | rollout chunks |
//! | `essg/R/weights` | learner puts | weights after each update |
//! | `essg/R/weights/latest` | learner's queryable | the latest weights, for joining actors |
//! | `essg/R/join` | learner's queryable | join requests (cache hash check, run config) |
//! | `essg/R/status` | learner's queryable | run status as JSON |
//! | `essg/R/alive/actor/<actor>` | actor's liveliness token | membership |
//! | `essg/R/alive/learner` | learner's liveliness token | the learner is up |

/// The keys of one run.
#[derive(Clone, Debug)]
pub struct Keys {
    base: String,
}

/// Checks a run or actor id: 1-64 characters of `[A-Za-z0-9_.-]` (no key-expression syntax).
pub fn check_id(what: &str, id: &str) -> Result<(), String> {
    if id.is_empty() || id.len() > 64 || !id.chars().all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c)) {
        return Err(format!("{what} {id:?}: use 1-64 characters of letters, digits, '_', '.' and '-'"));
    }
    Ok(())
}

impl Keys {
    pub fn new(run: &str) -> Result<Keys, String> {
        check_id("run id", run)?;
        Ok(Keys { base: format!("essg/{run}") })
    }

    pub fn rollout(&self, actor: &str) -> String {
        format!("{}/rollout/{actor}", self.base)
    }
    pub fn rollouts(&self) -> String {
        format!("{}/rollout/*", self.base)
    }
    pub fn weights(&self) -> String {
        format!("{}/weights", self.base)
    }
    pub fn weights_latest(&self) -> String {
        format!("{}/weights/latest", self.base)
    }
    pub fn join(&self) -> String {
        format!("{}/join", self.base)
    }
    pub fn status(&self) -> String {
        format!("{}/status", self.base)
    }
    pub fn actor_alive(&self, actor: &str) -> String {
        format!("{}/alive/actor/{actor}", self.base)
    }
    pub fn actors_alive(&self) -> String {
        format!("{}/alive/actor/*", self.base)
    }
    pub fn learner_alive(&self) -> String {
        format!("{}/alive/learner", self.base)
    }
    /// The actor id at the end of an `alive/actor/<id>` or `rollout/<id>` key.
    pub fn actor_of<'a>(&self, key: &'a str) -> Option<&'a str> {
        key.strip_prefix(&self.base)?.rsplit('/').next()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_checked_and_actor_ids_come_back_out_of_keys() {
        assert!(Keys::new("run/x").is_err());
        assert!(Keys::new("").is_err());
        assert!(Keys::new("a*").is_err());
        let k = Keys::new("r1").unwrap();
        assert_eq!(k.rollout("a-1"), "essg/r1/rollout/a-1");
        assert_eq!(k.actor_of(&k.actor_alive("host.2")), Some("host.2"));
        assert_eq!(k.actor_of("other/r1/alive/actor/x"), None);
    }
}
