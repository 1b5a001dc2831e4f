//! The stored form of an index: versioned little-endian sections, decoded
//! with bounds checks so damaged bytes are an error, never a panic.

use super::rerank::Rerank;
use super::{BuildStats, Index, IndexError, IndexSettings, Lookup, Stage, mix, word_index};
use crate::core::bvh::binary::{decode_clip, encode_clip};
use crate::core::bvh::{Clip, Skeleton};
use crate::core::codec::{CodecError, Reader, Writer};
use crate::core::embed::Embedding;
use crate::core::hmm::GaussianHmm;
use crate::core::sets::MotionSet;
use crate::core::strings::{CostModel, MotionString};

const MAGIC: &[u8; 4] = b"MDBI";
/// 2 added each clip's splice frames after the build statistics; a
/// version 1 index reads as one without splices. 3 added, after the
/// settings, whether the re-ranking is room-free (several skeletons); a
/// version 2 index reads as one with the room origin, as it was built.
const VERSION: u8 = 3;

pub(super) fn corrupt(what: &str) -> IndexError {
    IndexError::Corrupt(what.to_owned())
}

impl From<CodecError> for IndexError {
    fn from(e: CodecError) -> Self {
        IndexError::Corrupt(e.to_string())
    }
}

pub fn encode(ix: &Index) -> Vec<u8> {
    let mut w = Writer::with_capacity(ix.coords.as_slice().len() * 8 + (1 << 16));
    w.raw(MAGIC);
    w.u8(VERSION);
    w.bytes(&serde_json::to_vec(&ix.settings).unwrap_or_default());
    w.u8(u8::from(ix.room_free));
    let skeleton_only = Clip {
        skeleton: ix.skeleton.clone(),
        frame_time: 1.0,
        motion: Vec::new(),
        frames: 0,
    };
    w.bytes(&encode_clip(&skeleton_only));
    w.bytes(&ix.embedding.to_bytes());
    w.rows(&ix.centres);
    w.rows(&ix.coords);
    w.usize(ix.clip_start.len());
    for &s in &ix.clip_start {
        w.usize(s);
    }
    w.usize(ix.strings.len());
    for s in &ix.strings {
        w.usize(s.symbols().len());
        for &c in s.symbols() {
            w.u32(c);
        }
    }
    w.usize(ix.sets.len());
    for s in &ix.sets {
        w.usize(s.medoid);
        w.usize(s.members.len());
        for &m in &s.members {
            w.usize(m);
        }
    }
    w.usize(ix.hmms.len());
    for h in &ix.hmms {
        w.bytes(&h.to_bytes());
    }
    match &ix.rerank {
        None => w.u8(0),
        Some(r) => {
            w.u8(1);
            w.bytes(&r.pca.to_bytes());
            w.rows(&r.coords);
            w.usize(r.starts.len());
            for &s in &r.starts {
                w.usize(s);
            }
        }
    }
    let st = &ix.stats;
    for v in [st.clips, st.frames, st.landmarks, st.clusters, st.sets] {
        w.usize(v);
    }
    w.usize(st.seconds.len());
    for (stage, s) in &st.seconds {
        w.bytes(stage.name().as_bytes());
        w.f64(*s);
    }
    w.usize(ix.splices.len());
    for clip in &ix.splices {
        w.usize(clip.len());
        for &f in clip {
            w.u32(f);
        }
    }
    w.into_bytes()
}

