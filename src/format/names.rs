//! Names of states and actions: lookup by name, and the message for an unknown name with the
//! closest known one as a suggestion.

use std::collections::HashMap;

use super::error::Problem;

/// The names of a model's states (or actions) in file order, looked up by name; a repeated
/// name resolves to its first occurrence (validation reports the repetition).
#[derive(Debug)]
pub(super) struct Names {
    /// `"state"` or `"action"`, for messages.
    what: &'static str,
    list: Vec<String>,
    index: HashMap<String, usize>,
}

impl Names {
    /// The names `list` of things called `what` (`"state"`, `"action"`).
    pub(super) fn new(what: &'static str, list: Vec<String>) -> Self {
        let mut index = HashMap::with_capacity(list.len());
        for (i, name) in list.iter().enumerate() {
            index.entry(name.clone()).or_insert(i);
        }
        Self { what, list, index }
    }

    /// The index of `name`.
    pub(super) fn get(&self, name: &str) -> Option<usize> {
        self.index.get(name).copied()
    }

    /// Whether some entry is called `name`.
    pub(super) fn contains(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }

    /// The index of `name`, or a problem at `path` naming the closest known name.
    pub(super) fn resolve(
        &self,
        problems: &mut Vec<Problem>,
        path: String,
        name: &str,
    ) -> Option<usize> {
        let found = self.get(name);
        if found.is_none() {
            problems.push(Problem::new(path, unknown(self.what, name, &self.list)));
        }
        found
    }

    /// The names, by index.
    pub(super) fn as_slice(&self) -> &[String] {
        &self.list
    }

    /// The names, by index.
    pub(super) fn into_vec(self) -> Vec<String> {
        self.list
    }
}

/// ``unknown state `x` `` plus the closest known name when it is close: at most a third of
/// the name's characters (at least one) edited, by Levenshtein distance.
fn unknown(what: &str, name: &str, known: &[String]) -> String {
    let len = name.chars().count();
    let best = known
        .iter()
        .map(|k| (strsim::levenshtein(name, k), k))
        .min_by_key(|(d, _)| *d);
    match best {
        Some((d, k)) if d <= 1.max(len / 3) && d < len => {
            format!("unknown {what} `{name}` (did you mean `{k}`?)")
        }
        _ if known.is_empty() => format!("unknown {what} `{name}` (the model has no {what}s)"),
        _ => format!("unknown {what} `{name}`"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn states(list: &[&str]) -> Names {
        Names::new("state", list.iter().map(|s| s.to_string()).collect())
    }

    #[test]
    fn a_repeated_name_resolves_to_its_first_occurrence() {
        let names = states(&["a", "b", "a"]);
        assert_eq!(names.get("a"), Some(0));
        assert_eq!(names.get("b"), Some(1));
        assert_eq!(names.get("c"), None);
    }

    #[test]
    fn an_unknown_name_is_reported_with_the_closest_known_one_when_close() {
        let names = states(&["user", "relay", "base"]);
        let mut problems = Vec::new();
        // one edit in three characters: close
        assert_eq!(names.resolve(&mut problems, "p".into(), "usr"), None);
        // one edit in a one-character name is the whole name: no suggestion
        names.resolve(&mut problems, "q".into(), "x");
        // two edits in five characters: more than a third
        names.resolve(&mut problems, "r".into(), "rxlsy");
        let messages: Vec<&str> = problems.iter().map(|p| p.message.as_str()).collect();
        assert_eq!(
            messages,
            [
                "unknown state `usr` (did you mean `user`?)",
                "unknown state `x`",
                "unknown state `rxlsy`",
            ]
        );
        assert_eq!(problems[0].path, "p");
    }

    #[test]
    fn ties_suggest_the_first_name_in_file_order() {
        let names = states(&["cat", "car"]);
        let mut problems = Vec::new();
        names.resolve(&mut problems, String::new(), "caX");
        assert_eq!(
            problems[0].message,
            "unknown state `caX` (did you mean `cat`?)"
        );
    }

    #[test]
    fn a_model_without_names_says_so() {
        let mut problems = Vec::new();
        Names::new("action", Vec::new()).resolve(&mut problems, String::new(), "go");
        assert_eq!(
            problems[0].message,
            "unknown action `go` (the model has no actions)"
        );
    }
}
