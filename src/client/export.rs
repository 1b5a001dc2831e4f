//! Export: every clip's original bytes into a folder, under file names made
//! safe and unique here because clip names are whatever the uploader sent.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use super::progress::Progress;
use super::remote::{Remote, RemoteClip};
use super::{ClientError, io_error};
use crate::domain::Digest;

/// What an export did, in listing order.
#[derive(Debug, Default)]
pub struct ExportSummary {
    pub written: Vec<PathBuf>,
    /// Already in the folder with the clip's exact bytes.
    pub unchanged: Vec<PathBuf>,
}

/// A file name for each clip: its name made safe for any file system
/// (no separators, control or reserved characters, no leading dot, a
/// `.bvh` extension), and unique without regard to case (the clip id is
/// added to the second and later of a name).
pub fn export_names(clips: &[RemoteClip]) -> Vec<String> {
    let mut taken: HashSet<String> = HashSet::new();
    clips
        .iter()
        .map(|c| {
            let safe = safe_file_name(&c.name);
            let stem = safe.get(..safe.len() - 4).unwrap_or("clip");
            let mut name = safe.clone();
            // Ids are unique, so the first suffix nearly always does; a clip
            // literally named like another's suffixed name takes a counter.
            let mut n = 1;
            while taken.contains(&name.to_lowercase()) {
                name = if n == 1 {
                    format!("{stem}-{}.bvh", c.id)
                } else {
                    format!("{stem}-{}-{n}.bvh", c.id)
                };
                n += 1;
            }
            taken.insert(name.to_lowercase());
            name
        })
        .collect()
}

fn safe_file_name(name: &str) -> String {
    let cleaned: String = name
        .chars()
        .map(|c| {
            if c.is_control() || matches!(c, '/' | '\\' | ':' | '*' | '?' | '"' | '<' | '>' | '|') {
                '_'
            } else {
                c
            }
        })
        .collect();
    let trimmed = cleaned.trim_matches(|c: char| c == '.' || c.is_whitespace());
    // Long names keep room for an id suffix within 255 bytes.
    let mut base: String = String::new();
    for c in trimmed.chars() {
        if base.len() + c.len_utf8() > 200 {
            break;
        }
        base.push(c);
    }
    if base.is_empty() {
        base.push_str("clip");
    }
    if base.to_ascii_lowercase().ends_with(".bvh") && base.len() > 4 {
        base
    } else {
        format!("{base}.bvh")
    }
}

/// Writes every clip's original bytes into `dir`, checked against its
/// SHA-256. A file already there with other bytes stops the export before
/// anything is written.
pub async fn export(
    remote: &Remote,
    dir: &Path,
    progress: &mut Progress,
) -> Result<ExportSummary, ClientError> {
    let clips = remote.list_clips().await?;
    if clips.is_empty() {
        // An unknown collection lists as empty; say which it is.
        remote.get_ok(&remote.url("")).await?;
    }
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    let names = export_names(&clips);
    let mut todo = Vec::new();
    let mut summary = ExportSummary::default();
    let mut conflicts = Vec::new();
    for (clip, name) in clips.iter().zip(&names) {
        let path = dir.join(name);
        match std::fs::read(&path) {
            Ok(old) if Digest::of(&old) == clip.sha256 => summary.unchanged.push(path),
            Ok(_) => conflicts.push(path),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => todo.push((clip, path)),
            Err(e) => return Err(ClientError::Io { path, source: e }),
        }
    }
    if !conflicts.is_empty() {
        return Err(ClientError::Conflicts(conflicts));
    }
    progress.start("export", todo.len());
    for (clip, path) in todo {
        let bytes = remote.download(clip).await?;
        // A partial file never carries the final name.
        let part = path.with_extension("bvh.part");
        std::fs::write(&part, &bytes).map_err(io_error(&part))?;
        std::fs::rename(&part, &path).map_err(io_error(&path))?;
        summary.written.push(path);
        progress.tick(&format!(
            "written {}, unchanged {}",
            summary.written.len(),
            summary.unchanged.len()
        ));
    }
    progress.finish();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clip(id: &str, name: &str) -> RemoteClip {
        RemoteClip {
            id: id.into(),
            name: name.into(),
            sha256: Digest::of(b""),
            bytes: 0,
        }
    }

    #[test]
    fn export_names_are_safe_and_unique_regardless_of_case() {
        let clips = [
            clip("0000000000000001", "walk.bvh"),
            clip("0000000000000002", "WALK.BVH"),
            clip("0000000000000003", "../etc/passwd"),
            clip("0000000000000004", "run"),
            clip("0000000000000005", "..."),
            clip("0000000000000006", "a\u{7}b:c.bvh"),
            clip("0000000000000007", ".bvh"),
        ];
        let names = export_names(&clips);
        assert_eq!(
            names,
            [
                "walk.bvh",
                "WALK-0000000000000002.bvh",
                "_etc_passwd.bvh",
                "run.bvh",
                "clip.bvh",
                "a_b_c.bvh",
                "bvh.bvh",
            ]
        );
    }

    #[test]
    fn long_names_are_cut_on_a_character_boundary() {
        let long = "é".repeat(300);
        let name = &export_names(&[clip("0000000000000001", &long)])[0];
        assert!(name.len() <= 255 && name.ends_with(".bvh"), "{name}");
        assert!(name.starts_with('é'));
    }
}
