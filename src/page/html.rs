//! Small HTML and number helpers every part of the page uses.

/// Escapes text for element content and attribute values alike.
pub fn esc(s: &str) -> String {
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

/// A success rate as the page prints it.
pub(super) fn rate(r: f64) -> String {
    format!("{r:.2}")
}

/// Metres with a real minus sign, for axis labels and prose.
pub(super) fn metres(v: f64, digits: usize) -> String {
    let s = format!("{:.*}", digits, v.abs());
    let zero = s.bytes().all(|b| b == b'0' || b == b'.');
    if v < 0.0 && !zero { format!("\u{2212}{s}") } else { s }
}

pub(super) fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

pub(super) fn seed_list(seeds: &[u64]) -> String {
    seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
}

pub(super) fn duration(s: f64) -> String {
    if s < 60.0 {
        format!("{s:.1} s")
    } else {
        let total = s.round() as u64;
        format!("{} min {:02} s", total / 60, total % 60)
    }
}

pub(super) fn capitalised(text: &str) -> String {
    let mut chars = text.chars();
    chars.next().map(|c| c.to_uppercase().chain(chars).collect()).unwrap_or_default()
}

/// JSON for the script, made safe to sit inside `<script>`: no `<` can close the element.
pub(super) fn script_json(v: &serde_json::Value) -> String {
    v.to_string().replace('<', "\\u003c")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_numbers() {
        assert_eq!(esc("<a href=\"x\">&'</a>"), "&lt;a href=&quot;x&quot;&gt;&amp;&#39;&lt;/a&gt;");
        assert_eq!(
            (metres(-0.05, 2), metres(-0.001, 2), metres(0.3, 2)),
            ("\u{2212}0.05".into(), "0.00".into(), "0.30".into())
        );
        assert_eq!((duration(6.84), duration(125.4)), ("6.8 s".into(), "2 min 05 s".into()));
        assert_eq!(script_json(&serde_json::json!({"a": "</script>"})), "{\"a\":\"\\u003c/script>\"}");
    }
}
