//! Versions of the key layout. `migrations/` at the project root holds one
//! file per version describing it; `MIGRATIONS` holds the code that brings a
//! data folder from the previous version to that one. A test checks that
//! both lists agree, so a layout change cannot ship without its description.

use super::keys::{KEY_SCHEMA_VERSION, TREE_META};

pub struct Migration {
    pub version: u32,
    /// The file name in `migrations/`, without extension.
    pub name: &'static str,
    apply: fn(&sled::Db) -> sled::Result<()>,
}

pub const MIGRATIONS: &[Migration] = &[
    Migration { version: 1, name: "0001_initial_layout", apply: initial_layout },
    Migration { version: 2, name: "0002_index_generations", apply: index_generations },
];

pub fn latest_version() -> u32 {
    MIGRATIONS.last().map_or(0, |m| m.version)
}

#[derive(Debug, thiserror::Error)]
pub enum MigrationError {
    #[error("the data folder has schema version {found}, newer than this build's {supported}: run a newer motiondb")]
    Newer { found: u32, supported: u32 },
    #[error("the schema_version key holds {0} bytes, not 4")]
    BadVersionKey(usize),
    #[error(transparent)]
    Sled(#[from] sled::Error),
}

/// Reads `schema_version` (absent on a fresh folder: 0) and applies every
/// later step in order, writing the new version after each one so that a
/// crash between steps resumes where it stopped.
pub fn migrate(db: &sled::Db) -> Result<u32, MigrationError> {
    let meta = db.open_tree(TREE_META)?;
    let mut current = match meta.get(KEY_SCHEMA_VERSION)? {
        None => 0,
        Some(v) => u32::from_be_bytes(v.as_ref().try_into().map_err(|_| MigrationError::BadVersionKey(v.len()))?),
    };
    let supported = latest_version();
    if current > supported {
        return Err(MigrationError::Newer { found: current, supported });
    }
    let pending: Vec<&Migration> = MIGRATIONS.iter().filter(|m| m.version > current).collect();
    for m in pending {
        tracing::info!(version = m.version, name = m.name, "applying store migration");
        (m.apply)(db)?;
        meta.insert(KEY_SCHEMA_VERSION, &m.version.to_be_bytes())?;
        db.flush()?;
        current = m.version;
    }
    Ok(current)
}

/// Version 1 needs no data moved: it only has to exist. Opening the trees
/// makes them visible to tools that list a data folder's trees.
fn initial_layout(db: &sled::Db) -> sled::Result<()> {
    for name in super::keys::TREES_V1 {
        db.open_tree(name)?;
    }
    Ok(())
}

/// Version 2 adds the tree of index chunks. Collection records gain an
/// optional `index` pointer, which version-1 records lack and decode as
/// "no index yet" (`#[serde(default)]`), so no record is rewritten.
fn index_generations(db: &sled::Db) -> sled::Result<()> {
    db.open_tree(super::keys::TREE_INDEX)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_migrations_folder_and_the_code_list_the_same_versions() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations");
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .expect("migrations/ folder")
            .map(|e| e.expect("entry").path())
            .filter(|p| p.is_file())
            .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
            .collect();
        files.sort();
        let code: Vec<String> = MIGRATIONS.iter().map(|m| m.name.to_owned()).collect();
        assert_eq!(files, code, "one file in migrations/ per step in MIGRATIONS, same names, same order");
        for (i, m) in MIGRATIONS.iter().enumerate() {
            assert_eq!(m.version as usize, i + 1, "versions are 1, 2, 3, ... in order");
            assert!(m.name.starts_with(&format!("{:04}_", m.version)), "{} is numbered by its version", m.name);
        }
    }

    #[test]
    fn a_fresh_folder_is_brought_to_the_latest_version_and_a_newer_one_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let db = sled::Config::new().path(tmp.path()).temporary(true).open().unwrap();
        assert_eq!(migrate(&db).unwrap(), latest_version());
        assert_eq!(migrate(&db).unwrap(), latest_version(), "running again is a no-op");
        db.open_tree(TREE_META).unwrap().insert(KEY_SCHEMA_VERSION, &(latest_version() + 1).to_be_bytes()).unwrap();
        assert!(matches!(migrate(&db), Err(MigrationError::Newer { .. })));
    }
}
