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

/// A run or actor id that is not 1-64 characters of `[A-Za-z0-9_.-]`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{what} {id:?}: use 1-64 characters of letters, digits, '_', '.' and '-'")]
pub struct IdError {
    pub what: &'static str,
    pub id: String,
}

/// Checks a run or actor id: 1-64 characters of `[A-Za-z0-9_.-]` (no key-expression syntax).
pub fn check_id(what: &'static str, id: &str) -> Result<(), IdError> {
    if id.is_empty() || id.len() > 64 || !id.chars().all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c)) {
        return Err(IdError { what, id: id.to_string() });
    }
    Ok(())
}

/// Defines a validated id type: made only through `new` / `FromStr` / deserialisation, each
/// of which checks it, and written as the plain string (configs and wire bytes unchanged).
macro_rules! id_type {
    ($name:ident, $what:literal, $doc:literal) => {
        #[doc = $doc]
        #[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(String);

        impl $name {
            pub fn new(id: impl Into<String>) -> Result<$name, IdError> {
                let id = id.into();
                check_id($what, &id)?;
                Ok($name(id))
            }
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }
        impl TryFrom<String> for $name {
            type Error = IdError;
            fn try_from(s: String) -> Result<$name, IdError> {
                $name::new(s)
            }
        }
        impl From<$name> for String {
            fn from(id: $name) -> String {
                id.0
            }
        }
        impl std::str::FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<$name, IdError> {
                $name::new(s)
            }
        }
        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(&self.0)
            }
        }
        impl std::ops::Deref for $name {
            type Target = str;
            fn deref(&self) -> &str {
                &self.0
            }
        }
        impl PartialEq<str> for $name {
            fn eq(&self, o: &str) -> bool {
                self.0 == o
            }
        }
        impl PartialEq<&str> for $name {
            fn eq(&self, o: &&str) -> bool {
                self.0 == *o
            }
        }
    };
}

id_type!(RunId, "run id", "A run's id: every key of the run lives under `essg/<run>/`.");
id_type!(ActorId, "actor id", "An actor's id: its rollout key and liveliness token end with it.");

/// The keys of one run.
#[derive(Clone, Debug)]
pub struct Keys {
    base: String,
}

impl Keys {
    pub fn new(run: &RunId) -> Keys {
        Keys { base: format!("essg/{run}") }
    }

    pub fn rollout(&self, actor: &ActorId) -> String {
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
    pub fn actor_alive(&self, actor: &ActorId) -> String {
        format!("{}/alive/actor/{actor}", self.base)
    }
    pub fn actors_alive(&self) -> String {
        format!("{}/alive/actor/*", self.base)
    }
    pub fn learner_alive(&self) -> String {
        format!("{}/alive/learner", self.base)
    }
    /// The actor id at the end of an `alive/actor/<id>` or `rollout/<id>` key of this run
    /// (`None` for another run's key or an id that is not valid).
    pub fn actor_of(&self, key: &str) -> Option<ActorId> {
        ActorId::new(key.strip_prefix(&self.base)?.strip_prefix('/')?.rsplit('/').next()?).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_checked_and_actor_ids_come_back_out_of_keys() {
        assert!(RunId::new("run/x").is_err());
        assert!(RunId::new("").is_err());
        assert!(RunId::new("a*").is_err());
        assert!(ActorId::new("x".repeat(65)).is_err());
        let e = "a b".parse::<ActorId>().unwrap_err();
        assert_eq!(e.to_string(), "actor id \"a b\": use 1-64 characters of letters, digits, '_', '.' and '-'");
        let k = Keys::new(&RunId::new("r1").unwrap());
        let a = ActorId::new("a-1").unwrap();
        assert_eq!(k.rollout(&a), "essg/r1/rollout/a-1");
        assert_eq!(k.actor_of(&k.actor_alive(&ActorId::new("host.2").unwrap())).as_deref(), Some("host.2"));
        assert_eq!(k.actor_of("other/r1/alive/actor/x"), None);
        assert_eq!(k.actor_of("essg/r10/alive/actor/x"), None, "another run whose id starts alike");
        assert_eq!(k.actor_of("essg/r1/rollout/a*b"), None);
    }

    #[test]
    fn ids_serialise_as_plain_strings_and_are_checked_when_read() {
        let a = ActorId::new("a1").unwrap();
        assert_eq!(serde_json::to_string(&a).unwrap(), "\"a1\"");
        assert_eq!(rmp_serde::to_vec(&a).unwrap(), rmp_serde::to_vec("a1").unwrap());
        assert_eq!(serde_json::from_str::<ActorId>("\"a1\"").unwrap(), a);
        let e = serde_json::from_str::<RunId>("\"essg/*\"").unwrap_err().to_string();
        assert!(e.contains("run id"), "{e}");
    }
}
