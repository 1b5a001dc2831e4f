//! The BVH parser: bytes in, a checked `Clip` or a located `ParseError` out.
//!
//! Owns the grammar (HIERARCHY / ROOT / JOINT / End Site / OFFSET / CHANNELS,
//! MOTION / Frames: / Frame Time:, one frame per line), the tolerances real
//! files need (BOM, CRLF, tabs, blank lines, trailing blanks, no final
//! newline, `e-007`, `.0083333`, names with `:` or spaces) and the limits that
//! keep a hostile file cheap. It must never panic on any input, never
//! allocate for a declared size before the bytes that would fill it are
//! there, and never allocate per value: the motion section, which is nearly
//! all of a file, is read in one pass over the bytes, plain decimals by an
//! exact fast path (`plain_decimal`) and everything else by `fast_float2`.
//!
//! Line and column numbers are computed only when an error is reported (a
//! rescan of the bytes before it), so the success path never counts lines.

use std::collections::HashMap;

use super::error::{Limit, ParseError, ParseErrorKind, describe};
use super::model::{Channel, Clip, Joint, Skeleton};

/// Upper bounds on what one file may declare. Every limit is checked where
/// the file first declares the quantity, before anything is allocated for it.
/// Any value is valid (a zero limit simply rejects every file that needs one
/// of the thing), so there is no separate checked form.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseLimits {
    /// Nested `{` blocks (a ROOT's block is depth 1; End Sites count).
    pub max_depth: usize,
    /// ROOT and JOINT blocks in the hierarchy.
    pub max_joints: usize,
    /// Channels per frame, over all joints.
    pub max_channels: usize,
    /// Frames declared by `Frames:`.
    pub max_frames: usize,
    /// Frames x channels.
    pub max_values: usize,
    /// Bytes in one joint name.
    pub max_name_len: usize,
}

impl Default for ParseLimits {
    /// Generous for any real capture (the largest rigs have a few hundred
    /// joints; 200 M values is 800 MB of `f32`), small enough that a file
    /// cannot make the service allocate without bound.
    fn default() -> Self {
        Self {
            max_depth: 64,
            max_joints: 1024,
            max_channels: 6144,
            max_frames: 1_000_000,
            max_values: 200_000_000,
            max_name_len: 256,
        }
    }
}

/// Parses a whole BVH file. See the module doc for what is accepted.
pub fn parse(bytes: &[u8], limits: &ParseLimits) -> Result<Clip, ParseError> {
    // The BOM is not part of the text: columns on line 1 count after it.
    let src = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if src.iter().all(|&b| is_space(b)) {
        return Err(ParseError {
            kind: ParseErrorKind::EmptyInput,
            line: 1,
            column: 1,
            joint: None,
        });
    }
    check_text(src)?;
    let mut parser = Parser {
        src,
        lex: Lexer { src, pos: 0 },
        limits,
        joints: Vec::new(),
        channel_count: 0,
    };
    parser.hierarchy()?;
    let (frames, frame_time, body) = parser.motion_header()?;
    let motion = parser.frames(body, frames)?;
    Ok(Clip {
        skeleton: Skeleton {
            joints: parser.joints,
            channel_count: parser.channel_count,
        },
        frame_time,
        motion,
        frames,
    })
}

/// White space between header tokens.
fn is_space(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | b'\r' | b'\x0b' | b'\x0c')
}

/// White space inside one frame line (a frame is exactly one line, so the
/// newline is not among them; a CR before the LF is).
fn is_blank(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\r')
}

/// Control bytes that no text file contains.
fn is_control(b: u8) -> bool {
    (b < 0x20 && !is_space(b)) || b == 0x7f
}

/// Rejects input that is not UTF-8 or holds NUL bytes (binary files, UTF-16).
/// Both scans are word-at-a-time in std, a few percent of the parse time.
fn check_text(src: &[u8]) -> Result<(), ParseError> {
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
fn error_at(src: &[u8], at: usize, kind: ParseErrorKind, joint: Option<String>) -> ParseError {
    let (line, column) = locate(src, at);
    ParseError {
        kind,
        line,
        column,
        joint,
    }
}

fn locate(src: &[u8], at: usize) -> (usize, usize) {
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
struct Tok<'a> {
    text: &'a [u8],
    at: usize,
}

impl Tok<'_> {
    fn is(&self, keyword: &str) -> bool {
        self.text.eq_ignore_ascii_case(keyword.as_bytes())
    }
}

