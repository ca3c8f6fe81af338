//! One line per event on standard error, as plain text or as JSON lines, for runs that are
//! watched in a terminal or read back from a batch job's log.
//!
//! The format is process-wide: [`set_format`] once at start-up (the command line's
//! `--log-format`); the default is text.

use std::sync::OnceLock;

use serde_json::{Map, Value};

/// How [`event`] writes its line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogFormat {
    /// The message as it is.
    #[default]
    Text,
    /// One JSON object per line: `event`, `message`, `unix_s` and the event's fields.
    Json,
}

static FORMAT: OnceLock<LogFormat> = OnceLock::new();

/// Sets the process-wide format; only the first call counts (returns whether it did).
pub fn set_format(format: LogFormat) -> bool {
    FORMAT.set(format).is_ok()
}

/// The process-wide format.
pub fn format() -> LogFormat {
    FORMAT.get().copied().unwrap_or_default()
}

/// The line [`event`] writes in `format`.
pub fn line(format: LogFormat, kind: &str, message: &str, fields: &[(&str, Value)]) -> String {
    match format {
        LogFormat::Text => message.to_string(),
        LogFormat::Json => {
            let mut obj = Map::new();
            obj.insert("event".into(), Value::from(kind));
            obj.insert("message".into(), Value::from(message));
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64());
            obj.insert("unix_s".into(), Value::from(now));
            for (k, v) in fields {
                obj.insert((*k).to_string(), v.clone());
            }
            Value::Object(obj).to_string()
        }
    }
}

/// Writes one event to standard error in the process-wide format.
pub fn event(kind: &str, message: &str, fields: &[(&str, Value)]) {
    eprintln!("{}", line(format(), kind, message, fields));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_and_json_lines() {
        let fields = [
            ("stage", Value::from("surrogate")),
            ("seconds", Value::from(1.5)),
        ];
        assert_eq!(
            line(LogFormat::Text, "stage", "surrogate: computed", &fields),
            "surrogate: computed"
        );
        let json: Value = serde_json::from_str(&line(
            LogFormat::Json,
            "stage",
            "surrogate: computed",
            &fields,
        ))
        .unwrap();
        assert_eq!(json["event"], "stage");
        assert_eq!(json["message"], "surrogate: computed");
        assert_eq!(json["stage"], "surrogate");
        assert_eq!(json["seconds"], 1.5);
        assert!(json["unix_s"].as_f64().unwrap() > 1.7e9);
    }
}
