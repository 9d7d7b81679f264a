//! The rig protocol's shared key (`--rig-key-file PATH`): read once, off the control thread.
//!
//! The file holds the key as hexadecimal digits (32 to 128 of them: 128 to 512 bits; white
//! space around them is ignored), for example from `openssl rand -hex 32 > rig.key`. Like an
//! SSH private key, it must be readable by its owner only: a file that its group or others may
//! read is refused, since anyone who can read it can drive the rig.

use super::protocol::Auth;
use std::path::Path;

/// Why a key file was refused: one sentence naming the file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// It cannot be read.
    #[error("cannot read the rig key file {path}: {why}")]
    Unreadable {
        /// The file.
        path: String,
        /// The OS's reason.
        why: String,
    },
    /// Its group or others have any permission on it.
    #[error(
        "the rig key file {path} is open to its group or others (mode {mode:03o}); make it \
         readable by its owner only (chmod 600)"
    )]
    Permissions {
        /// The file.
        path: String,
        /// Its permission bits.
        mode: u32,
    },
    /// It is not 32 to 128 hexadecimal digits.
    #[error(
        "the rig key file {path} must hold 32 to 128 hexadecimal digits (e.g. from `openssl rand \
         -hex 32`), not {what}"
    )]
    Format {
        /// The file.
        path: String,
        /// What it holds instead.
        what: String,
    },
}

/// The shared key of the rig protocol.
#[derive(Clone)]
pub struct RigKey {
    bytes: Vec<u8>,
}

impl std::fmt::Debug for RigKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RigKey(..)")
    }
}

impl RigKey {
    /// Reads and checks a key file.
    pub fn from_file(path: &Path) -> Result<RigKey, KeyError> {
        let name = path.display().to_string();
        let meta = std::fs::metadata(path).map_err(|e| KeyError::Unreadable {
            path: name.clone(),
            why: e.to_string(),
        })?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = meta.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                return Err(KeyError::Permissions { path: name, mode });
            }
        }
        if meta.len() > 4096 {
            return Err(KeyError::Format {
                path: name,
                what: format!("a file of {} bytes", meta.len()),
            });
        }
        let text = std::fs::read(path).map_err(|e| KeyError::Unreadable {
            path: name.clone(),
            why: e.to_string(),
        })?;
        Self::from_hex(&text, &name)
    }

    /// A key from its hexadecimal text (white space around it ignored); `path` names it in the
    /// error.
    pub fn from_hex(text: &[u8], path: &str) -> Result<RigKey, KeyError> {
        let t = text.trim_ascii();
        let refuse = |what: String| KeyError::Format {
            path: path.to_string(),
            what,
        };
        if let Some(bad) = t.iter().position(|c| !c.is_ascii_hexdigit()) {
            return Err(refuse(format!(
                "a character that is not a hexadecimal digit at byte {bad}"
            )));
        }
        if !(32..=128).contains(&t.len()) || !t.len().is_multiple_of(2) {
            return Err(refuse(format!("{} digits", t.len())));
        }
        let nib = |c: u8| (c as char).to_digit(16).unwrap_or(0) as u8;
        let bytes = t.chunks(2).map(|p| nib(p[0]) << 4 | nib(p[1])).collect();
        Ok(RigKey { bytes })
    }

    /// The key's HMAC.
    pub fn auth(&self) -> Auth {
        Auth::new(&self.bytes)
    }
}

/// 32 bytes from the OS's random source: the seed of a link's nonces.
pub fn random_seed() -> [u8; 32] {
    use rand::RngCore;
    let mut s = [0u8; 32];
    rand::rng().fill_bytes(&mut s);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_files_are_checked_for_their_mode_and_their_digits() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("labconsole-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("rig.key");
        let write = |text: &str, mode: u32| {
            std::fs::write(&p, text).unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        };
        write(&"ab".repeat(16), 0o600);
        assert!(RigKey::from_file(&p).is_ok());
        write(&format!("  {}\n", "0F".repeat(32)), 0o400);
        assert!(RigKey::from_file(&p).is_ok());
        write(&"ab".repeat(16), 0o644);
        let e = RigKey::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("mode 644") && e.contains("chmod 600"), "{e}");
        for bad in [
            "",
            "abcd",
            &"ab".repeat(65),
            &format!("{}g", "a".repeat(31)),
            "ab cd",
        ] {
            write(bad, 0o600);
            let e = RigKey::from_file(&p).unwrap_err();
            assert!(matches!(e, KeyError::Format { .. }), "{bad:?}: {e}");
        }
        let e = RigKey::from_file(&dir.join("none"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("cannot read the rig key file"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
