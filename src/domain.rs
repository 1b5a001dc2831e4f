//! The service's identifiers: a collection's name, a clip's id and a clip's
//! content digest. Each is parsed once where it enters (a URL, a stored
//! record, an upload's bytes) into a type that carries its invariant, and
//! the store and the handlers take these types, never a bare `&str`, `u64`
//! or hex `String`.

use std::fmt;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// An identifier that does not parse, with what it should have been.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    #[error(
        "collection name {0:?} is not 1-64 ASCII letters, digits, '-', '_' or '.' starting with a letter or digit"
    )]
    CollectionName(String),
    #[error("clip id {0:?} is not 16 lowercase hex digits")]
    ClipId(String),
    #[error("digest {0:?} is not 64 lowercase hex digits")]
    Digest(String),
}

/// A collection name: 1 to 64 ASCII letters, digits, `-`, `_` or `.`,
/// starting with a letter or digit (so never `.`, `..` or a hidden name,
/// and always safe in a URL path segment and a file name).
#[derive(Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CollectionName(String);

impl CollectionName {
    pub const MAX_LEN: usize = 64;

    pub fn parse(s: &str) -> Result<CollectionName, IdError> {
        let ok_len = !s.is_empty() && s.len() <= Self::MAX_LEN;
        let ok_first = s.bytes().next().is_some_and(|b| b.is_ascii_alphanumeric());
        let ok_chars = s
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'));
        if ok_len && ok_first && ok_chars {
            Ok(CollectionName(s.to_owned()))
        } else {
            Err(IdError::CollectionName(s.to_owned()))
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The store's key for the collection's record.
    pub fn as_bytes(&self) -> &[u8] {
        self.0.as_bytes()
    }
}

impl fmt::Display for CollectionName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// As the name in quotes: logs print `collection: "demo"`.
impl fmt::Debug for CollectionName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.0)
    }
}

/// So maps keyed by name answer a `&str` lookup.
impl std::borrow::Borrow<str> for CollectionName {
    fn borrow(&self) -> &str {
        &self.0
    }
}

impl Serialize for CollectionName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.0)
    }
}

impl<'de> Deserialize<'de> for CollectionName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        CollectionName::parse(&s).map_err(serde::de::Error::custom)
    }
}

/// A clip id: the store's dense `u64` counter (stored as a JSON number),
/// shown to clients as 16 lowercase hex digits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ClipId(pub u64);

impl ClipId {
    pub fn parse(s: &str) -> Result<ClipId, IdError> {
        let ok = s.len() == 16
            && s.bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
        ok.then(|| u64::from_str_radix(s, 16).ok())
            .flatten()
            .map(ClipId)
            .ok_or_else(|| IdError::ClipId(s.to_owned()))
    }
}

impl fmt::Display for ClipId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

/// The SHA-256 of a clip's original bytes: finds a re-upload and checks a
/// download. Stored and shown as 64 lowercase hex digits.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Digest([u8; 32]);

impl Digest {
    pub fn of(bytes: &[u8]) -> Digest {
        use sha2::Digest as _;
        Digest(sha2::Sha256::digest(bytes).into())
    }

    pub fn from_hex(s: &str) -> Result<Digest, IdError> {
        let mut d = [0u8; 32];
        // `hex` also takes upper case; the stored and shown form is lower.
        match (
            s.bytes().any(|b| b.is_ascii_uppercase()),
            hex::decode_to_slice(s, &mut d),
        ) {
            (false, Ok(())) => Ok(Digest(d)),
            _ => Err(IdError::Digest(s.to_owned())),
        }
    }

    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }
}

impl fmt::Display for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&hex::encode(self.0))
    }
}

impl fmt::Debug for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Digest({self})")
    }
}

impl Serialize for Digest {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&hex::encode(self.0))
    }
}

impl<'de> Deserialize<'de> for Digest {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Digest::from_hex(&s).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collection_names_are_checked_once_and_read_back_checked() {
        for ok in ["a", "demo", "Bandai-2_v1.0", &"x".repeat(64)] {
            let n = CollectionName::parse(ok).unwrap();
            assert_eq!(n.as_str(), ok);
            let json = serde_json::to_string(&n).unwrap();
            assert_eq!(serde_json::from_str::<CollectionName>(&json).unwrap(), n);
        }
        for bad in [
            "",
            ".",
            "..",
            ".hidden",
            "-x",
            "a b",
            "a/b",
            "é",
            &"x".repeat(65),
        ] {
            assert!(CollectionName::parse(bad).is_err(), "{bad:?}");
        }
        assert!(serde_json::from_str::<CollectionName>(r#""../etc""#).is_err());
    }

    #[test]
    fn clip_ids_are_16_lowercase_hex_digits_and_stored_as_numbers() {
        let id = ClipId::parse("00000000000000ff").unwrap();
        assert_eq!(id, ClipId(255));
        assert_eq!(id.to_string(), "00000000000000ff");
        assert_eq!(serde_json::to_string(&id).unwrap(), "255");
        for bad in [
            "ff",
            "00000000000000FF",
            "0x000000000000ff",
            "00000000000000fg",
        ] {
            assert!(ClipId::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_digest_is_the_sha256_shown_in_lowercase_hex() {
        let d = Digest::of(b"abc");
        let hex = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
        assert_eq!(d.to_string(), hex);
        assert_eq!(Digest::from_hex(hex).unwrap(), d);
        assert_eq!(serde_json::to_string(&d).unwrap(), format!("\"{hex}\""));
        assert!(Digest::from_hex(&hex.to_uppercase()).is_err());
        assert!(Digest::from_hex(&hex[1..]).is_err());
    }
}
