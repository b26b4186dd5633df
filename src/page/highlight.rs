//! A small Rust highlighter for the code panels: colour only, so the text stays byte-exact.
//! Each source line becomes one `<span class="ln" data-n=..>`; the number is drawn by CSS from
//! the attribute, so selecting and copying the code copies only the code.

use std::fmt::Write as _;

use super::html::esc;

const KEYWORDS: &[&str] = &[
    "as", "async", "await", "break", "const", "continue", "crate", "dyn", "else", "enum", "extern", "false",
    "fn", "for", "if", "impl", "in", "let", "loop", "match", "mod", "move", "mut", "pub", "ref", "return",
    "self", "Self", "static", "struct", "super", "trait", "true", "type", "unsafe", "use", "where", "while",
];

fn tokens(code: &str) -> Vec<(Option<&'static str>, &str)> {
    let b = code.as_bytes();
    let n = b.len();
    let mut out: Vec<(Option<&'static str>, &str)> = Vec::new();
    let mut i = 0;
    let mut plain_start = 0;
    let is_ident = |c: u8| c.is_ascii_alphanumeric() || c == b'_' || c >= 0x80;
    // Finds the end of a quoted string starting at the opening quote `q`.
    let quoted_end = |start: usize| -> usize {
        let mut j = start + 1;
        while j < n {
            match b[j] {
                b'\\' => j += 2,
                b'"' => return j + 1,
                _ => j += 1,
            }
        }
        n
    };
    while i < n {
        let c = b[i];
        let next = |k: usize| b.get(i + k).copied().unwrap_or(0);
        let (class, end): (&'static str, usize) = if c == b'/' && next(1) == b'/' {
            ("com", code[i..].find('\n').map_or(n, |k| i + k))
        } else if c == b'/' && next(1) == b'*' {
            let mut depth = 0;
            let mut j = i;
            while j < n {
                if b[j] == b'/' && b.get(j + 1) == Some(&b'*') {
                    depth += 1;
                    j += 2;
                } else if b[j] == b'*' && b.get(j + 1) == Some(&b'/') {
                    depth -= 1;
                    j += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    j += 1;
                }
            }
            ("com", j.min(n))
        } else if (c == b'r' || (c == b'b' && next(1) == b'r')) && (i == 0 || !is_ident(b[i - 1])) && {
            let k = if c == b'b' { i + 2 } else { i + 1 };
            let hashes = b[k..].iter().take_while(|&&h| h == b'#').count();
            b.get(k + hashes) == Some(&b'"')
        } {
            let k = if c == b'b' { i + 2 } else { i + 1 };
            let hashes = b[k..].iter().take_while(|&&h| h == b'#').count();
            let close = format!("\"{}", "#".repeat(hashes));
            let body = k + hashes + 1;
            ("str", code[body..].find(&close).map_or(n, |e| body + e + close.len()))
        } else if c == b'"' || (c == b'b' && next(1) == b'"' && (i == 0 || !is_ident(b[i - 1]))) {
            let q = if c == b'b' { i + 1 } else { i };
            ("str", quoted_end(q))
        } else if c == b'\'' {
            if next(1) == b'\\' {
                let e = code[i + 2..].find('\'').map_or(n, |k| i + 2 + k + 1);
                ("str", e)
            } else if let Some(ch) = code[i + 1..].chars().next()
                && code[i + 1 + ch.len_utf8()..].starts_with('\'')
            {
                ("str", i + 1 + ch.len_utf8() + 1)
            } else {
                let mut j = i + 1;
                while j < n && is_ident(b[j]) {
                    j += 1;
                }
                ("lt", j)
            }
        } else if c.is_ascii_digit() && (i == 0 || !is_ident(b[i - 1])) {
            let mut j = i;
            while j < n && (is_ident(b[j]) || (b[j] == b'.' && b.get(j + 1).is_some_and(u8::is_ascii_digit)))
            {
                j += 1;
            }
            ("num", j)
        } else if (c.is_ascii_alphabetic() || c == b'_') && (i == 0 || !is_ident(b[i - 1])) {
            let mut j = i;
            while j < n && is_ident(b[j]) {
                j += 1;
            }
            let word = &code[i..j];
            if b.get(j) == Some(&b'!') && b.get(j + 1) != Some(&b'=') {
                ("mac", j + 1)
            } else if KEYWORDS.contains(&word) {
                ("kw", j)
            } else if word.as_bytes()[0].is_ascii_uppercase() {
                ("ty", j)
            } else {
                i = j;
                continue;
            }
        } else if c == b'#' && (next(1) == b'[' || (next(1) == b'!' && next(2) == b'[')) {
            let mut depth = 0;
            let mut j = i;
            while j < n {
                match b[j] {
                    b'[' => depth += 1,
                    b']' => {
                        depth -= 1;
                        if depth == 0 {
                            j += 1;
                            break;
                        }
                    }
                    b'\n' => break,
                    _ => {}
                }
                j += 1;
            }
            ("attr", j)
        } else {
            i += 1;
            continue;
        };
        // Never split a UTF-8 character, whatever the scanners above did.
        let mut end = end.clamp(i + 1, n);
        while !code.is_char_boundary(end) {
            end += 1;
        }
        if plain_start < i {
            out.push((None, &code[plain_start..i]));
        }
        out.push((Some(class), &code[i..end]));
        i = end;
        plain_start = end;
    }
    if plain_start < n {
        out.push((None, &code[plain_start..]));
    }
    out
}

/// One `<span class="ln" data-n=..>` per source line; the number is drawn by CSS from the
/// attribute, so selecting and copying the code copies only the code.
pub(super) fn highlight(code: &str, first_line: usize) -> String {
    let mut out = String::new();
    let mut line = first_line;
    let mut open = false;
    for (class, text) in tokens(code) {
        for (k, piece) in text.split('\n').enumerate() {
            if k > 0 {
                if !open {
                    let _ = write!(out, "<span class=\"ln\" data-n=\"{line}\">");
                }
                out.push_str("</span>\n");
                open = false;
                line += 1;
            }
            if piece.is_empty() {
                continue;
            }
            if !open {
                let _ = write!(out, "<span class=\"ln\" data-n=\"{line}\">");
                open = true;
            }
            match class {
                Some(c) => {
                    let _ = write!(out, "<span class=\"tok-{c}\">{}</span>", esc(piece));
                }
                None => out.push_str(&esc(piece)),
            }
        }
    }
    if open {
        out.push_str("</span>");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn classes(code: &str) -> Vec<(Option<&'static str>, &str)> {
        tokens(code).into_iter().filter(|(c, t)| c.is_some() || !t.trim().is_empty()).collect()
    }

    #[test]
    fn tokens_cover_the_text_exactly() {
        let code =
            "/// doc\nfn main() { let s = r#\"a \"q\" b\"#; let c = '\\''; 'a: loop { x!(1.5e3) } } // é\n";
        let joined: String = tokens(code).iter().map(|(_, t)| *t).collect();
        assert_eq!(joined, code);
    }

    #[test]
    fn keywords_strings_comments_lifetimes_and_macros() {
        let t = classes(
            "pub fn f<'a>(x: &'a str) -> Vec<u8> { println!(\"{x}\"); b'z'; 0x1F } /* a /* b */ c */",
        );
        let want = [
            (Some("kw"), "pub"),
            (Some("kw"), "fn"),
            (Some("lt"), "'a"),
            (Some("lt"), "'a"),
            (Some("ty"), "Vec"),
            (Some("mac"), "println!"),
            (Some("str"), "\"{x}\""),
            (Some("str"), "'z'"),
            (Some("num"), "0x1F"),
            (Some("com"), "/* a /* b */ c */"),
        ];
        let got: Vec<_> = t.into_iter().filter(|(c, _)| c.is_some()).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn attributes_and_raw_strings_are_one_token() {
        let got: Vec<_> = tokens("#[derive(Debug)]\nlet p = br##\"x\"# y\"##;")
            .into_iter()
            .filter(|(c, _)| c.is_some())
            .collect();
        assert_eq!(
            got,
            [(Some("attr"), "#[derive(Debug)]"), (Some("kw"), "let"), (Some("str"), "br##\"x\"# y\"##")]
        );
    }

    #[test]
    fn highlight_numbers_lines_and_escapes() {
        let html = highlight("let a = \"<b>\";\n\nx", 7);
        assert_eq!(
            html,
            "<span class=\"ln\" data-n=\"7\"><span class=\"tok-kw\">let</span> a = <span class=\"tok-str\">&quot;&lt;b&gt;&quot;</span>;</span>\n\
<span class=\"ln\" data-n=\"8\"></span>\n<span class=\"ln\" data-n=\"9\">x</span>"
        );
    }
}
