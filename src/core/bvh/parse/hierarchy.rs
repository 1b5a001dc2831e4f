//! HIERARCHY: ROOT / JOINT / End Site blocks with their OFFSET and
//! CHANNELS, read iteratively with an explicit stack up to MOTION.

use std::collections::HashMap;

use super::super::error::{Limit, ParseError, ParseErrorKind, describe};
use super::super::model::{Channel, Joint};
use super::Parser;
use super::lexer::{Tok, locate, parse_count};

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

impl<'a> Parser<'a, '_> {
    /// HIERARCHY up to (and consuming) the MOTION keyword. Iterative with an
    /// explicit stack, so a deep file costs heap bounded by `max_depth`, never
    /// call stack.
    pub(super) fn hierarchy(&mut self) -> Result<(), ParseError> {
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
