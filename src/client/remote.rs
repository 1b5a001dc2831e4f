//! The only part of the client that speaks HTTP: `Remote` and the API's
//! bodies, so import and export deal in clips and refusals, not requests.

use serde::Deserialize;

use super::{ClientError, RemoteArgs};
use crate::domain::{CollectionName, Digest};

/// A clip as the listing shows it (the fields the client needs).
#[derive(Debug, Clone, Deserialize)]
pub struct RemoteClip {
    pub id: String,
    pub name: String,
    pub sha256: Digest,
    pub bytes: u64,
}

#[derive(Deserialize)]
struct Page {
    clips: Vec<RemoteClip>,
    total: u64,
}

/// The API's error body, as far as the client reports it.
#[derive(Debug, Default, Deserialize)]
struct ErrorBody {
    #[serde(default)]
    code: String,
    #[serde(default)]
    message: String,
    line: Option<u64>,
    column: Option<u64>,
}

#[derive(Deserialize)]
struct ErrorEnvelope {
    error: ErrorBody,
}

/// The server and collection a run talks to.
pub struct Remote {
    http: reqwest::Client,
    base: String,
    collection: String,
    api_key: Option<String>,
}

const PAGE: usize = 1000;

impl Remote {
    pub fn new(args: &RemoteArgs) -> Result<Remote, ClientError> {
        CollectionName::parse(&args.collection).map_err(|e| ClientError::Usage(e.to_string()))?;
        let base = args.server.trim_end_matches('/').to_owned();
        if !(base.starts_with("http://") || base.starts_with("https://")) {
            return Err(ClientError::Usage(format!(
                "--server {base:?} is not an http:// or https:// URL"
            )));
        }
        let http = reqwest::Client::builder()
            .user_agent(concat!("motiondb/", env!("CARGO_PKG_VERSION")))
            .build()
            .map_err(|source| ClientError::Transport {
                url: base.clone(),
                source,
            })?;
        Ok(Remote {
            http,
            base,
            collection: args.collection.clone(),
            api_key: args.api_key.clone().filter(|k| !k.is_empty()),
        })
    }

    pub(super) fn url(&self, rest: &str) -> String {
        format!("{}/collections/{}{rest}", self.base, self.collection)
    }

    fn request(&self, method: reqwest::Method, url: &str) -> reqwest::RequestBuilder {
        let r = self.http.request(method, url);
        match &self.api_key {
            Some(k) => r.bearer_auth(k),
            None => r,
        }
    }

    async fn send(
        &self,
        req: reqwest::RequestBuilder,
        url: &str,
    ) -> Result<reqwest::Response, ClientError> {
        req.send().await.map_err(|source| ClientError::Transport {
            url: url.to_owned(),
            source,
        })
    }

    /// A GET answered 200; any other answer is `ClientError::Server`.
    pub(super) async fn get_ok(&self, url: &str) -> Result<reqwest::Response, ClientError> {
        let resp = self
            .send(self.request(reqwest::Method::GET, url), url)
            .await?;
        if resp.status().as_u16() == 200 {
            Ok(resp)
        } else {
            Err(server_error(format!("GET {url}"), resp).await)
        }
    }

    /// Every clip of the collection in upload order; none when it does not
    /// exist yet.
    pub async fn list_clips(&self) -> Result<Vec<RemoteClip>, ClientError> {
        let mut out = Vec::new();
        loop {
            let url = self.url(&format!("/clips?limit={PAGE}&offset={}", out.len()));
            let resp = match self.get_ok(&url).await {
                Err(ClientError::Server { code, .. })
                    if code == "collection_not_found" && out.is_empty() =>
                {
                    return Ok(out);
                }
                other => other?,
            };
            let page: Page = resp.json().await.map_err(|source| ClientError::Transport {
                url: url.clone(),
                source,
            })?;
            let n = page.clips.len();
            out.extend(page.clips);
            if n == 0 || out.len() as u64 >= page.total {
                return Ok(out);
            }
        }
    }

    /// Uploads one file as a raw body named `name`.
    pub(super) async fn upload(&self, name: &str, bytes: Vec<u8>) -> Result<Uploaded, ClientError> {
        let url = self.url("/clips");
        let req = self
            .request(reqwest::Method::POST, &url)
            .query(&[("name", name)])
            .header(reqwest::header::CONTENT_TYPE, "application/octet-stream")
            .body(bytes);
        let resp = self.send(req, &url).await?;
        let status = resp.status().as_u16();
        match status {
            201 => Ok(Uploaded::Created),
            200 => Ok(Uploaded::Existing),
            // A refusal about this file; anything else (no access, a server
            // failure) stops the run, which a rerun resumes.
            400 | 413 | 415 | 422 => {
                let e = error_body(resp).await;
                Ok(Uploaded::Rejected(Reason {
                    status,
                    code: e.code,
                    message: e.message,
                    line: e.line,
                    column: e.column,
                }))
            }
            _ => Err(server_error(format!("POST {url}"), resp).await),
        }
    }

    pub(super) async fn download(&self, clip: &RemoteClip) -> Result<Vec<u8>, ClientError> {
        let url = self.url(&format!("/clips/{}/bvh", clip.id));
        let resp = self.get_ok(&url).await?;
        let bytes = resp
            .bytes()
            .await
            .map_err(|source| ClientError::Transport {
                url: url.clone(),
                source,
            })?;
        if bytes.len() as u64 != clip.bytes || Digest::of(&bytes) != clip.sha256 {
            return Err(ClientError::Checksum {
                id: clip.id.clone(),
                name: clip.name.clone(),
            });
        }
        Ok(bytes.to_vec())
    }
}

/// An answer the client has no use for, as an error that names the request.
async fn server_error(what: String, resp: reqwest::Response) -> ClientError {
    let status = resp.status().as_u16();
    let body = error_body(resp).await;
    ClientError::Server {
        what,
        status,
        code: body.code,
        message: body.message,
    }
}

async fn error_body(resp: reqwest::Response) -> ErrorBody {
    let status = resp.status();
    let text = resp.text().await.unwrap_or_default();
    match serde_json::from_str::<ErrorEnvelope>(&text) {
        Ok(e) => e.error,
        Err(_) => ErrorBody {
            message: format!("{status} {}", text.trim()),
            ..ErrorBody::default()
        },
    }
}

pub(super) enum Uploaded {
    Created,
    Existing,
    Rejected(Reason),
}

/// Why the server refused a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Reason {
    pub status: u16,
    pub code: String,
    pub message: String,
    pub line: Option<u64>,
    pub column: Option<u64>,
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}: {}", self.status, self.code, self.message)?;
        // The parser's messages name the place already; others may not.
        match (self.line, self.column) {
            (Some(l), _) if self.message.contains(&format!("line {l}")) => Ok(()),
            (Some(l), Some(c)) => write!(f, " (line {l}, column {c})"),
            (Some(l), None) => write!(f, " (line {l})"),
            _ => Ok(()),
        }
    }
}