/// Splits the header into white-space separated words; `{` and `}` are
/// tokens of their own even when glued to a word.
#[derive(Clone, Copy)]
struct Lexer<'a> {
    src: &'a [u8],
    pos: usize,
}

impl<'a> Lexer<'a> {
    fn next(&mut self) -> Result<Option<Tok<'a>>, ParseError> {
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
    fn peek(&self) -> Result<Option<Tok<'a>>, ParseError> {
        let mut copy = *self;
        copy.next()
    }

    /// A joint name: the rest of the line after ROOT or JOINT, up to a brace,
    /// trimmed. Names in the wild hold `:`, `.`, `-` and sometimes spaces, so
    /// the name is not a single word. `None` when the line has no name.
    fn name(&mut self) -> Result<Option<Tok<'a>>, ParseError> {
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

/// An open `{` block of the hierarchy.
enum Block {
    Joint {
        joint: usize,
        has_offset: bool,
        has_channels: bool,
    },
    EndSite {
        joint: usize,
        offset: Option<[f64; 3]>,
    },
}

impl Block {
    fn joint(&self) -> usize {
        match self {
            Block::Joint { joint, .. } | Block::EndSite { joint, .. } => *joint,
        }
    }
}

struct Parser<'a, 'l> {
    src: &'a [u8],
    lex: Lexer<'a>,
    limits: &'l ParseLimits,
    joints: Vec<Joint>,
    channel_count: usize,
}

