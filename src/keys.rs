//! API keys as the configuration checks them and the `service::auth`
//! middleware compares them: held only as SHA-256 digests, compared in
//! constant time (`subtle`), so neither the compare nor the presented
//! token's length leaks through timing. Shared by `config` (which parses
//! them) and `service::auth` (which checks requests against them).

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

/// A key, held as its SHA-256 digest. `Debug` never shows it.
#[derive(Clone)]
pub struct ApiKey([u8; 32]);

impl std::fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ApiKey(..)")
    }
}

/// Digests compare in constant time too.
impl PartialEq for ApiKey {
    fn eq(&self, other: &ApiKey) -> bool {
        self.0.ct_eq(&other.0).into()
    }
}

impl Eq for ApiKey {}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("is shorter than {} characters", ApiKey::MIN_LEN)]
    TooShort,
    #[error("is longer than {} characters", ApiKey::MAX_LEN)]
    TooLong,
    #[error("holds a character that is not visible ASCII (a Bearer token cannot carry it)")]
    BadChar,
}

impl ApiKey {
    /// Shorter keys can be guessed; `openssl rand -hex 32` gives 64.
    pub const MIN_LEN: usize = 16;
    pub const MAX_LEN: usize = 4096;

    pub fn parse(secret: &str) -> Result<ApiKey, KeyError> {
        if secret.len() < Self::MIN_LEN {
            return Err(KeyError::TooShort);
        }
        if secret.len() > Self::MAX_LEN {
            return Err(KeyError::TooLong);
        }
        if !secret.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(KeyError::BadChar);
        }
        Ok(ApiKey(Sha256::digest(secret.as_bytes()).into()))
    }

    /// Hashing first makes the compare independent of the presented
    /// token's length; the digests are then compared without early exit.
    pub fn matches(&self, token: &[u8]) -> bool {
        let digest: [u8; 32] = Sha256::digest(token).into();
        self.0.ct_eq(&digest).into()
    }
}

/// The keys a server was started with. Without a write key there is no
/// read key either (`Config` refuses that combination).
#[derive(Debug, Clone, Default)]
pub struct Keys {
    pub write: Option<ApiKey>,
    pub read: Option<ApiKey>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_compare_by_content_and_never_show_in_debug() {
        let k = ApiKey::parse("0123456789abcdef").unwrap();
        assert!(k.matches(b"0123456789abcdef"));
        assert!(!k.matches(b"0123456789abcdeF"));
        assert!(!k.matches(b""));
        assert_eq!(k, ApiKey::parse("0123456789abcdef").unwrap());
        assert_ne!(k, ApiKey::parse("0123456789abcdeF").unwrap());
        assert_eq!(format!("{k:?}"), "ApiKey(..)");
        assert_eq!(ApiKey::parse("short"), Err(KeyError::TooShort));
        assert_eq!(
            ApiKey::parse("0123456789abcdef ghij"),
            Err(KeyError::BadChar)
        );
    }
}
