//! The stored form of an index generation and of an incremental delta: a
//! header naming the clips in index order, then the bytes `core::index`
//! encodes. The store owns this layout (the indexer hands it an index and
//! gets one back); the chunks and pointers that hold the bytes are
//! `generations.rs`'s.
//!
//! Layout, written with the one codec (`core::codec`):
//!
//! ```text
//! magic "MDBG", version u8 1
//! clips u64, then per clip its id u64; per clip its name (str32)
//! frame times u64 (0 or one per clip), then f64 each
//! the index bytes (`Index::to_bytes`) or the delta's (`Delta::to_bytes`)
//! ```
//!
//! Generations stored before this layout (a u64 length, a JSON array
//! `[ids, names, frame times]`, then the index bytes) still read: they
//! never start with the magic, whose bytes as a JSON length would be over
//! a gigabyte.

use super::StoreError;
use crate::core::codec::{CodecError, Reader, Writer};
use crate::core::index::{Delta, Index};
use crate::domain::ClipId;

const MAGIC: &[u8; 4] = b"MDBG";
const VERSION: u8 = 1;

/// The clips of a stored generation in index order: their ids, names and,
/// for a full generation, frame times (an incremental step needs them for
/// the sets it retrains; generations stored before they were kept have
/// none, and the store's clips give them).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GenerationHeader {
    pub clip_ids: Vec<ClipId>,
    pub names: Vec<String>,
    pub frame_times: Vec<f64>,
}

impl GenerationHeader {
    fn encode(&self, w: &mut Writer) {
        w.raw(MAGIC);
        w.u8(VERSION);
        w.usize(self.clip_ids.len());
        self.clip_ids.iter().for_each(|id| w.u64(id.0));
        self.names.iter().for_each(|n| w.str32(n));
        w.usize(self.frame_times.len());
        w.f64s(&self.frame_times);
    }

    /// The header, and the bytes after it.
    fn decode(bytes: &[u8]) -> Result<(GenerationHeader, &[u8]), StoreError> {
        if !bytes.starts_with(MAGIC) {
            return legacy(bytes);
        }
        let mut r = Reader::new(bytes);
        let header = (|| -> Result<GenerationHeader, CodecError> {
            r.magic(MAGIC, "a generation")?;
            if r.u8()? != VERSION {
                return Err(r.error("unknown generation version"));
            }
            // An id is 8 bytes, a name at least 4.
            let n = r.count(12)?;
            let clip_ids = (0..n)
                .map(|_| r.u64().map(ClipId))
                .collect::<Result<_, _>>()?;
            let names = (0..n)
                .map(|_| r.str32().map(str::to_owned))
                .collect::<Result<_, _>>()?;
            let times = r.count(8)?;
            let frame_times = r.f64s(times)?;
            Ok(GenerationHeader {
                clip_ids,
                names,
                frame_times,
            })
        })()?;
        Ok((header, r.rest()))
    }
}

