//! The parser's error: what went wrong (`ParseErrorKind`, with a stable
//! snake_case code per variant) and where (1-based line and column of the
//! offending token, the joint being read). Owns only the error vocabulary and
//! its messages; it never inspects input itself.

use std::fmt;

use super::model::Channel;

/// Which of the `ParseLimits` a file went past.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Limit {
    Depth,
    Joints,
    Channels,
    Frames,
    Values,
    NameLength,
}

impl Limit {
    /// The `ParseLimits` field this limit is configured by.
    pub fn field(self) -> &'static str {
        match self {
            Limit::Depth => "max_depth",
            Limit::Joints => "max_joints",
            Limit::Channels => "max_channels",
            Limit::Frames => "max_frames",
            Limit::Values => "max_values",
            Limit::NameLength => "max_name_len",
        }
    }

    fn what(self) -> &'static str {
        match self {
            Limit::Depth => "nested blocks",
            Limit::Joints => "joints",
            Limit::Channels => "channels per frame",
            Limit::Frames => "frames",
            Limit::Values => "motion values (frames x channels)",
            Limit::NameLength => "bytes in a joint name",
        }
    }
}

impl fmt::Display for Limit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.field())
    }
}

/// What was wrong with the input. Every `found` string is a short quoted
/// excerpt of the input (or "the end of the input"), so messages say what was
/// expected and what was there instead.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParseErrorKind {
    #[error("the input is empty: expected a BVH file starting with HIERARCHY")]
    EmptyInput,
    #[error("the input is not text: found {found}")]
    NotText { found: String },
    #[error("expected HIERARCHY at the start of the file, found {found}")]
    MissingHierarchy { found: String },
    #[error("the HIERARCHY section is cut short: expected {expected}, found the end of the input")]
    TruncatedHierarchy { expected: &'static str },
    #[error("expected MOTION after the hierarchy, found {found}")]
    MissingMotion { found: String },
    #[error("the MOTION section is cut short: expected {expected}, found {found}")]
    TruncatedMotion {
        expected: &'static str,
        found: String,
    },
    #[error("unbalanced braces: {detail}, found {found}")]
    UnbalancedBraces { detail: &'static str, found: String },
    #[error(
        "expected one of the channel names Xposition, Yposition, Zposition, Xrotation, Yrotation, Zrotation, found {found}"
    )]
    UnknownChannel { found: String },
    #[error("CHANNELS declares {declared} channels but {found} channel names follow")]
    ChannelCountMismatch { declared: usize, found: usize },
    #[error("channel {channel} is listed twice for one joint")]
    DuplicateChannel { channel: Channel },
    #[error("joint name {name:?} is used twice (first on line {first_line})")]
    DuplicateJoint { name: String, first_line: usize },
    #[error("expected an OFFSET line in this block before its closing brace, found none")]
    MissingOffset,
    #[error("the hierarchy declares no channels at all, so frames would carry no values")]
    NoChannels,
    #[error("expected {expected} values on this frame line, found {found}")]
    WrongValueCount { expected: usize, found: usize },
    #[error("Frames: declares {declared} frames but only {found} frame lines follow")]
    TooFewFrames { declared: usize, found: usize },
    #[error("Frames: declares {declared} frames but more frame lines follow")]
    TooManyFrames { declared: usize },
    #[error("expected {expected}, found {found}")]
    NotANumber {
        expected: &'static str,
        found: String,
    },
    #[error("expected a finite number, found {found}")]
    NotFinite { found: String },
    #[error("expected a positive finite frame time in seconds, found {found}")]
    BadFrameTime { found: String },
    #[error("expected a whole number of frames after Frames:, found {found}")]
    BadFrameCount { found: String },
    #[error("Frames: declares zero frames; a clip needs at least one")]
    ZeroFrames,
    #[error("more {} than the {limit} limit of {max} allows", .limit.what())]
    LimitExceeded { limit: Limit, max: usize },
    #[error("expected {expected}, found {found}")]
    UnexpectedToken {
        expected: &'static str,
        found: String,
    },
}

impl ParseErrorKind {
    /// A stable machine-readable code; clients and tests match on these, so
    /// they never change once released.
    pub fn code(&self) -> &'static str {
        match self {
            ParseErrorKind::EmptyInput => "empty_input",
            ParseErrorKind::NotText { .. } => "not_text",
            ParseErrorKind::MissingHierarchy { .. } => "missing_hierarchy",
            ParseErrorKind::TruncatedHierarchy { .. } => "truncated_hierarchy",
            ParseErrorKind::MissingMotion { .. } => "missing_motion",
            ParseErrorKind::TruncatedMotion { .. } => "truncated_motion",
            ParseErrorKind::UnbalancedBraces { .. } => "unbalanced_braces",
            ParseErrorKind::UnknownChannel { .. } => "unknown_channel",
            ParseErrorKind::ChannelCountMismatch { .. } => "channel_count_mismatch",
            ParseErrorKind::DuplicateChannel { .. } => "duplicate_channel",
            ParseErrorKind::DuplicateJoint { .. } => "duplicate_joint",
            ParseErrorKind::MissingOffset => "missing_offset",
            ParseErrorKind::NoChannels => "no_channels",
            ParseErrorKind::WrongValueCount { .. } => "wrong_value_count",
            ParseErrorKind::TooFewFrames { .. } => "too_few_frames",
            ParseErrorKind::TooManyFrames { .. } => "too_many_frames",
            ParseErrorKind::NotANumber { .. } => "not_a_number",
            ParseErrorKind::NotFinite { .. } => "not_finite",
            ParseErrorKind::BadFrameTime { .. } => "bad_frame_time",
            ParseErrorKind::BadFrameCount { .. } => "bad_frame_count",
            ParseErrorKind::ZeroFrames => "zero_frames",
            ParseErrorKind::LimitExceeded { .. } => "limit_exceeded",
            ParseErrorKind::UnexpectedToken { .. } => "unexpected_token",
        }
    }
}

/// A rejected BVH input: the kind, the 1-based line and column (in bytes,
/// after any UTF-8 byte-order mark) of the offending token, and the joint
/// whose block or channel was being read, where one applies.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError {
    pub kind: ParseErrorKind,
    pub line: usize,
    pub column: usize,
    pub joint: Option<String>,
}

impl ParseError {
    /// The stable code of the kind (see `ParseErrorKind::code`).
    pub fn code(&self) -> &'static str {
        self.kind.code()
    }
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}, column {}", self.line, self.column)?;
        if let Some(joint) = &self.joint {
            write!(f, " (joint {joint:?})")?;
        }
        write!(f, ": {} [{}]", self.kind, self.kind.code())
    }
}

impl std::error::Error for ParseError {}

/// Longest excerpt of the input quoted in a message; enough to recognise the
/// token, short enough that a binary blob does not flood a log line.
const EXCERPT_MAX: usize = 40;

/// Quotes a token for a message; `None` is the end of the input.
pub(crate) fn describe(token: Option<&[u8]>) -> String {
    match token {
        None => "the end of the input".to_owned(),
        Some(t) => {
            let cut = &t[..t.len().min(EXCERPT_MAX)];
            let text = String::from_utf8_lossy(cut);
            if cut.len() < t.len() {
                format!("{text:?}...")
            } else {
                format!("{text:?}")
            }
        }
    }
}
