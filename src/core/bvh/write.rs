//! The BVH writer: a `Clip` back to text (tab indentation, LF line ends)
//! that `parse` reads back to the same hierarchy and bit-identical values.
//!
//! Owns only the text layout. It trusts the `Clip` invariants (unique,
//! single-line names; `motion.len() == frames * channel_count`); a clip built
//! by hand that breaks them is written as far as it goes and may not re-parse.

use std::fmt::{self, Write};

use super::model::{Clip, Skeleton};

/// The clip as BVH text. Floats are written with the shortest representation
/// that reads back to the same value (`{}` / `{:e}` of Rust are both
/// shortest-round-trip), so `parse(write(c)) == c` bit for bit.
pub fn write(clip: &Clip) -> String {
    let width = clip.skeleton.channel_count;
    // About 10 bytes a value is what mocap files take; a guess, not a bound.
    let mut out = String::with_capacity(4096 + clip.motion.len().saturating_mul(10));
    // Writing into a String cannot fail; the Result is an artefact of fmt.
    let _ = write_into(&mut out, clip, width);
    out
}

fn write_into(out: &mut String, clip: &Clip, width: usize) -> fmt::Result {
    out.push_str("HIERARCHY\n");
    write_hierarchy(out, &clip.skeleton)?;
    out.push_str("MOTION\n");
    writeln!(out, "Frames: {}", clip.frames)?;
    out.push_str("Frame Time: ");
    push_f64(out, clip.frame_time)?;
    out.push('\n');
    if width > 0 {
        for frame in clip.motion.chunks(width) {
            for (i, &v) in frame.iter().enumerate() {
                if i > 0 {
                    out.push(' ');
                }
                push_f32(out, v)?;
            }
            out.push('\n');
        }
    }
    Ok(())
}

/// Joints in file order: each joint's block opens where it appears and
/// closes after its last descendant. End Sites go after the child joints
/// (the model does not keep their relative order, and readers do not care).
fn write_hierarchy(out: &mut String, skeleton: &Skeleton) -> fmt::Result {
    let joints = &skeleton.joints;
    // Joints whose blocks are open, outermost first.
    let mut open: Vec<usize> = Vec::new();
    for (i, joint) in joints.iter().enumerate() {
        // Close the blocks that are not ancestors of this joint.
        while let Some(&top) = open.last() {
            if Some(top) == joint.parent {
                break;
            }
            open.pop();
            close_joint(out, skeleton, top, open.len())?;
        }
        let depth = open.len();
        let keyword = if joint.parent.is_none() {
            "ROOT"
        } else {
            "JOINT"
        };
        indent(out, depth);
        writeln!(out, "{keyword} {}", joint.name)?;
        indent(out, depth);
        out.push_str("{\n");
        indent(out, depth + 1);
        push_offset(out, joint.offset)?;
        indent(out, depth + 1);
        write!(out, "CHANNELS {}", joint.channels.len())?;
        for c in &joint.channels {
            write!(out, " {c}")?;
        }
        out.push('\n');
        open.push(i);
    }
    while let Some(top) = open.pop() {
        close_joint(out, skeleton, top, open.len())?;
    }
    Ok(())
}

/// The End Sites of joint `j` and its closing brace, at `depth`.
fn close_joint(out: &mut String, skeleton: &Skeleton, j: usize, depth: usize) -> fmt::Result {
    if let Some(joint) = skeleton.joints.get(j) {
        for &site in &joint.end_sites {
            indent(out, depth + 1);
            out.push_str("End Site\n");
            indent(out, depth + 1);
            out.push_str("{\n");
            indent(out, depth + 2);
            push_offset(out, site)?;
            indent(out, depth + 1);
            out.push_str("}\n");
        }
    }
    indent(out, depth);
    out.push_str("}\n");
    Ok(())
}

fn indent(out: &mut String, depth: usize) {
    for _ in 0..depth {
        out.push('\t');
    }
}

fn push_offset(out: &mut String, offset: [f64; 3]) -> fmt::Result {
    out.push_str("OFFSET");
    for v in offset {
        out.push(' ');
        push_f64(out, v)?;
    }
    out.push('\n');
    Ok(())
}

/// Plain decimals where they are short, exponent form for tiny and huge
/// magnitudes (plain `{}` would spell out 1e-30 with 30 zeros).
fn push_f32(out: &mut String, v: f32) -> fmt::Result {
    let a = v.abs();
    if a == 0.0 || (1e-5..1e16).contains(&a) {
        write!(out, "{v}")
    } else {
        write!(out, "{v:e}")
    }
}

fn push_f64(out: &mut String, v: f64) -> fmt::Result {
    let a = v.abs();
    if a == 0.0 || (1e-5..1e16).contains(&a) {
        write!(out, "{v}")
    } else {
        write!(out, "{v:e}")
    }
}
