//! Error hints for a misspelt configuration key.

use std::path::Path;

use crate::error::ExperimentError;

/// For serde's "unknown field `x`, expected one of `a`, `b`" (or "expected `a` or `b`"), the
/// allowed key closest to `x` by edit distance, when it is close enough to be a misspelling
/// (at most a third of the key's length, and at least 1 edit, apart).
pub fn did_you_mean(message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    let (unknown, rest) = rest.split_once('`')?;
    let allowed: Vec<&str> = rest
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|k| !k.is_empty())
        .collect();
    let (best, distance) = allowed
        .iter()
        .map(|k| (*k, edit_distance(unknown, k)))
        .min_by_key(|&(_, d)| d)?;
    let limit = (unknown.chars().count() / 3).max(1);
    (distance <= limit).then(|| best.to_string())
}

/// Levenshtein distance over characters.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let above = row[j + 1];
            row[j + 1] = (above + 1)
                .min(row[j] + 1)
                .min(diagonal + usize::from(ca != cb));
            diagonal = above;
        }
    }
    row[b.len()]
}

/// A TOML error of `path`, with the did-you-mean hint for a misspelt key.
pub(super) fn parse_error(source: toml::de::Error, path: &Path) -> ExperimentError {
    ExperimentError::Parse {
        path: path.to_path_buf(),
        hint: did_you_mean(source.message())
            .map_or(String::new(), |k| format!(" (did you mean `{k}`?)")),
        source: Box::new(source),
    }
}

#[cfg(test)]
mod hint_tests {
    use super::did_you_mean;

    #[test]
    fn closest_allowed_key_of_serde_messages() {
        let many = "unknown field `trim_gird`, expected one of `filter`, `trim_grid`, `q_scale`";
        assert_eq!(did_you_mean(many).as_deref(), Some("trim_grid"));
        let two = "unknown field `fold_x`, expected `selection_folds` or `folds_x`";
        assert_eq!(did_you_mean(two).as_deref(), Some("folds_x"));
        assert_eq!(did_you_mean("unknown field `zzz`, expected `abc`"), None);
        assert_eq!(did_you_mean("invalid type: string, expected f64"), None);
    }
}
