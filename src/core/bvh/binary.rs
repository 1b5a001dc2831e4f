//! The binary form of a parsed clip: the store keeps it beside the original
//! bytes so an index rebuild never re-parses BVH text, and an index keeps
//! its skeleton in it. Versioned, little-endian, and decoded with bounds
//! checks: a damaged value is an error, never a panic.

use super::{Channel, Clip, Joint, Skeleton};

const MAGIC: &[u8; 4] = b"MDBC";
const VERSION: u8 = 1;

#[derive(Debug, thiserror::Error)]
#[error("stored pose data is damaged: {0}")]
pub struct CodecError(&'static str);

pub fn encode_clip(clip: &Clip) -> Vec<u8> {
    let mut out = Vec::with_capacity(64 + clip.motion.len() * 4);
    out.extend_from_slice(MAGIC);
    out.push(VERSION);
    out.extend_from_slice(&clip.frame_time.to_le_bytes());
    out.extend_from_slice(&(clip.frames as u64).to_le_bytes());
    out.extend_from_slice(&(clip.skeleton.joints.len() as u32).to_le_bytes());
    for j in &clip.skeleton.joints {
        let name = j.name.as_bytes();
        out.extend_from_slice(&(name.len() as u32).to_le_bytes());
        out.extend_from_slice(name);
        let parent = j.parent.map_or(u32::MAX, |p| p as u32);
        out.extend_from_slice(&parent.to_le_bytes());
        for v in j.offset {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.push(j.channels.len() as u8);
        for c in &j.channels {
            out.push(channel_code(*c));
        }
        out.extend_from_slice(&(j.end_sites.len() as u32).to_le_bytes());
        for e in &j.end_sites {
            for v in e {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    for v in &clip.motion {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

pub fn decode_clip(bytes: &[u8]) -> Result<Clip, CodecError> {
    let mut r = Reader { bytes, pos: 0 };
    if r.take(4)? != MAGIC {
        return Err(CodecError("bad magic"));
    }
    if r.u8()? != VERSION {
        return Err(CodecError("unknown version"));
    }
    let frame_time = r.f64()?;
    let frames = usize::try_from(r.u64()?).map_err(|_| CodecError("frame count"))?;
    let n_joints = r.u32()? as usize;
    // A joint takes at least 37 bytes: refuse counts the buffer cannot hold
    // before allocating for them.
    if n_joints > r.remaining() / 37 {
        return Err(CodecError("joint count larger than the data"));
    }
    let mut joints = Vec::with_capacity(n_joints);
    let mut channel_start = 0usize;
    for i in 0..n_joints {
        let len = r.u32()? as usize;
        let name = std::str::from_utf8(r.take(len)?)
            .map_err(|_| CodecError("joint name"))?
            .to_owned();
        let parent = match r.u32()? {
            u32::MAX => None,
            p if (p as usize) < i => Some(p as usize),
            _ => return Err(CodecError("parent index")),
        };
        let offset = [r.f64()?, r.f64()?, r.f64()?];
        let n_channels = r.u8()? as usize;
        let mut channels = Vec::with_capacity(n_channels);
        for _ in 0..n_channels {
            channels.push(channel_from_code(r.u8()?)?);
        }
        let n_end = r.u32()? as usize;
        if n_end > r.remaining() / 24 {
            return Err(CodecError("end site count larger than the data"));
        }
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
        .ok_or(CodecError("motion size"))?;
    if values.checked_mul(4) != Some(r.remaining()) {
        return Err(CodecError("motion length does not match frames x channels"));
    }
    let motion = r.bytes[r.pos..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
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

fn channel_from_code(code: u8) -> Result<Channel, CodecError> {
    Channel::ALL
        .get(usize::from(code))
        .copied()
        .ok_or(CodecError("channel code"))
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], CodecError> {
        if n > self.remaining() {
            return Err(CodecError("truncated"));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, CodecError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, CodecError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, CodecError> {
        let mut a = [0u8; 8];
        a.copy_from_slice(self.take(8)?);
        Ok(u64::from_le_bytes(a))
    }
    fn f64(&mut self) -> Result<f64, CodecError> {
        Ok(f64::from_bits(self.u64()?))
    }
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
