//! The pure core stays pure: no file under `src/core` names an IO or
//! runtime crate (`tokio`, `sled`, `axum`) or the standard library's file
//! and network modules (`std::fs`, `std::net`). A scan of the source text,
//! comments left out, so a doc that says "no tokio" does not count.

use std::path::{Path, PathBuf};

const CRATES: &[&str] = &["tokio", "sled", "axum"];
const STD_MODULES: &[&str] = &["fs", "net"];

/// The `.rs` files below `dir`, in a stable order.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("a directory entry").path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            out.extend(rust_files(&path));
        } else if path.extension().is_some_and(|x| x == "rs") {
            out.push(path);
        }
    }
    out
}

/// The code of each line: `//` comments (doc comments too) and `/* */`
/// blocks blanked, string and char literals kept as they are.
fn code_lines(text: &str) -> Vec<String> {
    let mut lines = Vec::new();
    let mut in_block = false;
    for line in text.lines() {
        let mut code = String::new();
        let mut chars = line.chars().peekable();
        let mut in_string = false;
        while let Some(c) = chars.next() {
            if in_block {
                if c == '*' && chars.peek() == Some(&'/') {
                    chars.next();
                    in_block = false;
                }
                continue;
            }
            if in_string {
                code.push(c);
                if c == '\\' {
                    if let Some(n) = chars.next() {
                        code.push(n);
                    }
                } else if c == '"' {
                    in_string = false;
                }
                continue;
            }
            match (c, chars.peek()) {
                ('/', Some('/')) => break,
                ('/', Some('*')) => {
                    chars.next();
                    in_block = true;
                }
                // The char literal '"' opens no string.
                ('\'', Some('"')) => {
                    code.push(c);
                    code.extend(chars.next());
                }
                ('"', _) => {
                    in_string = true;
                    code.push(c);
                }
                _ => code.push(c),
            }
        }
        lines.push(code);
    }
    lines
}

/// The identifiers of a line of code, in order.
fn identifiers(code: &str) -> Vec<&str> {
    code.split(|c: char| !(c.is_alphanumeric() || c == '_'))
        .filter(|w| !w.is_empty())
        .collect()
}

/// What a line of code names that the core must not: a crate, or `std`
/// followed by `fs` or `net` (as `std::fs`, `std::{fs, ..}` or `std :: net`).
fn forbidden(code: &str) -> Option<String> {
    let words = identifiers(code);
    if let Some(c) = words.iter().find(|w| CRATES.contains(w)) {
        return Some((*c).to_owned());
    }
    let squeezed: String = code.chars().filter(|c| !c.is_whitespace()).collect();
    for m in STD_MODULES {
        let direct = format!("std::{m}");
        let at_word_end = |i: usize| {
            squeezed[i + direct.len()..]
                .chars()
                .next()
                .is_none_or(|c| !(c.is_alphanumeric() || c == '_'))
        };
        if squeezed.match_indices(&direct).any(|(i, _)| at_word_end(i)) {
            return Some(direct);
        }
        if let Some(i) = squeezed.find("std::{") {
            let group = &squeezed[i..];
            let group = &group[..group.find('}').unwrap_or(group.len())];
            if identifiers(group).contains(m) {
                return Some(direct);
            }
        }
    }
    None
}

#[test]
fn the_scan_finds_each_forbidden_name_and_ignores_comments_and_lookalikes() {
    let caught = |line: &str| forbidden(&code_lines(line)[0]);
    assert_eq!(caught("use tokio::sync::Mutex;").as_deref(), Some("tokio"));
    assert_eq!(caught("let db = sled::open(p)?;").as_deref(), Some("sled"));
    assert_eq!(
        caught("fn f(_: axum::http::Method) {}").as_deref(),
        Some("axum")
    );
    assert_eq!(
        caught("let t = std::fs::read(p);").as_deref(),
        Some("std::fs")
    );
    assert_eq!(
        caught("use std::{io, net::TcpStream};").as_deref(),
        Some("std::net")
    );
    assert_eq!(caught("//! no tokio, no sled"), None);
    assert_eq!(caught("let x = 1; // std::fs is not used"), None);
    assert_eq!(caught("use std::fmt;"), None);
    assert_eq!(caught("let sledge = tokio_like;"), None);
    assert_eq!(caught("use std::fs_like;"), None);
    assert_eq!(
        caught("if b == b'\"' { tokio::spawn(f); }").as_deref(),
        Some("tokio")
    );
}

#[test]
fn no_file_under_src_core_uses_tokio_sled_axum_std_fs_or_std_net() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let files = rust_files(&root.join("src/core"));
    assert!(files.len() > 10, "src/core holds the core's files");
    let mut found = Vec::new();
    for path in files {
        let text = std::fs::read_to_string(&path).expect("a readable source file");
        for (i, code) in code_lines(&text).iter().enumerate() {
            if let Some(name) = forbidden(code) {
                let shown = path.strip_prefix(root).unwrap_or(&path).display();
                found.push(format!(
                    "{shown}:{}: uses {name}: {}",
                    i + 1,
                    text.lines().nth(i).unwrap_or("").trim()
                ));
            }
        }
    }
    assert!(
        found.is_empty(),
        "src/core must stay pure (no IO, no runtime; ARCHITECTURE.md):\n{}",
        found.join("\n")
    );
}
