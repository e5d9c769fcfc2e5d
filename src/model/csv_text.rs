//! The text of the CSV files hexrobust reads: a leading UTF-8 byte-order mark (which
//! Excel's "CSV UTF-8" writes) is dropped, and a header name holding a character that
//! cannot be seen (a byte-order mark inside the line, a carriage return from old Mac
//! line endings, a tab, a non-breaking or zero-width space, a control character) is
//! named plainly rather than reported as a name that merely does not match.

/// The UTF-8 byte-order mark.
pub const BOM: char = '\u{feff}';

/// `text` without a leading byte-order mark.
pub fn strip_bom(text: &str) -> &str {
    text.strip_prefix(BOM).unwrap_or(text)
}

/// What is invisible in the header name `name`, as words ("a carriage return (CR) …"),
/// or `None` when every character of it can be seen.
pub fn invisible(name: &str) -> Option<String> {
    let (at, c) = name.chars().enumerate().find(|(_, c)| is_invisible(*c))?;
    let what = match c {
        BOM => "a byte-order mark (U+FEFF, which some editors write at the start of a file)".to_string(),
        '\r' => {
            "a carriage return (CR): the file's lines end with CR alone (old Mac line endings)".to_string()
        }
        '\t' => "a tab".to_string(),
        '\u{a0}' => "a non-breaking space (U+00A0)".to_string(),
        '\u{200b}'..='\u{200d}' | '\u{2060}' => format!("a zero-width character (U+{:04X})", c as u32),
        c if c.is_control() => format!("the control character U+{:04X}", c as u32),
        c => format!("the invisible character U+{:04X}", c as u32),
    };
    Some(format!(
        "column `{}` holds {what} at character {}",
        shown(name),
        at + 1
    ))
}

/// `text` with every character that cannot be seen written as an escape (`\r`,
/// `\t`, `\u{feff}`), so that a message shows it.
pub fn shown(text: &str) -> String {
    text.chars()
        .map(|c| match c {
            '\r' => "\\r".to_string(),
            '\n' => "\\n".to_string(),
            '\t' => "\\t".to_string(),
            c if is_invisible(c) => format!("\\u{{{:x}}}", c as u32),
            c => c.to_string(),
        })
        .collect()
}

/// The fix for a name [`invisible`] flags.
pub const INVISIBLE_FIX: &str =
    "retype the column's name, and save the file as plain text (UTF-8) with LF or CRLF line endings";

fn is_invisible(c: char) -> bool {
    c.is_control()
        || (c.is_whitespace() && c != ' ')
        || matches!(c, BOM | '\u{200b}'..='\u{200d}' | '\u{2060}' | '\u{ad}')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invisible_characters_are_named() {
        assert_eq!(strip_bom("\u{feff}t_s,x"), "t_s,x");
        assert_eq!(strip_bom("t_s"), "t_s");
        assert_eq!(invisible("t_s"), None);
        assert_eq!(invisible("a b"), None);
        for (name, want) in [
            ("\u{feff}t_s", "byte-order mark"),
            ("gamma_deg\r0", "carriage return"),
            ("t_s\u{a0}", "non-breaking space"),
            ("t\u{200b}_s", "zero-width character (U+200B)"),
            ("t\t", "a tab"),
            ("t\u{1}", "control character U+0001"),
        ] {
            let m = invisible(name).unwrap();
            assert!(m.contains(want), "{name:?}: {m}");
            assert!(!m.contains(|c: char| is_invisible(c)), "shown escaped: {m}");
        }
    }
}
