//! Reading the link key from its file (std only), shared by the host and the appliance process.
//!
//! The file holds 64 hexadecimal digits. On Unix it must not be readable or writable by group or
//! others (mode 0600 or stricter), as for an SSH private key; otherwise it is refused. Errors name the
//! file and the fix, never the key.

use std::fmt;
use std::path::{Path, PathBuf};

use super::auth::{KeyError, LinkKey};

/// Why a key file was refused.
#[derive(Debug)]
pub enum KeyFileError {
    /// The file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Group or others may access the file.
    Permissions {
        /// The file.
        path: PathBuf,
        /// Its Unix mode bits.
        mode: u32,
    },
    /// The content is not a key.
    Content {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        error: KeyError,
    },
}

impl fmt::Display for KeyFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KeyFileError::Io { path, source } => {
                write!(f, "cannot read link key file {}: {source}", path.display())
            }
            KeyFileError::Permissions { path, mode } => write!(
                f,
                "link key file {} has mode {mode:03o}: group or others can access it; run `chmod 600 {}`",
                path.display(),
                path.display()
            ),
            KeyFileError::Content { path, error } => {
                write!(f, "link key file {}: {error}", path.display())
            }
        }
    }
}

impl std::error::Error for KeyFileError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            KeyFileError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// Loads a key file, refusing one that group or others can access.
pub fn load_key_file(path: &Path) -> Result<LinkKey, KeyFileError> {
    let io = |source| KeyFileError::Io {
        path: path.to_owned(),
        source,
    };
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path).map_err(io)?.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyFileError::Permissions {
                path: path.to_owned(),
                mode,
            });
        }
    }
    let text = std::fs::read_to_string(path).map_err(io)?;
    LinkKey::from_hex(&text).map_err(|error| KeyFileError::Content {
        path: path.to_owned(),
        error,
    })
}