impl<'a> Parser<'a, '_> {
    fn err(&self, at: usize, kind: ParseErrorKind, joint: Option<usize>) -> ParseError {
        let name = joint
            .and_then(|j| self.joints.get(j))
            .map(|j| j.name.clone());
        error_at(self.src, at, kind, name)
    }

    /// The offset to report "the end of the input" at.
    fn end(&self) -> usize {
        self.src.len()
    }

    fn next_or(
        &mut self,
        expected: &'static str,
        joint: Option<usize>,
    ) -> Result<Tok<'a>, ParseError> {
        match self.lex.next()? {
            Some(t) => Ok(t),
            None => Err(self.err(
                self.end(),
                ParseErrorKind::TruncatedHierarchy { expected },
                joint,
            )),
        }
    }

    /// HIERARCHY up to (and consuming) the MOTION keyword. Iterative with an
    /// explicit stack, so a deep file costs heap bounded by `max_depth`, never
    /// call stack.
    fn hierarchy(&mut self) -> Result<(), ParseError> {
        match self.lex.next()? {
            Some(t) if t.is("HIERARCHY") => {}
            other => {
                let at = other.map_or(0, |t| t.at);
                let found = describe(other.map(|t| t.text));
                return Err(self.err(at, ParseErrorKind::MissingHierarchy { found }, None));
            }
        }
        let mut names: HashMap<&'a [u8], usize> = HashMap::new();
        let mut stack: Vec<Block> = Vec::new();
        loop {
            let current = stack.last().map(Block::joint);
            let Some(tok) = self.lex.next()? else {
                let kind = if stack.is_empty() && !self.joints.is_empty() {
                    ParseErrorKind::MissingMotion {
                        found: describe(None),
                    }
                } else if stack.is_empty() {
                    ParseErrorKind::TruncatedHierarchy { expected: "ROOT" }
                } else {
                    ParseErrorKind::TruncatedHierarchy { expected: "}" }
                };
                return Err(self.err(self.end(), kind, current));
            };
            let found = || describe(Some(tok.text));
            if tok.text == b"}" {
                match stack.pop() {
                    None => {
                        let kind = ParseErrorKind::UnbalancedBraces {
                            detail: "a '}' closes no open block",
                            found: found(),
                        };
                        return Err(self.err(tok.at, kind, None));
                    }
                    Some(Block::Joint {
                        joint, has_offset, ..
                    }) => {
                        if !has_offset {
                            return Err(self.err(
                                tok.at,
                                ParseErrorKind::MissingOffset,
                                Some(joint),
                            ));
                        }
                    }
                    Some(Block::EndSite { joint, offset }) => match offset {
                        None => {
                            return Err(self.err(
                                tok.at,
                                ParseErrorKind::MissingOffset,
                                Some(joint),
                            ));
                        }
                        Some(o) => {
                            if let Some(j) = self.joints.get_mut(joint) {
                                j.end_sites.push(o);
                            }
                        }
                    },
                }
                continue;
            }
            if tok.text == b"{" {
                let kind = ParseErrorKind::UnbalancedBraces {
                    detail: "a '{' may only follow ROOT name, JOINT name or End Site",
                    found: found(),
                };
                return Err(self.err(tok.at, kind, current));
            }
            if tok.is("MOTION") {
                if !stack.is_empty() {
                    let kind = ParseErrorKind::UnbalancedBraces {
                        detail: "expected '}' to close every block before MOTION",
                        found: found(),
                    };
                    return Err(self.err(tok.at, kind, current));
                }
                if self.joints.is_empty() {
                    let kind = ParseErrorKind::UnexpectedToken {
                        expected: "ROOT",
                        found: found(),
                    };
                    return Err(self.err(tok.at, kind, None));
                }
                if self.channel_count == 0 {
                    return Err(self.err(tok.at, ParseErrorKind::NoChannels, None));
                }
                return Ok(());
            }
            if tok.is("ROOT") {
                if !stack.is_empty() {
                    let kind = ParseErrorKind::UnbalancedBraces {
                        detail: "expected '}' to close the previous ROOT before the next",
                        found: found(),
                    };
                    return Err(self.err(tok.at, kind, current));
                }
                self.open_joint(tok, None, &mut names, &mut stack)?;
                continue;
            }
            match stack.last_mut() {
                None => {
                    let expected = if self.joints.is_empty() {
                        "ROOT"
                    } else {
                        "ROOT or MOTION"
                    };
                    let kind = ParseErrorKind::UnexpectedToken {
                        expected,
                        found: found(),
                    };
                    return Err(self.err(tok.at, kind, None));
                }
                Some(Block::EndSite { joint, offset }) => {
                    let joint = *joint;
                    if tok.is("OFFSET") && offset.is_none() {
                        *offset = Some(self.offset(Some(joint))?);
                    } else {
                        let expected = if offset.is_none() {
                            "OFFSET in the End Site block"
                        } else {
                            "'}' to close the End Site block"
                        };
                        let kind = ParseErrorKind::UnexpectedToken {
                            expected,
                            found: found(),
                        };
                        return Err(self.err(tok.at, kind, Some(joint)));
                    }
                }
                Some(Block::Joint {
                    joint,
                    has_offset,
                    has_channels,
                }) => {
                    let joint = *joint;
                    if tok.is("OFFSET") && !*has_offset {
                        *has_offset = true;
                        let o = self.offset(Some(joint))?;
                        if let Some(j) = self.joints.get_mut(joint) {
                            j.offset = o;
                        }
                    } else if tok.is("CHANNELS") && !*has_channels {
                        *has_channels = true;
                        self.channels(joint)?;
                    } else if tok.is("JOINT") {
                        self.open_joint(tok, Some(joint), &mut names, &mut stack)?;
                    } else if tok.is("End") {
                        self.open_end_site(tok, joint, stack.len())?;
                        stack.push(Block::EndSite {
                            joint,
                            offset: None,
                        });
                    } else {
                        let kind = ParseErrorKind::UnexpectedToken {
                            expected: "OFFSET, CHANNELS, JOINT, End Site or '}' (OFFSET and CHANNELS once each)",
                            found: found(),
                        };
                        return Err(self.err(tok.at, kind, Some(joint)));
                    }
                }
            }
        }
    }

    /// After ROOT or JOINT: the name, the `{`, and a new joint.
    fn open_joint(
        &mut self,
        keyword: Tok<'a>,
        parent: Option<usize>,
        names: &mut HashMap<&'a [u8], usize>,
        stack: &mut Vec<Block>,
    ) -> Result<(), ParseError> {
        if stack.len() >= self.limits.max_depth {
            let kind = ParseErrorKind::LimitExceeded {
                limit: Limit::Depth,
                max: self.limits.max_depth,
            };
            return Err(self.err(keyword.at, kind, parent));
        }
        if self.joints.len() >= self.limits.max_joints {
            let kind = ParseErrorKind::LimitExceeded {
                limit: Limit::Joints,
                max: self.limits.max_joints,
            };
            return Err(self.err(keyword.at, kind, parent));
        }
        let Some(name) = self.lex.name()? else {
            let next = self.lex.peek()?;
            let at = next.map_or(self.end(), |t| t.at);
            let kind = if next.is_none() {
                ParseErrorKind::TruncatedHierarchy {
                    expected: "a joint name",
                }
            } else {
                ParseErrorKind::UnexpectedToken {
                    expected: "a joint name on the line of ROOT or JOINT",
                    found: describe(next.map(|t| t.text)),
                }
            };
            return Err(self.err(at, kind, parent));
        };
        if name.text.len() > self.limits.max_name_len {
            let kind = ParseErrorKind::LimitExceeded {
                limit: Limit::NameLength,
                max: self.limits.max_name_len,
            };
            return Err(self.err(name.at, kind, parent));
        }
        if let Some(&first) = names.get(name.text) {
            let kind = ParseErrorKind::DuplicateJoint {
                name: String::from_utf8_lossy(name.text).into_owned(),
                first_line: locate(self.src, first).0,
            };
            return Err(self.err(name.at, kind, parent));
        }
        let brace = self.next_or("'{' after the joint name", parent)?;
        if brace.text != b"{" {
            let kind = ParseErrorKind::UnexpectedToken {
                expected: "'{' after the joint name",
                found: describe(Some(brace.text)),
            };
            return Err(self.err(brace.at, kind, parent));
        }
        names.insert(name.text, name.at);
        let index = self.joints.len();
        self.joints.push(Joint {
            name: String::from_utf8_lossy(name.text).into_owned(),
            parent,
            offset: [0.0; 3],
            channels: Vec::new(),
            channel_start: self.channel_count,
            end_sites: Vec::new(),
        });
        stack.push(Block::Joint {
            joint: index,
            has_offset: false,
            has_channels: false,
        });
        Ok(())
    }

    /// After End: `Site` and the `{`.
    fn open_end_site(
        &mut self,
        keyword: Tok<'a>,
        joint: usize,
        depth: usize,
    ) -> Result<(), ParseError> {
        if depth >= self.limits.max_depth {
            let kind = ParseErrorKind::LimitExceeded {
                limit: Limit::Depth,
                max: self.limits.max_depth,
            };
            return Err(self.err(keyword.at, kind, Some(joint)));
        }
        let site = self.next_or("Site after End", Some(joint))?;
        if !site.is("Site") {
            let kind = ParseErrorKind::UnexpectedToken {
                expected: "Site after End",
                found: describe(Some(site.text)),
            };
            return Err(self.err(site.at, kind, Some(joint)));
        }
        let brace = self.next_or("'{' after End Site", Some(joint))?;
        if brace.text != b"{" {
            let kind = ParseErrorKind::UnexpectedToken {
                expected: "'{' after End Site",
                found: describe(Some(brace.text)),
            };
            return Err(self.err(brace.at, kind, Some(joint)));
        }
        Ok(())
    }

    /// The three numbers after OFFSET.
    fn offset(&mut self, joint: Option<usize>) -> Result<[f64; 3], ParseError> {
        let mut out = [0.0; 3];
        for slot in &mut out {
            let tok = self.next_or("the three numbers of OFFSET", joint)?;
            let value = match fast_float2::parse::<f64, _>(tok.text) {
                Ok(v) => v,
                Err(_) => {
                    let kind = ParseErrorKind::NotANumber {
                        expected: "one of the three numbers of OFFSET",
                        found: describe(Some(tok.text)),
                    };
                    return Err(self.err(tok.at, kind, joint));
                }
            };
            if !value.is_finite() {
                return Err(self.err(
                    tok.at,
                    ParseErrorKind::NotFinite {
                        found: describe(Some(tok.text)),
                    },
                    joint,
                ));
            }
            *slot = value;
        }
        Ok(out)
    }

    /// The count and names after CHANNELS.
    fn channels(&mut self, joint: usize) -> Result<(), ParseError> {
        let tok = self.next_or("the channel count after CHANNELS", Some(joint))?;
        let Some(declared) = parse_count(tok.text) else {
            let kind = ParseErrorKind::NotANumber {
                expected: "a whole channel count after CHANNELS",
                found: describe(Some(tok.text)),
            };
            return Err(self.err(tok.at, kind, Some(joint)));
        };
        if declared > self.limits.max_channels.saturating_sub(self.channel_count) {
            let kind = ParseErrorKind::LimitExceeded {
                limit: Limit::Channels,
                max: self.limits.max_channels,
            };
            return Err(self.err(tok.at, kind, Some(joint)));
        }
        let mut channels: Vec<Channel> = Vec::with_capacity(declared.min(6));
        for found in 0..declared {
            let next = self.lex.peek()?;
            // A mismatch is reported at the count, the token that is wrong.
            let Some(t) = next.filter(|t| !is_structural(t)) else {
                let kind = ParseErrorKind::ChannelCountMismatch { declared, found };
                return Err(self.err(tok.at, kind, Some(joint)));
            };
            self.lex.next()?;
            let Some(channel) = channel_from_bytes(t.text) else {
                return Err(self.err(
                    t.at,
                    ParseErrorKind::UnknownChannel {
                        found: describe(Some(t.text)),
                    },
                    Some(joint),
                ));
            };
            if channels.contains(&channel) {
                return Err(self.err(
                    t.at,
                    ParseErrorKind::DuplicateChannel { channel },
                    Some(joint),
                ));
            }
            channels.push(channel);
        }
        // More names than declared: count them for the message.
        let mut extra_lex = self.lex;
        let mut extra = 0usize;
        while let Some(t) = extra_lex.next()? {
            if channel_from_bytes(t.text).is_none() {
                break;
            }
            extra += 1;
        }
        if extra > 0 {
            let kind = ParseErrorKind::ChannelCountMismatch {
                declared,
                found: declared.saturating_add(extra),
            };
            return Err(self.err(tok.at, kind, Some(joint)));
        }
        self.channel_count += channels.len();
        if let Some(j) = self.joints.get_mut(joint) {
            j.channels = channels;
        }
        Ok(())
    }

    /// `Frames: n` and `Frame Time: t` after MOTION. Returns the frame count,
    /// the frame time and the offset where frame lines start.
    fn motion_header(&mut self) -> Result<(usize, f64, usize), ParseError> {
        let truncated = |p: &Self, expected: &'static str| {
            p.err(
                p.end(),
                ParseErrorKind::TruncatedMotion {
                    expected,
                    found: describe(None),
                },
                None,
            )
        };
        let Some(tok) = self.lex.next()? else {
            return Err(truncated(self, "Frames:"));
        };
        let count_tok = match strip_keyword(tok.text, b"Frames:") {
            None => {
                let kind = ParseErrorKind::UnexpectedToken {
                    expected: "Frames: after MOTION",
                    found: describe(Some(tok.text)),
                };
                return Err(self.err(tok.at, kind, None));
            }
            Some([]) => match self.lex.next()? {
                Some(t) => t,
                None => return Err(truncated(self, "the frame count after Frames:")),
            },
            Some(rest) => Tok {
                text: rest,
                at: tok.at + (tok.text.len() - rest.len()),
            },
        };
        let frames = match parse_count(count_tok.text) {
            Some(0) => return Err(self.err(count_tok.at, ParseErrorKind::ZeroFrames, None)),
            Some(n) if n <= self.limits.max_frames => n,
            Some(_) => {
                let kind = ParseErrorKind::LimitExceeded {
                    limit: Limit::Frames,
                    max: self.limits.max_frames,
                };
                return Err(self.err(count_tok.at, kind, None));
            }
            None if !count_tok.text.is_empty() && count_tok.text.iter().all(u8::is_ascii_digit) => {
                // All digits but past usize: certainly past any frame limit.
                let kind = ParseErrorKind::LimitExceeded {
                    limit: Limit::Frames,
                    max: self.limits.max_frames,
                };
                return Err(self.err(count_tok.at, kind, None));
            }
            None => {
                return Err(self.err(
                    count_tok.at,
                    ParseErrorKind::BadFrameCount {
                        found: describe(Some(count_tok.text)),
                    },
                    None,
                ));
            }
        };
        if frames
            .checked_mul(self.channel_count)
            .is_none_or(|v| v > self.limits.max_values)
        {
            let kind = ParseErrorKind::LimitExceeded {
                limit: Limit::Values,
                max: self.limits.max_values,
            };
            return Err(self.err(count_tok.at, kind, None));
        }

        let Some(frame) = self.lex.next()? else {
            return Err(truncated(self, "Frame Time:"));
        };
        let time_tok = if frame.is("Frame") {
            match self.lex.next()? {
                None => return Err(truncated(self, "Frame Time:")),
                Some(t) => match strip_keyword(t.text, b"Time:") {
                    Some([]) => match self.lex.next()? {
                        Some(t) => t,
                        None => return Err(truncated(self, "the frame time after Frame Time:")),
                    },
                    Some(rest) => Tok {
                        text: rest,
                        at: t.at + (t.text.len() - rest.len()),
                    },
                    None => {
                        let kind = ParseErrorKind::UnexpectedToken {
                            expected: "Frame Time:",
                            found: describe(Some(t.text)),
                        };
                        return Err(self.err(t.at, kind, None));
                    }
                },
            }
        } else {
            let kind = ParseErrorKind::UnexpectedToken {
                expected: "Frame Time: after the Frames: line",
                found: describe(Some(frame.text)),
            };
            return Err(self.err(frame.at, kind, None));
        };
        let frame_time = match fast_float2::parse::<f64, _>(time_tok.text) {
            Ok(t) if t.is_finite() && t > 0.0 => t,
            _ => {
                return Err(self.err(
                    time_tok.at,
                    ParseErrorKind::BadFrameTime {
                        found: describe(Some(time_tok.text)),
                    },
                    None,
                ));
            }
        };
        // Nothing else on the Frame Time line: frames start on the next one.
        let mut pos = self.lex.pos;
        while self.src.get(pos).is_some_and(|&b| is_blank(b)) {
            pos += 1;
        }
        match self.src.get(pos) {
            None => {}
            Some(b'\n') => pos += 1,
            Some(_) => {
                let mut rest = Lexer { src: self.src, pos };
                let t = rest.next()?;
                let kind = ParseErrorKind::UnexpectedToken {
                    expected: "the end of the Frame Time line",
                    found: describe(t.map(|t| t.text)),
                };
                return Err(self.err(pos, kind, None));
            }
        }
        Ok((frames, frame_time, pos))
    }

    /// The frame lines from `start` to the end: exactly `frames` non-blank
    /// lines of exactly `channel_count` values. Row-major
    /// `(frames, channel_count)`.
    fn frames(&self, start: usize, frames: usize) -> Result<Vec<f32>, ParseError> {
        let src = self.src;
        let n = src.len();
        let width = self.channel_count;
        // Each value takes at least two bytes (a digit and a separator), so
        // the bytes present bound what can honestly be filled.
        let remaining = n.saturating_sub(start);
        let mut motion: Vec<f32> =
            Vec::with_capacity(frames.saturating_mul(width).min(remaining / 2 + 1));
        let mut done = 0usize;
        let mut pos = start;
        while pos < n {
            let mut count = 0usize;
            let line_end = loop {
                while pos < n && is_blank(src[pos]) {
                    pos += 1;
                }
                if pos >= n {
                    break n;
                }
                if src[pos] == b'\n' {
                    pos += 1;
                    break pos - 1;
                }
                if count == 0 && done == frames {
                    return Err(self.err(
                        pos,
                        ParseErrorKind::TooManyFrames { declared: frames },
                        None,
                    ));
                }
                if count == width {
                    let found = width + count_words(src, pos);
                    return Err(self.err(
                        pos,
                        ParseErrorKind::WrongValueCount {
                            expected: width,
                            found,
                        },
                        None,
                    ));
                }
                let rest = &src[pos..];
                let (value, len) = match plain_decimal(rest) {
                    Some(r) => r,
                    None => fast_float2::parse_partial::<f32, _>(rest).unwrap_or((0.0, 0)),
                };
                if len == 0 || rest.get(len).is_some_and(|&b| !is_blank(b) && b != b'\n') {
                    let word = word_at(src, pos);
                    let kind = ParseErrorKind::NotANumber {
                        expected: "a number",
                        found: describe(Some(word)),
                    };
                    return Err(self.err(pos, kind, self.joint_of_channel(count)));
                }
                if !value.is_finite() {
                    let word = word_at(src, pos);
                    let kind = ParseErrorKind::NotFinite {
                        found: describe(Some(word)),
                    };
                    return Err(self.err(pos, kind, self.joint_of_channel(count)));
                }
                motion.push(value);
                count += 1;
                pos += len;
            };
            if count > 0 {
                if count != width {
                    return Err(self.err(
                        line_end,
                        ParseErrorKind::WrongValueCount {
                            expected: width,
                            found: count,
                        },
                        None,
                    ));
                }
                done += 1;
            }
        }
        if done < frames {
            return Err(self.err(
                n,
                ParseErrorKind::TooFewFrames {
                    declared: frames,
                    found: done,
                },
                None,
            ));
        }
        Ok(motion)
    }

    /// The joint whose channels include frame column `channel`.
    fn joint_of_channel(&self, channel: usize) -> Option<usize> {
        self.joints.iter().position(|j| {
            channel >= j.channel_start && channel - j.channel_start < j.channels.len()
        })
    }
}

