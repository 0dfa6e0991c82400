//! A node's config keys checked against the ones it knows.
//!
//! Why: a node reading its config (`Context::config_json`) by key would run a misspelt key on
//! its default without a word. [`check_keys`] refuses such a key in the words of the Python node
//! types (src/blacklion/fields.py) and of the other languages' helpers (Go's `DecodeConfig`,
//! Java's `Config.checkKeys`): `config.KEY: unknown key (known: a, b, c)`, the first unknown key
//! in sorted order and the known keys sorted. The crate parses no JSON itself: give it the keys
//! of the table the node parsed (`serde_json::Map::keys()`, say).

use std::fmt;

/// [`check_keys`]'s refusal: the config's keys `known` does not hold, and the known ones.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownKeys {
    /// The unknown keys, sorted (never empty).
    pub keys: Vec<String>,
    /// The known keys, sorted.
    pub known: Vec<String>,
}

impl fmt::Display for UnknownKeys {
    /// The first unknown key and the known ones, as the Python node types name them.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "config.{}: unknown key (known: {})", self.keys[0], self.known.join(", "))
    }
}

impl std::error::Error for UnknownKeys {}

/// Refuses the keys of `keys` (a config table's) that `known` does not hold; `Ok` if none.
///
/// ```
/// let err = blacklion::config::check_keys(["publsh"], &["publish", "at_s"]).unwrap_err();
/// assert_eq!(err.to_string(), "config.publsh: unknown key (known: at_s, publish)");
/// ```
pub fn check_keys<K: AsRef<str>>(
    keys: impl IntoIterator<Item = K>,
    known: &[&str],
) -> Result<(), UnknownKeys> {
    let mut unknown: Vec<String> = keys
        .into_iter()
        .filter(|k| !known.contains(&k.as_ref()))
        .map(|k| k.as_ref().to_string())
        .collect();
    if unknown.is_empty() {
        return Ok(());
    }
    unknown.sort();
    unknown.dedup();
    let mut known: Vec<String> = known.iter().map(|k| k.to_string()).collect();
    known.sort();
    known.dedup();
    Err(UnknownKeys { keys: unknown, known })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_keys_and_none_pass() {
        assert_eq!(check_keys(["publish", "at_s"], &["at_s", "publish", "report"]), Ok(()));
        assert_eq!(check_keys(Vec::<String>::new(), &["at_s"]), Ok(()));
        assert_eq!(check_keys(Vec::<String>::new(), &[]), Ok(()));
    }

    #[test]
    fn names_the_first_unknown_key_sorted_and_the_known_keys_sorted() {
        let keys = vec!["zeta".to_string(), "at_s".into(), "Publish".into(), "publsh".into()];
        let err =
            check_keys(&keys, &["subscribe", "publish", "at_s", "broken", "report"]).unwrap_err();
        assert_eq!(err.keys, ["Publish", "publsh", "zeta"]); // case matters, as in Go and Python
        assert_eq!(err.known, ["at_s", "broken", "publish", "report", "subscribe"]);
        assert_eq!(
            err.to_string(),
            "config.Publish: unknown key (known: at_s, broken, publish, report, subscribe)"
        );
    }

    #[test]
    fn a_node_with_no_keys_refuses_any() {
        let err = check_keys(["x"], &[]).unwrap_err();
        assert_eq!(err.to_string(), "config.x: unknown key (known: )");
    }

    #[test]
    fn is_a_router_error() {
        fn init() -> Result<(), crate::RouterError> {
            check_keys(["rat"], &["rate", "name"])?;
            Ok(())
        }
        assert_eq!(init().unwrap_err().to_string(), "config.rat: unknown key (known: name, rate)");
    }
}
