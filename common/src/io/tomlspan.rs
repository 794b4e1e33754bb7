//! Line numbers of fields in TOML sources, for error messages that name file, line and field.

use toml::de::{DeTable, DeValue};

/// One step of a field path: a key or an array index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seg<'a> {
    /// A table key.
    Key(&'a str),
    /// An array element.
    Index(usize),
}

/// The 1-based line where the field at `path` starts in `src` (the deepest part of the path
/// that exists), or `None` if not even its first key is there.
pub fn line_of(src: &str, path: &[Seg<'_>]) -> Option<usize> {
    let doc = DeTable::parse(src).ok()?;
    let mut value: Option<&DeValue<'_>> = None;
    let mut table = Some(doc.get_ref());
    let mut span = None;
    for seg in path {
        match (*seg, table, value) {
            (Seg::Key(k), Some(t), _) => {
                let Some((key, v)) = t.get_key_value(k) else {
                    break;
                };
                span = Some(key.span());
                value = Some(v.get_ref());
            }
            (Seg::Index(i), _, Some(DeValue::Array(a))) => {
                let Some(v) = a.get(i) else { break };
                span = Some(v.span());
                value = Some(v.get_ref());
            }
            _ => break,
        }
        table = match value {
            Some(DeValue::Table(t)) => Some(t),
            _ => None,
        };
    }
    let offset = span?.start;
    Some(src[..offset.min(src.len())].matches('\n').count() + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_keys_indices_and_arrays_of_tables() {
        let src = "a = 1\n[b]\nc = [1,\n  2]\n\n[[e]]\nk = 1\n[[e]]\nk = 2\nz = 3\n";
        assert_eq!(line_of(src, &[Seg::Key("a")]), Some(1));
        assert_eq!(line_of(src, &[Seg::Key("b"), Seg::Key("c")]), Some(3));
        assert_eq!(
            line_of(src, &[Seg::Key("b"), Seg::Key("c"), Seg::Index(1)]),
            Some(4)
        );
        assert_eq!(
            line_of(src, &[Seg::Key("e"), Seg::Index(1), Seg::Key("z")]),
            Some(10)
        );
        // A missing leaf falls back to the deepest part that exists.
        assert_eq!(
            line_of(src, &[Seg::Key("e"), Seg::Index(1), Seg::Key("nope")]),
            Some(8)
        );
        assert_eq!(line_of(src, &[Seg::Key("nope")]), None);
    }
}