/// Exact powers of ten in f64 (10^22 is the last one that is).
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The fast path for the values mocap files are made of, `-12.345678`: an
/// optional minus, digits, an optional fraction, then a separator or the end.
/// Returns the correctly rounded `f32` and the bytes used, or `None` to send
/// anything else (exponents, `+`, `inf`, long mantissas, ties) to
/// `fast_float2`.
///
/// Why not `fast_float2` for everything: its exact fast path for `f32` needs
/// the mantissa below 2^24, and `80.036700` is 8 digits, so most values took
/// its slower Eisel-Lemire path. Here the mantissa (below 2^53) and the power
/// of ten (at most 10^22) are exact in `f64`, so `m / 10^k` is the correctly
/// rounded `f64` of the decimal. Rounding that to `f32` is correct unless the
/// `f64` sits exactly on a midpoint between two `f32`s (then the decimal may
/// have been just off it, and the tie would be broken blindly): that case,
/// and magnitudes outside the normal `f32` range, fall back.
#[inline(always)]
fn plain_decimal(s: &[u8]) -> Option<(f32, usize)> {
    let negative = s.first() == Some(&b'-');
    let mut i = usize::from(negative);
    let mut mantissa: u64 = 0;
    let mut digits = 0usize;
    let mut scale = 0usize;
    let mut seen_dot = false;
    loop {
        match s.get(i) {
            Some(&b) if b.is_ascii_digit() => {
                // 19 digits always fit in a u64; longer ones go to fast_float2.
                if digits == 19 {
                    return None;
                }
                mantissa = mantissa * 10 + u64::from(b - b'0');
                digits += 1;
                scale += usize::from(seen_dot);
            }
            Some(b'.') if !seen_dot => seen_dot = true,
            None | Some(b' ' | b'\t' | b'\r' | b'\n') => break,
            Some(_) => return None,
        }
        i += 1;
    }
    if digits == 0 || mantissa > (1 << 53) {
        return None;
    }
    let q = mantissa as f64 / *POW10.get(scale)?;
    if mantissa != 0 {
        // Normal f32 range only, and not on an f32 rounding midpoint: the 29
        // low mantissa bits an f64 has beyond an f32 are exactly 100...0.
        if !(1e-37..1e38).contains(&q) || q.to_bits() & ((1 << 29) - 1) == 1 << 28 {
            return None;
        }
    }
    // Checked above: exact integer, normal range, no tie; `as` rounds to
    // nearest.
    let x = q as f32;
    Some((if negative { -x } else { x }, i))
}

