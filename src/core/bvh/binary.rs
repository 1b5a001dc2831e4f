//! The binary form of a parsed clip: the store keeps it beside the original
//! bytes so an index rebuild never re-parses BVH text, and an index keeps
//! its skeleton in it. Versioned, little-endian, and decoded with bounds
//! checks: a damaged value is an error, never a panic.

use super::{Channel, Clip, Joint, Skeleton};
pub use crate::core::codec::CodecError;
use crate::core::codec::{Reader, Writer};

const MAGIC: &[u8; 4] = b"MDBC";
const VERSION: u8 = 1;

/// Layout: magic, version `u8`, frame time `f64`, frames `u64`, joints
/// `u32`; per joint its name (`str32`), parent `u32` (`u32::MAX` for the
/// root), offset `f64 x 3`, channels `u8` and one `u8` code each, end sites
/// `u32` and `f64 x 3` each; then the motion, `f32 x frames x channels`.
pub fn encode_clip(clip: &Clip) -> Vec<u8> {
    let mut w = Writer::with_capacity(64 + clip.motion.len() * 4);
    w.raw(MAGIC);
    w.u8(VERSION);
    w.f64(clip.frame_time);
    w.usize(clip.frames);
    w.usize32(clip.skeleton.joints.len());
    for j in &clip.skeleton.joints {
        w.str32(&j.name);
        w.u32(j.parent.map_or(u32::MAX, |p| p as u32));
        w.f64s(&j.offset);
        // At most six channels, checked by the parser.
        w.u8(j.channels.len() as u8);
        for c in &j.channels {
            w.u8(channel_code(*c));
        }
        w.usize32(j.end_sites.len());
        for e in &j.end_sites {
            w.f64s(e);
        }
    }
    w.f32s(&clip.motion);
    w.into_bytes()
}

pub fn decode_clip(bytes: &[u8]) -> Result<Clip, CodecError> {
    let mut r = Reader::new(bytes);
    r.magic(MAGIC, "pose data")?;
    if r.u8()? != VERSION {
        return Err(r.error("unknown pose data version"));
    }
    let frame_time = r.f64()?;
    let frames = r.value()?;
    // A joint takes at least 37 bytes.
    let n_joints = r.count32(37)?;
    let mut joints = Vec::with_capacity(n_joints);
    let mut channel_start = 0usize;
    for i in 0..n_joints {
        let name = r.str32()?.to_owned();
        let parent = match r.u32()? {
            u32::MAX => None,
            p if (p as usize) < i => Some(p as usize),
            _ => return Err(r.error("parent index")),
        };
        let offset = [r.f64()?, r.f64()?, r.f64()?];
        let n_channels = usize::from(r.u8()?);
        let mut channels = Vec::with_capacity(n_channels);
        for _ in 0..n_channels {
            let code = r.u8()?;
            channels.push(channel_from_code(code).ok_or_else(|| r.error("channel code"))?);
        }
        let n_end = r.count32(24)?;
        let mut end_sites = Vec::with_capacity(n_end);
        for _ in 0..n_end {
            end_sites.push([r.f64()?, r.f64()?, r.f64()?]);
        }
        joints.push(Joint {
            name,
            parent,
            offset,
            channels,
            channel_start,
            end_sites,
        });
        channel_start += n_channels;
    }
    let values = frames
        .checked_mul(channel_start)
        .filter(|&v| v.checked_mul(4) == Some(r.remaining()))
        .ok_or_else(|| r.error("motion length does not match frames x channels"))?;
    let motion = r.f32s(values)?;
    r.finish()?;
    Ok(Clip {
        skeleton: Skeleton {
            joints,
            channel_count: channel_start,
        },
        frame_time,
        motion,
        frames,
    })
}

fn channel_code(c: Channel) -> u8 {
    match c {
        Channel::Xposition => 0,
        Channel::Yposition => 1,
        Channel::Zposition => 2,
        Channel::Xrotation => 3,
        Channel::Yrotation => 4,
        Channel::Zrotation => 5,
    }
}

fn channel_from_code(code: u8) -> Option<Channel> {
    Channel::ALL.get(usize::from(code)).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_clip() -> Clip {
        let root = Joint {
            name: "Hips".into(),
            parent: None,
            offset: [0.0, 1.0, 2.0],
            channels: vec![
                Channel::Xposition,
                Channel::Yposition,
                Channel::Zposition,
                Channel::Zrotation,
            ],
            channel_start: 0,
            end_sites: vec![],
        };
        let child = Joint {
            name: "mixamorig:Spine".into(),
            parent: Some(0),
            offset: [0.0, 10.0, 0.0],
            channels: vec![Channel::Yrotation],
            channel_start: 4,
            end_sites: vec![[0.0, 5.0, 0.0]],
        };
        Clip {
            skeleton: Skeleton {
                joints: vec![root, child],
                channel_count: 5,
            },
            frame_time: 1.0 / 30.0,
            motion: vec![0.0, 1.5, -2.0, 90.0, 45.0, 1.0, 2.0, 3.0, 4.0, 5.0],
            frames: 2,
        }
    }

    #[test]
    fn a_clip_survives_encoding_bit_for_bit() {
        let clip = tiny_clip();
        assert_eq!(decode_clip(&encode_clip(&clip)).unwrap(), clip);
    }

    #[test]
    fn every_truncation_of_an_encoded_clip_is_an_error_not_a_panic() {
        let bytes = encode_clip(&tiny_clip());
        for n in 0..bytes.len() {
            assert!(
                decode_clip(&bytes[..n]).is_err(),
                "prefix of {n} bytes decoded"
            );
        }
    }
}