pub fn decode(bytes: &[u8]) -> Result<Index, IndexError> {
    let mut r = Reader::new(bytes);
    r.magic(MAGIC, "an index")?;
    let version = r.u8()?;
    if !(1..=VERSION).contains(&version) {
        return Err(corrupt("unknown index version"));
    }
    let settings: IndexSettings =
        serde_json::from_slice(r.bytes()?).map_err(|e| IndexError::Corrupt(e.to_string()))?;
    let room_free = match version {
        1 | 2 => false,
        _ => match r.u8()? {
            0 => false,
            1 => true,
            _ => return Err(corrupt("room-free flag")),
        },
    };
    let checked = settings
        .check_for(super::Skeletons::of_room_free(room_free))
        .map_err(|e| IndexError::Corrupt(e.to_string()))?;
    if checked.room_free != room_free {
        return Err(corrupt("a room-free index without rerank.mixed"));
    }
    let skeleton: Skeleton = decode_clip(r.bytes()?)
        .map_err(|e| IndexError::Corrupt(e.to_string()))?
        .skeleton;
    let layout = checked
        .features
        .layout(&skeleton)
        .map_err(|e| IndexError::Corrupt(e.to_string()))?;
    let embedding = Embedding::from_bytes(r.bytes()?)?;
    let centres = r.rows()?;
    let coords = r.rows()?;
    let n_start = r.count(8)?;
    let clip_start = (0..n_start)
        .map(|_| r.value())
        .collect::<Result<Vec<_>, _>>()?;
    let n_clips = r.count(8)?;
    let mut strings = Vec::with_capacity(n_clips);
    for _ in 0..n_clips {
        let n = r.count(4)?;
        let symbols = (0..n).map(|_| r.u32()).collect::<Result<Vec<_>, _>>()?;
        strings.push(MotionString::from_symbols(&symbols));
    }
    let n_sets = r.count(16)?;
    let mut sets = Vec::with_capacity(n_sets);
    for _ in 0..n_sets {
        let medoid = r.value()?;
        let n = r.count(8)?;
        let members = (0..n).map(|_| r.value()).collect::<Result<Vec<_>, _>>()?;
        sets.push(MotionSet { members, medoid });
    }
    let n_hmms = r.count(8)?;
    let hmms = (0..n_hmms)
        .map(|_| {
            GaussianHmm::from_bytes(r.bytes()?).map_err(|e| IndexError::Corrupt(e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let rerank = match (r.take(1)?[0], &settings.rerank, &checked.rerank) {
        (0, None, None) => None,
        (1, Some(rs), Some(rc)) => {
            let pca = Embedding::from_bytes(r.bytes()?)?;
            let coords = r.rows()?;
            let n = r.count(8)?;
            let starts = (0..n).map(|_| r.value()).collect::<Result<Vec<_>, _>>()?;
            if starts.len() != n_clips + 1 {
                return Err(corrupt("re-ranking clip count"));
            }
            Some(Rerank::from_parts(&skeleton, rs, rc, pca, coords, starts)?)
        }
        _ => return Err(corrupt("re-ranking section does not match the settings")),
    };
    let mut v = [0usize; 5];
    for slot in &mut v {
        *slot = r.value()?;
    }
    let n_sec = r.count(16)?;
    let mut seconds = Vec::with_capacity(n_sec);
    for _ in 0..n_sec {
        let name = std::str::from_utf8(r.bytes()?).map_err(|_| corrupt("stage name"))?;
        let s = r.f64()?;
        let known = Stage::from_name(name).ok_or_else(|| corrupt("stage name"))?;
        seconds.push((known, s));
    }
    let splices = if version >= 2 {
        let n = r.count(8)?;
        let mut all = Vec::with_capacity(n);
        for _ in 0..n {
            let k = r.count(4)?;
            let frames = (0..k).map(|_| r.u32()).collect::<Result<Vec<_>, _>>()?;
            if !frames.is_sorted() {
                return Err(corrupt("splice frames out of order"));
            }
            all.push(frames);
        }
        all
    } else {
        vec![Vec::new(); n_clips]
    };
    // Cross-checks, so a query never indexes out of bounds.
    let consistent = clip_start.len() == n_clips + 1
        && clip_start.windows(2).all(|w| w[0] <= w[1])
        && clip_start.last() == Some(&coords.rows())
        && hmms.len() == sets.len()
        && sets
            .iter()
            .all(|s| !s.members.is_empty() && s.members.iter().all(|&m| m < n_clips))
        && strings
            .iter()
            .all(|s| s.symbols().iter().all(|&c| (c as usize) < centres.rows()))
        && centres.cols() >= 1
        && centres.cols() <= coords.cols()
        && embedding.dims() == coords.cols()
        && hmms.iter().all(|h| h.dims() == coords.cols())
        && splices.len() == n_clips;
    if !consistent {
        return Err(corrupt("sections disagree"));
    }
    let costs = CostModel::new(&centres).map_err(|e| IndexError::Corrupt(e.to_string()))?;
    let priority = (0..n_clips as u64).map(|i| mix(settings.seed, i)).collect();
    let lookup = Lookup::new(
        word_index(&strings)?,
        &strings,
        &sets,
        rerank.as_ref(),
        (&coords, &clip_start),
        &settings,
    )?;
    let stats = BuildStats {
        clips: v[0],
        frames: v[1],
        landmarks: v[2],
        clusters: v[3],
        sets: v[4],
        seconds,
    };
    let pose_columns = super::pose_columns(&checked.features, &layout, rerank.as_ref());
    Ok(Index {
        pose_columns,
        features: checked.features,
        settings,
        skeleton,
        layout,
        embedding,
        centres,
        costs,
        coords,
        clip_start,
        strings,
        sets,
        hmms,
        priority,
        rerank,
        lookup,
        stats,
        splices,
        room_free,
    })
}
