//! MOTION: `Frames:` and `Frame Time:`, then the frame lines, read in one
//! pass over the bytes without allocating per value.

use super::super::error::{Limit, ParseError, ParseErrorKind, describe};
use super::Parser;
use super::decimal::plain_decimal;
use super::lexer::{Lexer, Tok, is_blank, parse_count, strip_keyword};

impl Parser<'_, '_> {
    /// `Frames: n` and `Frame Time: t` after MOTION. Returns the frame count,
    /// the frame time and the offset where frame lines start.
    pub(super) fn motion_header(&mut self) -> Result<(usize, f64, usize), ParseError> {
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
        let mut pos = skip_blanks(self.src, self.lex.pos);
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
    pub(super) fn frames(&self, start: usize, frames: usize) -> Result<Vec<f32>, ParseError> {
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
            // Nearly every line is `width` plain decimals: read it without
            // the checks of the general loop below, which takes any line
            // this does not (blank lines, exponents, errors to report)
            // from its start again.
            if done < frames {
                let before = motion.len();
                if let Some(next) = plain_line(src, pos, width, &mut motion) {
                    done += 1;
                    pos = next;
                    continue;
                }
                motion.truncate(before);
            }
            let mut count = 0usize;
            let line_end = loop {
                pos = skip_blanks(src, pos);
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

/// One frame line from `pos`: exactly `width` plain decimals (see
/// `plain_decimal`), blanks between, then blanks and the line's end. The
/// offset after the line, with the values pushed onto `out`; `None` for
/// anything else (then `out` holds a part of the line).
#[inline(always)]
fn plain_line(src: &[u8], mut pos: usize, width: usize, out: &mut Vec<f32>) -> Option<usize> {
    for _ in 0..width {
        pos = skip_blanks(src, pos);
        // A plain decimal ends at a blank, a line end or the input's end,
        // and is finite: the checks of the general loop hold.
        let (value, len) = plain_decimal(src.get(pos..)?)?;
        out.push(value);
        pos += len;
    }
    pos = skip_blanks(src, pos);
    match src.get(pos) {
        None => Some(pos),
        Some(b'\n') => Some(pos + 1),
        Some(_) => None,
    }
}

/// The offset of the first byte at or after `at` that is not a blank (or
/// the input's end).
#[inline(always)]
fn skip_blanks(src: &[u8], mut at: usize) -> usize {
    while src.get(at).is_some_and(|&b| is_blank(b)) {
        at += 1;
    }
    at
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
