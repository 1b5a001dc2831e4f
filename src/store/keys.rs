//! The key layout (version 3; `migrations/` describes each version). Ids
//! are `u64` and every id in a key is written as 8 big-endian bytes, so a
//! prefix scan returns clips in id order, which is upload order.

pub const TREE_META: &str = "meta";
pub const TREE_COLLECTIONS: &str = "collections";
pub const TREE_CLIPS: &str = "clips";
pub const TREE_CLIP_BVH: &str = "clip_bvh";
pub const TREE_CLIP_POSE: &str = "clip_pose";
pub const TREE_CLIP_SHA: &str = "clip_sha";

pub const TREES_V1: [&str; 6] = [
    TREE_META,
    TREE_COLLECTIONS,
    TREE_CLIPS,
    TREE_CLIP_BVH,
    TREE_CLIP_POSE,
    TREE_CLIP_SHA,
];

/// Version 2: index generations, stored in chunks.
pub const TREE_INDEX: &str = "index_chunks";

pub const KEY_SCHEMA_VERSION: &[u8] = b"schema_version";
pub const KEY_NEXT_COLLECTION_ID: &[u8] = b"next_collection_id";
pub const KEY_NEXT_CLIP_ID: &[u8] = b"next_clip_id";
/// When the folder was last opened (RFC 3339), written by `Store::open`.
pub const KEY_LAST_OPEN: &[u8] = b"last_open";

/// `collection id (8) ++ clip id (8)`: the key of a clip in `clips`, and
/// the prefix of its chunks in `clip_bvh` and `clip_pose`.
pub fn clip_key(collection: u64, clip: u64) -> [u8; 16] {
    let mut k = [0u8; 16];
    k[..8].copy_from_slice(&collection.to_be_bytes());
    k[8..].copy_from_slice(&clip.to_be_bytes());
    k
}

/// `clip key (16) ++ chunk number (4)`: one chunk of a clip's original
/// bytes (`clip_bvh`) or pose data (`clip_pose`), schema version 3. A value
/// is cut into chunks numbered 0, 1, 2, ... (every one full but the last;
/// an empty value is one empty chunk), so a prefix scan of the clip key
/// returns them in order, and nothing sled logs for them is large enough to
/// go to a blob file (see `CHUNK` in `store/mod.rs`).
pub fn clip_chunk_key(clip: &[u8; 16], chunk: u32) -> [u8; 20] {
    let mut k = [0u8; 20];
    k[..16].copy_from_slice(clip);
    k[16..].copy_from_slice(&chunk.to_be_bytes());
    k
}

/// The chunk number inside a `clip_chunk_key`; `None` for a key of another
/// length (a version-2 single value has a 16-byte key).
pub fn chunk_of_clip_chunk_key(key: &[u8]) -> Option<u32> {
    (key.len() == 20).then(|| u32::from_be_bytes([key[16], key[17], key[18], key[19]]))
}

/// `collection id (8) ++ sha256 (32)` -> clip id: finds a re-upload.
pub fn sha_key(collection: u64, sha: &[u8; 32]) -> [u8; 40] {
    let mut k = [0u8; 40];
    k[..8].copy_from_slice(&collection.to_be_bytes());
    k[8..].copy_from_slice(sha);
    k
}

/// `collection id (8) ++ generation (8) ++ chunk number (4)`: one chunk of
/// a built index. Chunks keep single values small however large the index.
pub fn index_chunk_key(collection: u64, generation: u64, chunk: u32) -> [u8; 20] {
    // The same shape as a clip chunk's key, with the generation in the
    // clip id's place.
    clip_chunk_key(&clip_key(collection, generation), chunk)
}

/// The generation number inside an `index_chunk_key`.
pub fn generation_of_chunk_key(key: &[u8]) -> Option<u64> {
    decode_u64(key.get(8..16)?)
}

/// The clip id inside a `clip_key`.
pub fn clip_of_key(key: &[u8]) -> Option<u64> {
    decode_u64(key.get(8..16)?)
}

/// `collection (8) ++ generation (8)`: the prefix of one generation's
/// chunk keys.
pub fn generation_prefix(collection: u64, generation: u64) -> [u8; 16] {
    clip_key(collection, generation)
}

pub fn collection_prefix(collection: u64) -> [u8; 8] {
    collection.to_be_bytes()
}

pub fn decode_u64(bytes: &[u8]) -> Option<u64> {
    Some(u64::from_be_bytes(bytes.try_into().ok()?))
}
