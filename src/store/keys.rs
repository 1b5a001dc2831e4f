//! The key layout (version 1; `migrations/0001_initial_layout.md` is its
//! description). Ids are `u64` and every id in a key is written as 8
//! big-endian bytes, so a prefix scan returns clips in id order, which is
//! upload order.

pub const TREE_META: &str = "meta";
pub const TREE_COLLECTIONS: &str = "collections";
pub const TREE_CLIPS: &str = "clips";
pub const TREE_CLIP_BVH: &str = "clip_bvh";
pub const TREE_CLIP_POSE: &str = "clip_pose";
pub const TREE_CLIP_SHA: &str = "clip_sha";

pub const TREES_V1: [&str; 6] = [TREE_META, TREE_COLLECTIONS, TREE_CLIPS, TREE_CLIP_BVH, TREE_CLIP_POSE, TREE_CLIP_SHA];

pub const KEY_SCHEMA_VERSION: &[u8] = b"schema_version";
pub const KEY_NEXT_COLLECTION_ID: &[u8] = b"next_collection_id";
pub const KEY_NEXT_CLIP_ID: &[u8] = b"next_clip_id";

/// `collection id (8) ++ clip id (8)`: the key of a clip in `clips`,
/// `clip_bvh` and `clip_pose`.
pub fn clip_key(collection: u64, clip: u64) -> [u8; 16] {
    let mut k = [0u8; 16];
    k[..8].copy_from_slice(&collection.to_be_bytes());
    k[8..].copy_from_slice(&clip.to_be_bytes());
    k
}

/// `collection id (8) ++ sha256 (32)` -> clip id: finds a re-upload.
pub fn sha_key(collection: u64, sha: &[u8; 32]) -> [u8; 40] {
    let mut k = [0u8; 40];
    k[..8].copy_from_slice(&collection.to_be_bytes());
    k[8..].copy_from_slice(sha);
    k
}

pub fn collection_prefix(collection: u64) -> [u8; 8] {
    collection.to_be_bytes()
}

pub fn decode_u64(bytes: &[u8]) -> Option<u64> {
    Some(u64::from_be_bytes(bytes.try_into().ok()?))
}