/// Tokens that end a CHANNELS list early (so the count was too high) rather
/// than being a misspelt channel name.
fn is_structural(t: &Tok<'_>) -> bool {
    t.text == b"{"
        || t.text == b"}"
        || ["JOINT", "End", "OFFSET", "CHANNELS", "ROOT", "MOTION"]
            .iter()
            .any(|k| t.is(k))
}

fn channel_from_bytes(text: &[u8]) -> Option<Channel> {
    Channel::ALL
        .into_iter()
        .find(|c| c.name().as_bytes().eq_ignore_ascii_case(text))
}

/// `keyword` at the start of `text`, ASCII case ignored; the rest of the word
/// (empty when the value is the next word).
fn strip_keyword<'t>(text: &'t [u8], keyword: &[u8]) -> Option<&'t [u8]> {
    let head = text.get(..keyword.len())?;
    head.eq_ignore_ascii_case(keyword)
        .then(|| text.get(keyword.len()..).unwrap_or_default())
}

/// A non-negative decimal integer; `None` for anything else or overflow.
fn parse_count(text: &[u8]) -> Option<usize> {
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

/// The word of a frame line starting at `pos` (for error messages).
fn word_at(src: &[u8], pos: usize) -> &[u8] {
    let rest = src.get(pos..).unwrap_or_default();
    let len = rest
        .iter()
        .position(|&b| is_blank(b) || b == b'\n')
        .unwrap_or(rest.len());
    &rest[..len]
}

/// Words on the rest of the line from `pos` (for error messages).
fn count_words(src: &[u8], pos: usize) -> usize {
    let rest = src.get(pos..).unwrap_or_default();
    let line = &rest[..rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len())];
    line.split(|&b| is_blank(b))
        .filter(|w| !w.is_empty())
        .count()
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
    fn the_plain_decimal_fast_path_agrees_with_fast_float_bit_for_bit() {
        let samples = [
            "0",
            "-0",
            "0.0",
            "-0.000000",
            "80.036700",
            "-4.153310",
            "0.000005",
            "1.",
            ".5",
            "-.25",
            "123456789012345678",
            "16777217",
            "33554431",
            "0.1",
            "3.4028234",
            "1.17549435",
            "999999999999999",
            "0.000001",
        ];
        for s in samples {
            let fast = plain_decimal(s.as_bytes()).map(|(v, n)| (v.to_bits(), n));
            let reference = fast_float2::parse::<f32, _>(s)
                .ok()
                .map(|v| (v.to_bits(), s.len()));
            if let Some(f) = fast {
                assert_eq!(Some(f), reference, "{s}");
            }
        }
        assert!(plain_decimal(b"1e-007").is_none());
        assert!(plain_decimal(b"+1").is_none());
        assert!(plain_decimal(b"1.2.3").is_none());
        assert!(plain_decimal(b"-").is_none());
        assert_eq!(plain_decimal(b"12.5 7"), Some((12.5, 4)));
    }

    #[test]
    fn the_fast_path_matches_fast_float_on_many_random_decimals() {
        // A deterministic LCG walk over mantissas and scales, including
        // the 8- and 9-digit values where f32 ties are most likely.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..200_000 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let digits = 1 + (x >> 60) as u32 % 16;
            let m = (x >> 8) % 10u64.pow(digits);
            let k = (x >> 4) as usize % (digits as usize + 1);
            let text = format!("{m:0width$}", width = k + 1);
            let (int, frac) = text.split_at(text.len() - k);
            let s = if k == 0 {
                int.to_owned()
            } else {
                format!("{int}.{frac}")
            };
            let reference = fast_float2::parse::<f32, _>(&s).map(f32::to_bits).ok();
            if let Some((v, n)) = plain_decimal(s.as_bytes()) {
                assert_eq!(Some(v.to_bits()), reference, "{s}");
                assert_eq!(n, s.len());
            }
        }
    }

    #[test]
    fn locate_counts_lines_and_columns_from_one() {
        let src = b"ab\ncd\n";
        assert_eq!(locate(src, 0), (1, 1));
        assert_eq!(locate(src, 4), (2, 2));
        assert_eq!(locate(src, 6), (3, 1));
    }
}
