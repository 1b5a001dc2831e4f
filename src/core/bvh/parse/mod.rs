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
//!
//! The submodules follow the file: `lexer` (text checks, header tokens,
//! error locations), `hierarchy` (joints, offsets, channels), `motion`
//! (the frame count and time, then the frame lines), `decimal` (the fast
//! path for plain decimals) and `limits` (what one file may declare).

mod decimal;
mod hierarchy;
mod lexer;
mod limits;
mod motion;

use super::error::{ParseError, ParseErrorKind};
use super::model::{Clip, Joint, Skeleton};
use lexer::{Lexer, Tok, check_text, error_at, is_space};
pub use limits::ParseLimits;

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
        lex: Lexer::new(src),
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
}
