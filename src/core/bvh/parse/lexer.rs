//! Below the grammar: the text checks (UTF-8, no NUL or control bytes),
//! the header's tokens, small token readers, and error locations (line and
//! column, computed only when an error is reported).

use super::super::error::{ParseError, ParseErrorKind};

/// White space between header tokens.
pub(super) fn is_space(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | b'\r' | b'\x0b' | b'\x0c')
}

/// White space inside one frame line (a frame is exactly one line, so the
/// newline is not among them; a CR before the LF is).
pub(super) fn is_blank(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\r')
}

/// Control bytes that no text file contains.
fn is_control(b: u8) -> bool {
    (b < 0x20 && !is_space(b)) || b == 0x7f
}

/// Rejects input that is not UTF-8 or holds NUL bytes (binary files, UTF-16).
/// Both scans are word-at-a-time in std, a few percent of the parse time.
pub(super) fn check_text(src: &[u8]) -> Result<(), ParseError> {
    let bad = match std::str::from_utf8(src) {
        Err(e) => Some(e.valid_up_to()),
        Ok(_) if src.contains(&0) => src.iter().position(|&b| b == 0),
        Ok(_) => None,
    };
    match bad {
        None => Ok(()),
        Some(at) => {
            let byte = src.get(at).copied().unwrap_or(0);
            let found = if byte == 0 {
                "a NUL byte".to_owned()
            } else {
                format!("byte 0x{byte:02x}, which is not valid UTF-8")
            };
            Err(error_at(src, at, ParseErrorKind::NotText { found }, None))
        }
    }
}

/// Builds an error at byte offset `at`, computing its 1-based line and
/// column (in bytes) by rescanning the text before it.
pub(super) fn error_at(
    src: &[u8],
    at: usize,
    kind: ParseErrorKind,
    joint: Option<String>,
) -> ParseError {
    let (line, column) = locate(src, at);
    ParseError {
        kind,
        line,
        column,
        joint,
    }
}

pub(super) fn locate(src: &[u8], at: usize) -> (usize, usize) {
    let before = src.get(..at).unwrap_or(src);
    let line = 1 + before.iter().filter(|&&b| b == b'\n').count();
    let line_start = before
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |i| i + 1);
    (line, before.len() - line_start + 1)
}

/// A header token: its bytes and its byte offset in the text.
#[derive(Clone, Copy)]
pub(super) struct Tok<'a> {
    pub(super) text: &'a [u8],
    pub(super) at: usize,
}

impl Tok<'_> {
    pub(super) fn is(&self, keyword: &str) -> bool {
        self.text.eq_ignore_ascii_case(keyword.as_bytes())
    }
}

/// Splits the header into white-space separated words; `{` and `}` are
/// tokens of their own even when glued to a word.
#[derive(Clone, Copy)]
pub(super) struct Lexer<'a> {
    pub(super) src: &'a [u8],
    pub(super) pos: usize,
}

impl<'a> Lexer<'a> {
    pub(super) fn new(src: &'a [u8]) -> Lexer<'a> {
        Lexer { src, pos: 0 }
    }

    pub(super) fn next(&mut self) -> Result<Option<Tok<'a>>, ParseError> {
        while self.src.get(self.pos).is_some_and(|&b| is_space(b)) {
            self.pos += 1;
        }
        let start = self.pos;
        let Some(&first) = self.src.get(start) else {
            return Ok(None);
        };
        if first == b'{' || first == b'}' {
            self.pos += 1;
        } else {
            while let Some(&b) = self.src.get(self.pos) {
                if is_space(b) || b == b'{' || b == b'}' {
                    break;
                }
                if is_control(b) {
                    return Err(self.control_byte(self.pos, b));
                }
                self.pos += 1;
            }
        }
        Ok(Some(Tok {
            text: self.src.get(start..self.pos).unwrap_or_default(),
            at: start,
        }))
    }

    /// The token after the current one, without consuming anything.
    pub(super) fn peek(&self) -> Result<Option<Tok<'a>>, ParseError> {
        let mut copy = *self;
        copy.next()
    }

    /// A joint name: the rest of the line after ROOT or JOINT, up to a brace,
    /// trimmed. Names in the wild hold `:`, `.`, `-` and sometimes spaces, so
    /// the name is not a single word. `None` when the line has no name.
    pub(super) fn name(&mut self) -> Result<Option<Tok<'a>>, ParseError> {
        while self
            .src
            .get(self.pos)
            .is_some_and(|&b| b == b' ' || b == b'\t')
        {
            self.pos += 1;
        }
        let start = self.pos;
        let mut end = start;
        while let Some(&b) = self.src.get(self.pos) {
            if b == b'\n' || b == b'{' || b == b'}' {
                break;
            }
            if is_control(b) {
                return Err(self.control_byte(self.pos, b));
            }
            self.pos += 1;
            if !is_space(b) {
                end = self.pos;
            }
        }
        if end == start {
            return Ok(None);
        }
        Ok(Some(Tok {
            text: self.src.get(start..end).unwrap_or_default(),
            at: start,
        }))
    }

    fn control_byte(&self, at: usize, b: u8) -> ParseError {
        let kind = ParseErrorKind::NotText {
            found: format!("control byte 0x{b:02x}"),
        };
        error_at(self.src, at, kind, None)
    }
}

/// `keyword` at the start of `text`, ASCII case ignored; the rest of the word
/// (empty when the value is the next word).
pub(super) fn strip_keyword<'t>(text: &'t [u8], keyword: &[u8]) -> Option<&'t [u8]> {
    let head = text.get(..keyword.len())?;
    head.eq_ignore_ascii_case(keyword)
        .then(|| text.get(keyword.len()..).unwrap_or_default())
}

/// A non-negative decimal integer; `None` for anything else or overflow.
pub(super) fn parse_count(text: &[u8]) -> Option<usize> {
    if text.is_empty() {
        return None;
    }
    text.iter().try_fold(0usize, |acc, &b| {
        if b.is_ascii_digit() {
            acc.checked_mul(10)?.checked_add(usize::from(b - b'0'))
        } else {
            None
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_parse_only_plain_digits() {
        assert_eq!(parse_count(b"38"), Some(38));
        assert_eq!(parse_count(b""), None);
        assert_eq!(parse_count(b"-1"), None);
        assert_eq!(parse_count(b"3.0"), None);
        assert_eq!(parse_count(b"99999999999999999999999"), None);
    }

    #[test]
    fn locate_counts_lines_and_columns_from_one() {
        let src = b"ab\ncd\n";
        assert_eq!(locate(src, 0), (1, 1));
        assert_eq!(locate(src, 4), (2, 2));
        assert_eq!(locate(src, 6), (3, 1));
    }
}