/// A header stored as JSON before the codec's layout.
fn legacy(bytes: &[u8]) -> Result<(GenerationHeader, &[u8]), StoreError> {
    #[derive(serde::Deserialize)]
    struct Json(Vec<ClipId>, Vec<String>, #[serde(default)] Vec<f64>);
    let corrupt = |m: &str| StoreError::Corrupt(format!("generation header: {m}"));
    let n = bytes.get(..8).ok_or_else(|| corrupt("truncated"))?;
    let n = usize::try_from(u64::from_le_bytes(n.try_into().expect("8 bytes")))
        .map_err(|_| corrupt("length"))?;
    let json = bytes
        .get(8..8usize.saturating_add(n))
        .ok_or_else(|| corrupt("truncated"))?;
    let Json(clip_ids, names, frame_times) = serde_json::from_slice(json)?;
    let header = GenerationHeader {
        clip_ids,
        names,
        frame_times,
    };
    Ok((header, &bytes[8 + n..]))
}

/// A full generation: its clips, then the index.
pub fn encode_generation(header: &GenerationHeader, index: &Index) -> Vec<u8> {
    let body = index.to_bytes();
    let mut w = Writer::with_capacity(body.len() + 32 * header.clip_ids.len() + 64);
    header.encode(&mut w);
    w.raw(&body);
    w.into_bytes()
}

/// Reads a full generation, its header checked against its index.
pub fn decode_generation(bytes: &[u8]) -> Result<(GenerationHeader, Index), StoreError> {
    let (header, rest) = GenerationHeader::decode(bytes)?;
    let index = Index::from_bytes(rest).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let n = header.clip_ids.len();
    if n != index.clips()
        || header.names.len() != n
        || !(header.frame_times.is_empty() || header.frame_times.len() == n)
    {
        return Err(StoreError::Corrupt(
            "generation header does not match its index".into(),
        ));
    }
    Ok((header, index))
}

/// One record of an incremental generation: the ids and names of the
/// clips the record adds, then its delta bytes (`Delta::to_bytes` for a
/// whole delta, `Delta::diff_bytes` for one step's changes; both keep the
/// added clips' frame times).
pub fn encode_delta_record(clip_ids: &[ClipId], names: &[String], body: &[u8]) -> Vec<u8> {
    let header = GenerationHeader {
        clip_ids: clip_ids.to_vec(),
        names: names.to_vec(),
        frame_times: Vec::new(),
    };
    let mut w = Writer::with_capacity(body.len() + 32 * clip_ids.len() + 64);
    header.encode(&mut w);
    w.raw(body);
    w.into_bytes()
}

/// Reads a delta of `base` from its records (oldest first), the clips'
/// ids and names checked against it.
pub fn decode_delta(
    base: &Index,
    records: &[Vec<u8>],
) -> Result<(Vec<ClipId>, Vec<String>, Delta), StoreError> {
    let (mut ids, mut names, mut bodies) = (Vec::new(), Vec::new(), Vec::new());
    for bytes in records {
        let (h, rest) = GenerationHeader::decode(bytes)?;
        ids.extend(h.clip_ids);
        names.extend(h.names);
        bodies.push(rest);
    }
    let delta = Delta::replay(base, bodies).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    if ids.len() != delta.added() || names.len() != ids.len() {
        return Err(StoreError::Corrupt(
            "delta header does not match its delta".into(),
        ));
    }
    Ok((ids, names, delta))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> GenerationHeader {
        GenerationHeader {
            clip_ids: vec![ClipId(7), ClipId(9)],
            names: vec!["walk.bvh".into(), "ジャンプ".into()],
            frame_times: vec![1.0 / 30.0, 0.25],
        }
    }

    #[test]
    fn a_header_reads_back_with_the_bytes_after_it_and_truncations_fail() {
        let mut w = Writer::default();
        header().encode(&mut w);
        w.raw(b"index");
        let bytes = w.into_bytes();
        let (h, rest) = GenerationHeader::decode(&bytes).unwrap();
        assert_eq!((h, rest), (header(), &b"index"[..]));
        let body_starts = bytes.len() - 5;
        for n in 4..body_starts {
            assert!(GenerationHeader::decode(&bytes[..n]).is_err(), "{n} bytes");
        }
    }

    #[test]
    fn a_delta_pointer_stored_before_records_were_chained_reads_as_one_record() {
        let sha = crate::domain::Digest::of(b"delta");
        let old = format!(
            r#"{{"generation":7,"revision":3,"bytes":5,"chunks":1,"sha256":"{sha}","built_at":"t","build_seconds":0.5}}"#
        );
        let p: super::super::DeltaPointer = serde_json::from_str(&old).unwrap();
        let records: Vec<_> = p.records().collect();
        assert_eq!(records.len(), 1);
        assert_eq!(
            (records[0].generation, records[0].bytes, records[0].sha256),
            (7, 5, sha)
        );
        // Written back, the record's fields stay inline as before.
        let again: serde_json::Value = serde_json::to_value(&p).unwrap();
        assert_eq!(again["generation"], 7);
        assert!(again.get("earlier").is_none());
    }

    #[test]
    fn a_header_stored_as_json_before_still_reads_with_or_without_frame_times() {
        let legacy_bytes = |json: &str| {
            let mut b = (json.len() as u64).to_le_bytes().to_vec();
            b.extend_from_slice(json.as_bytes());
            b.extend_from_slice(b"x");
            b
        };
        let json = r#"[[7,9],["walk.bvh","ジャンプ"],[0.03333333333333333,0.25]]"#;
        let bytes = legacy_bytes(json);
        let (h, rest) = GenerationHeader::decode(&bytes).unwrap();
        assert_eq!((h, rest), (header(), &b"x"[..]));
        // Stored before frame times were kept (and deltas): two fields.
        let (h, _) = GenerationHeader::decode(&legacy_bytes(r#"[[1,2],["a","b"]]"#)).unwrap();
        assert_eq!(h.clip_ids, vec![ClipId(1), ClipId(2)]);
        assert!(h.frame_times.is_empty());
        assert!(GenerationHeader::decode(&legacy_bytes("[[1]")).is_err());
        assert!(GenerationHeader::decode(b"MDB").is_err());
    }
}
