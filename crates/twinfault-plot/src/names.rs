//! The one place where results' identifiers become what a figure shows: method and test-set
//! names, short label names, each method's colour and order, and names safe in file names.

use plotters::style::RGBColor;
use twinfault_results::method;

use crate::draw::{PALETTE, colour};

/// What `timing.csv` calls the twin's dataset generation.
pub(crate) const TWIN_GENERATION: &str = "twin_generation";

/// A method's name in figures: `paper's bank (surrogate)`, `augmented bank`, ...; an unknown
/// method with spaces for `_`.
pub(crate) fn method_name(m: &str) -> String {
    match m {
        method::MEKF_SURROGATE => "paper's bank (surrogate)".into(),
        method::MEKF_SURROGATE_KNOWN_ONSET => "paper's bank, known onset".into(),
        method::MEKF_SURROGATE_AUGMENTED => "augmented bank".into(),
        method::MEKF_SURROGATE_AUGMENTED_PRICED => "augmented bank, offsets priced".into(),
        method::MEKF_PHYSICS => "physics-twin bank".into(),
        method::LSTM_CLASSIFIER => "LSTM classifier".into(),
        TWIN_GENERATION => "twin generation".into(),
        other => other.replace('_', " "),
    }
}

/// A test set's name in figures: `twin test`; a dated real set `real (drop)` or
/// `real (group)` after its glitch policy (a set without the policy suffix is the first policy
/// of its configuration, `drop` in every shipped one); a noise-sweep set
/// `twin_test@noise_0.50mm` becomes `twin test, σ 0.50 mm`; others with spaces for `_`.
pub(crate) fn set_name(set: &str) -> String {
    if let Some((base, condition)) = set.split_once('@') {
        let condition = match condition
            .strip_prefix("noise_")
            .and_then(|c| c.strip_suffix("mm"))
        {
            Some(mm) => format!("σ {mm} mm"),
            None => condition.replace('_', " "),
        };
        return format!("{}, {condition}", set_name(base));
    }
    if let Some(rest) = set.strip_prefix("real_") {
        let (date, policy) = match rest.rsplit_once('_') {
            Some((date, p @ ("drop" | "group"))) => (date, p),
            _ => (rest, "drop"),
        };
        if !date.is_empty() && date.chars().all(|c| c.is_ascii_digit() || c == '_') {
            return format!("real ({policy})");
        }
    }
    set.replace('_', " ")
}

/// A short label name: `healthy`, `m1 stuck`, `m3 SSE`; other names with spaces for `_`, cut
/// to 16 characters.
pub(crate) fn short_label(name: &str) -> String {
    if let Some(rest) = name.strip_prefix("motor_")
        && let Some((motor, kind)) = rest.split_once('_')
        && motor.chars().all(|c| c.is_ascii_digit())
    {
        let kind = match kind {
            "stuck" => "stuck".to_string(),
            "steady_state_error" => "SSE".to_string(),
            other => other.replace('_', " "),
        };
        return format!("m{motor} {kind}");
    }
    let s = name.replace('_', " ");
    if s.chars().count() > 16 {
        let cut: String = s.chars().take(15).collect();
        format!("{cut}…")
    } else {
        s
    }
}

/// The same colour for a method in every figure; unknown methods take palette colours from 5 on.
pub(crate) fn method_colour(m: &str, fallback: usize) -> RGBColor {
    match m {
        method::MEKF_SURROGATE => PALETTE[0],
        method::MEKF_PHYSICS => PALETTE[1],
        method::LSTM_CLASSIFIER => PALETTE[2],
        method::MEKF_SURROGATE_AUGMENTED => PALETTE[4],
        method::MEKF_SURROGATE_AUGMENTED_PRICED => PALETTE[6],
        method::MEKF_SURROGATE_KNOWN_ONSET => PALETTE[9],
        TWIN_GENERATION => PALETTE[3],
        _ => colour(5 + fallback),
    }
}

/// Methods in a fixed order: the known ones first, then any others alphabetically.
pub(crate) fn method_order<'a>(names: impl IntoIterator<Item = &'a String>) -> Vec<String> {
    let known = [
        method::MEKF_SURROGATE,
        method::MEKF_SURROGATE_KNOWN_ONSET,
        method::MEKF_SURROGATE_AUGMENTED,
        method::MEKF_SURROGATE_AUGMENTED_PRICED,
        method::MEKF_PHYSICS,
        method::LSTM_CLASSIFIER,
    ];
    let mut all: Vec<String> = names.into_iter().cloned().collect();
    all.sort();
    all.dedup();
    let rank = |m: &String| known.iter().position(|k| k == m).unwrap_or(known.len());
    all.sort_by_key(|m| rank(m));
    all
}

/// A name safe inside a file name: anything but ASCII letters, digits, `-` and `_` becomes `_`.
pub(crate) fn file_part(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "_".into() } else { s }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_labels() {
        assert_eq!(short_label("healthy"), "healthy");
        assert_eq!(short_label("motor_1_stuck"), "m1 stuck");
        assert_eq!(short_label("motor_4_steady_state_error"), "m4 SSE");
        assert_eq!(short_label("something_else"), "something else");
        assert_eq!(
            short_label("a_very_long_label_name_indeed").chars().count(),
            16
        );
    }

    #[test]
    fn readable_set_names() {
        assert_eq!(set_name("twin_test"), "twin test");
        assert_eq!(set_name("real_2024_10_03"), "real (drop)");
        assert_eq!(set_name("real_2024_10_03_group"), "real (group)");
        assert_eq!(set_name("real_2024_10_03_drop"), "real (drop)");
        assert_eq!(set_name("real_healthy"), "real healthy");
        assert_eq!(set_name("twin_test@noise_0.50mm"), "twin test, σ 0.50 mm");
        assert_eq!(set_name("real_2024_10_03@x_y"), "real (drop), x y");
    }

    #[test]
    fn readable_method_names() {
        assert_eq!(
            method_name(method::MEKF_SURROGATE),
            "paper's bank (surrogate)"
        );
        assert_eq!(method_name(method::MEKF_PHYSICS), "physics-twin bank");
        assert_eq!(method_name("my_new_bank"), "my new bank");
    }

    #[test]
    fn file_parts_cannot_escape_the_folder() {
        assert_eq!(file_part("../../etc"), "______etc");
        assert_eq!(file_part("real_2024_10_03"), "real_2024_10_03");
        assert_eq!(file_part(""), "_");
    }
}
