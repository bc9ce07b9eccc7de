//! Creating the pre-shared kerf-link key: 256 random bits from the operating system, written as 64
//! hexadecimal digits to a new file readable by its owner only (reading it back is
//! [`kerf_protocol::link::key_file::load_key_file`], shared with the appliance).

use std::io::Write;
use std::path::Path;

/// Why a key file could not be created.
#[derive(Debug)]
pub enum KeygenError {
    /// The operating system's random source failed.
    Random(getrandom::Error),
    /// The file could not be created (it may already exist: keys are never overwritten).
    Io(std::io::Error),
}

impl std::fmt::Display for KeygenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            KeygenError::Random(e) => write!(f, "no randomness from the operating system: {e}"),
            KeygenError::Io(e) if e.kind() == std::io::ErrorKind::AlreadyExists => write!(
                f,
                "the key file already exists; keys are never overwritten (remove it first to rotate the key)"
            ),
            KeygenError::Io(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for KeygenError {}

/// Creates a new key file at `path` with mode 0600; refuses to overwrite an existing file.
pub fn generate_key_file(path: &Path) -> Result<(), KeygenError> {
    let mut key = [0u8; kerf_protocol::link::auth::KEY_LEN];
    getrandom::fill(&mut key).map_err(KeygenError::Random)?;
    let text: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options.open(path).map_err(KeygenError::Io)?;
    writeln!(file, "{text}").map_err(KeygenError::Io)?;
    file.sync_all().map_err(KeygenError::Io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use kerf_protocol::link::key_file::{KeyFileError, load_key_file};

    #[test]
    fn generated_key_loads_and_is_owner_only() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("link.key");
        generate_key_file(&path).unwrap();
        assert!(load_key_file(&path).is_ok());
        let again = generate_key_file(&path).unwrap_err();
        assert!(again.to_string().contains("never overwritten"), "{again}");
    }

    #[test]
    fn two_generated_keys_differ() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        generate_key_file(&a).unwrap();
        generate_key_file(&b).unwrap();
        assert_ne!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    }

    #[cfg(unix)]
    #[test]
    fn world_readable_key_file_is_refused_without_showing_the_key() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("link.key");
        generate_key_file(&path).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let err = load_key_file(&path).unwrap_err();
        assert!(matches!(err, KeyFileError::Permissions { mode: 0o644, .. }));
        let text = std::fs::read_to_string(&path).unwrap();
        let shown = err.to_string();
        assert!(
            shown.contains("chmod 600") && !shown.contains(text.trim()),
            "{shown}"
        );
    }

    #[test]
    fn malformed_key_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("link.key");
        generate_key_file(&path).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::write(&path, "not a key\n").unwrap();
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        assert!(matches!(
            load_key_file(&path),
            Err(KeyFileError::Content { .. })
        ));
        assert!(matches!(
            load_key_file(&dir.path().join("missing")),
            Err(KeyFileError::Io { .. })
        ));
    }
}
