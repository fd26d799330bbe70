//! The MAVLink signing key: a passphrase in a file only its owner reads, and its 32-byte key
//! (SHA-256 of the passphrase, as QGroundControl and MAVProxy derive it). Here, not in the
//! gateway, because `fleet certs` writes one with the certificates and needs no MAVLink.

use std::path::Path;

/// The key of a passphrase: SHA-256 of its text (surrounding whitespace removed), as
/// QGroundControl and MAVProxy derive it.
pub fn key_of(passphrase: &str) -> [u8; 32] {
    use sha2::Digest as _;
    sha2::Sha256::digest(passphrase.trim().as_bytes()).into()
}

/// Why a key file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("{0}: {1}")]
    Io(std::path::PathBuf, std::io::Error),
    #[error(
        "{0}: empty: it holds the signing passphrase (make one with `fleet mavlink --keygen FILE`)"
    )]
    Empty(std::path::PathBuf),
    #[error(
        "{0} exists: pass --force to replace it (ground stations then need the new passphrase)"
    )]
    Exists(std::path::PathBuf),
    #[error("no randomness for a new passphrase: {0}")]
    Random(String),
}

/// The key of the passphrase in `path`.
pub fn read_key(path: &Path) -> Result<[u8; 32], KeyError> {
    let text = std::fs::read_to_string(path).map_err(|e| KeyError::Io(path.to_owned(), e))?;
    if text.trim().is_empty() {
        return Err(KeyError::Empty(path.to_owned()));
    }
    Ok(key_of(&text))
}

/// Writes a new random passphrase (128 bits, hex) to `path`, readable by its owner only;
/// returns it.
pub fn write_new_key(path: &Path, force: bool) -> Result<String, KeyError> {
    use std::io::Write as _;
    use std::os::unix::fs::{OpenOptionsExt as _, PermissionsExt as _};
    if path.exists() && !force {
        return Err(KeyError::Exists(path.to_owned()));
    }
    let mut bytes = [0u8; 16];
    getrandom::fill(&mut bytes).map_err(|e| KeyError::Random(e.to_string()))?;
    let passphrase: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| KeyError::Io(dir.to_owned(), e))?;
    }
    let io = |e| KeyError::Io(path.to_owned(), e);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
        .map_err(io)?;
    f.set_permissions(std::fs::Permissions::from_mode(0o600))
        .map_err(io)?;
    f.write_all(format!("{passphrase}\n").as_bytes())
        .map_err(io)?;
    Ok(passphrase)
}
