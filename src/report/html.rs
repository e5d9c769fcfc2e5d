//! The pages' HTML vocabulary: escaping, the one stylesheet, the document shell with
//! its table of contents, inline PNG figures, the calibration badge and the study's
//! values flattened into rows. Every report page is built with these, so every page
//! escapes, links and looks the same.

use crate::study::Study;
use serde_json::Value;
use std::fmt::Write as _;

/// Standard base64 (RFC 4648, with padding).
pub(crate) fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[((n >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Escapes text for HTML content and attribute values.
pub(crate) fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// The one stylesheet of every report page, embedded in each (a page is one file).
/// At a 1400 px window the body is about 1300 px wide: a page's widest tables (the
/// Monte Carlo summaries, twelve columns) fit without scrolling, and every table sits
/// in a `div.scroll` ([`document`]) so that a wider one scrolls inside the page
/// instead of widening it.
pub(crate) const CSS: &str = "
body { font-family: 'DejaVu Sans', Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1300px; color: #222; line-height: 1.45; padding: 0 1.5em; }
h1 { font-size: 1.7em; margin-bottom: 0.2em; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 2em; }
p, dl, ul { max-width: 75em; }
nav.toc { border: 1px solid #ccc; background: #f7f7f7; padding: 0.4em 1em; margin: 1em 0; font-size: 0.92em; }
nav.toc ol { columns: 3 16em; margin: 0.3em 0; padding-left: 1.6em; }
nav.toc li { break-inside: avoid; }
nav.toc a { text-decoration: none; }
nav.toc a:hover { text-decoration: underline; }
div.scroll { overflow-x: auto; max-width: 100%; margin: 0.8em 0; }
div.scroll > table { margin: 0; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; vertical-align: top; }
th { background: #f2f2f2; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
span.ci { display: block; color: #555; font-size: 0.86em; }
td.key { font-family: 'DejaVu Sans Mono', Menlo, Consolas, monospace; overflow-wrap: break-word; }
td.value { font-variant-numeric: tabular-nums; overflow-wrap: break-word; }
td.strong { font-weight: bold; }
p.note { color: #555; font-size: 0.9em; margin: 0.3em 0; }
p.meta { color: #444; margin: 0.2em 0; }
section.verdict { border: 2px solid #444; border-radius: 6px; padding: 0.4em 1.2em 0.8em; margin: 1em 0 1.5em; background: #fafafa; }
section.verdict h2 { margin-top: 0.4em; }
div.exact { background: #eef5ee; border: 1px solid #9c9; padding: 0.5em 1em; margin: 1em 0; }
div.warn { background: #fff3cd; border: 1px solid #e0c060; padding: 0.5em 1em; margin: 1em 0; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 0.92em; color: #333; margin-top: 0.3em; max-width: 75em; }
dl dt { font-weight: bold; margin-top: 0.5em; }
dl dd { margin-left: 1.5em; }
tr.calibrated td { background: #ffe9c7; }
tr.uncertain td { background: #e8f0fb; }
span.badge { display: inline-block; background: #b35900; color: #fff; font-size: 0.75em; font-weight: bold; letter-spacing: 0.04em; padding: 0.05em 0.45em; border-radius: 0.3em; margin-left: 0.6em; vertical-align: 0.1em; font-family: 'DejaVu Sans', Helvetica, Arial, sans-serif; }
section.model p { max-width: 60em; }
p.eq { margin: 0.4em 0 0.4em 2em; }
p.eq code { font-size: 1em; }
";

/// The value of attribute `name` in the opening tag `tag` (`<h2 id="x" …>`), if any.
fn attribute<'t>(tag: &'t str, name: &str) -> Option<&'t str> {
    let key = format!(" {name}=\"");
    let start = tag.find(&key)? + key.len();
    let len = tag[start..].find('"')?;
    Some(&tag[start..start + len])
}

/// Every `id` of the page's elements, in order.
pub(crate) fn ids(html: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = html;
    while let Some(i) = rest.find(" id=\"") {
        let tail = &rest[i + 5..];
        let Some(len) = tail.find('"') else { break };
        out.push(tail[..len].to_string());
        rest = &tail[len..];
    }
    out
}

/// The text of an element's content: tags dropped, entities kept.
fn text_of(html: &str) -> String {
    let mut out = String::new();
    let mut in_tag = false;
    for c in html.chars() {
        match c {
            '<' => in_tag = true,
            '>' => in_tag = false,
            c if !in_tag => out.push(c),
            _ => {}
        }
    }
    out.trim().to_string()
}

/// An id from a heading's text: lower-case ASCII letters and digits joined by '-'.
fn slug(text: &str) -> String {
    let mut out = String::new();
    for c in text.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    let out = out.trim_end_matches('-').to_string();
    if out.is_empty() {
        "section".into()
    } else {
        out
    }
}

/// A whole report page: the head with the one stylesheet ([`CSS`]), then `body`
/// (which opens with the page's `<h1>`) with
///
/// - a table of contents after the `<h1>`: every `<h2>` in order, linked by its id
///   (a heading without one is given one from its text, unique on the page);
/// - every `<table>` that is not already in one inside a `<div class="scroll">`, so
///   that a table wider than the page scrolls inside it.
///
/// Tables are not nested on any page, which the wrapping relies on.
pub(crate) fn document(title: &str, body: &str) -> String {
    let mut taken: Vec<String> = ids(body);
    let mut toc: Vec<(String, String)> = Vec::new();
    let mut out = String::with_capacity(body.len() + 4096);
    let mut rest = body;
    // headings
    while let Some(i) = rest.find("<h2") {
        out.push_str(&rest[..i]);
        let tail = &rest[i..];
        let (Some(open_end), Some(close)) = (tail.find('>'), tail.find("</h2>")) else {
            out.push_str(tail);
            rest = "";
            break;
        };
        let open = &tail[..open_end];
        let inner = &tail[open_end + 1..close];
        let id = match attribute(open, "id") {
            Some(id) => {
                out.push_str(open);
                id.to_string()
            }
            None => {
                let base = slug(&text_of(inner));
                let mut id = base.clone();
                let mut k = 2;
                while taken.contains(&id) {
                    id = format!("{base}-{k}");
                    k += 1;
                }
                taken.push(id.clone());
                let _ = write!(out, "<h2 id=\"{id}\"{}", &open[3..]);
                id
            }
        };
        toc.push((id, text_of(inner)));
        out.push_str(&tail[open_end..close + 5]);
        rest = &tail[close + 5..];
    }
    out.push_str(rest);
    // tables
    let body = out;
    let mut out = String::with_capacity(body.len() + 1024);
    let mut rest = body.as_str();
    while let Some(i) = rest.find("<table") {
        let before = &rest[..i];
        out.push_str(before);
        let wrapped = out.trim_end().ends_with("<div class=\"scroll\">");
        let tail = &rest[i..];
        let end = tail.find("</table>").map_or(tail.len(), |e| e + "</table>".len());
        if wrapped {
            out.push_str(&tail[..end]);
        } else {
            out.push_str("<div class=\"scroll\">");
            out.push_str(&tail[..end]);
            out.push_str("</div>");
        }
        rest = &tail[end..];
    }
    out.push_str(rest);
    // the table of contents after the h1
    let nav = if toc.is_empty() {
        String::new()
    } else {
        let mut n = String::from("<nav class=\"toc\" id=\"contents\"><b>Contents</b>\n<ol>\n");
        for (id, text) in &toc {
            let _ = writeln!(n, "<li><a href=\"#{id}\">{text}</a></li>");
        }
        n.push_str("</ol>\n</nav>\n");
        n
    };
    let body = match out.find("</h1>") {
        Some(i) => format!("{}\n{nav}{}", &out[..i + 5], &out[i + 5..]),
        None => format!("{nav}{out}"),
    };
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n",
        esc(title)
    )
}

/// A figure's `<img>`: its PNG inline, shown at its layout size (`size`, CSS pixels;
/// the bitmap has [`super::raster::PNG_SCALE`] times as many pixels each way).
pub(crate) fn img(png: &[u8], size: (u32, u32), alt: &str) -> String {
    format!(
        "<img src=\"data:image/png;base64,{}\" width=\"{}\" height=\"{}\" alt=\"{}\">",
        base64(png),
        size.0,
        size.1,
        esc(alt)
    )
}

/// The badge of a calibrated parameter.
pub(crate) const CALIBRATION_BADGE: &str = "<span class=\"badge\">CALIBRATION</span>";

pub(crate) fn value_text(v: &Value) -> String {
    match v {
        Value::Null => "—".into(),
        Value::String(s) => s.clone(),
        Value::Array(a) => format!("[{}]", a.iter().map(value_text).collect::<Vec<_>>().join(", ")),
        other => other.to_string(),
    }
}

/// `(section, key, value)` of every leaf of the study, nested tables flattened with dots.
pub(crate) fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(m) => {
            for (k, v) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        leaf => out.push((prefix.to_string(), value_text(leaf))),
    }
}

/// Whether the parameter `field` (dotted, e.g. `actuator.mass_kg`) is listed in
/// `study.calibrated`, itself or through a table above it.
pub(crate) fn is_calibrated(study: &Study, field: &str) -> bool {
    study.calibrated.iter().any(|name| {
        field == name
            || field
                .strip_prefix(name.as_str())
                .is_some_and(|rest| rest.starts_with('.'))
    })
}

/// A scrolling table of text cells (the margins and coupling sections' style): the
/// header row, then one row per entry, every cell escaped.
pub(crate) fn table_html(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut h = String::from("<div class=\"scroll\"><table class=\"margins\">\n<tr>");
    for c in header {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    h.push_str("</tr>\n");
    for r in rows {
        h.push_str("<tr>");
        for c in r {
            let _ = write!(h, "<td>{}</td>", esc(c));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table></div>\n");
    h
}
