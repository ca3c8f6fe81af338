//! A nesting-depth check run before urdf-rs sees a document: its XML deserializer recurses once
//! per nested element, so a file nested a few thousand levels deep overflowed the stack
//! (found by `tests/fuzz_urdf.rs`). A URDF needs about six levels (robot, link, visual,
//! geometry, mesh); anything past [`MAX_DEPTH`] is refused before parsing.

/// The deepest element nesting accepted.
pub(crate) const MAX_DEPTH: usize = 64;

/// The 1-based line of the first element that opens deeper than `max`, if any.
///
/// A lexical scan, not a parser: comments, CDATA, processing instructions and declarations are
/// skipped; quoted attribute values may hold `>`. Malformed XML is left for urdf-rs to report.
pub(crate) fn too_deep_at(text: &str, max: usize) -> Option<usize> {
    let bytes = text.as_bytes();
    let skip_to = |from: usize, end: &str| {
        text[from..]
            .find(end)
            .map_or(bytes.len(), |k| from + k + end.len())
    };
    let (mut i, mut depth) = (0, 0usize);
    while let Some(k) = text[i..].find('<') {
        let at = i + k;
        let rest = &text[at..];
        i = if rest.starts_with("<!--") {
            skip_to(at, "-->")
        } else if rest.starts_with("<![CDATA[") {
            skip_to(at, "]]>")
        } else if rest.starts_with("<?") {
            skip_to(at, "?>")
        } else if rest.starts_with("<!") {
            skip_to(at, ">")
        } else if rest.starts_with("</") {
            depth = depth.saturating_sub(1);
            skip_to(at, ">")
        } else {
            let mut j = at + 1;
            let mut quote = None;
            while j < bytes.len() {
                match (quote, bytes[j]) {
                    (None, b'"' | b'\'') => quote = Some(bytes[j]),
                    (Some(q), c) if c == q => quote = None,
                    (None, b'>') => break,
                    _ => {}
                }
                j += 1;
            }
            if j >= bytes.len() || bytes[j - 1] != b'/' {
                depth += 1;
                if depth > max {
                    return Some(1 + bytes[..at].iter().filter(|&&b| b == b'\n').count());
                }
            }
            j + 1
        };
        if i >= bytes.len() {
            break;
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_open_elements_and_skips_the_rest() {
        let doc = "<?xml version=\"1.0\"?>\n<!-- <a><a><a> -->\n<robot name=\"r>\">\n\
                   <link name=\"a\"/><link name=\"b\"><visual/></link>\n</robot>";
        assert_eq!(too_deep_at(doc, 2), None);
        assert_eq!(too_deep_at(doc, 1), Some(4));
        let deep = "<a>".repeat(10) + &"</a>".repeat(10);
        assert_eq!(too_deep_at(&deep, 9), Some(1));
        assert_eq!(too_deep_at(&deep, 10), None);
    }
}
