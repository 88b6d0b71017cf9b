//! The control token: 32 hex digits from the kernel's random source, in `[bridge]
//! token_file` (mode 0640), compared in constant time.

use anyhow::Context as _;
use std::io::{Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use subtle::ConstantTimeEq;

/// Create the token file when it is missing (`group` may read it); `true` when created.
pub fn ensure(path: &Path, group: Option<&str>) -> anyhow::Result<bool> {
    if path.exists() {
        return Ok(false);
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    }
    let mut raw = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut raw))
        .context("read /dev/urandom")?;
    let hex: String = raw.iter().map(|b| format!("{b:02x}")).collect();
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o640)
        .open(path)
        .with_context(|| format!("create the token file {}", path.display()))?;
    f.write_all(format!("{hex}\n").as_bytes())
        .and_then(|()| f.sync_all())
        .with_context(|| format!("write {}", path.display()))?;
    if let Some(g) = group {
        let gid = group_id(g)?;
        std::os::unix::fs::chown(path, None, Some(gid))
            .with_context(|| format!("chgrp {g} {}", path.display()))?;
    }
    tracing::info!("created the control token in {}", path.display());
    Ok(true)
}

/// Read the token.
pub fn load(path: &Path) -> anyhow::Result<String> {
    let t = std::fs::read_to_string(path)
        .with_context(|| format!("read the token file {}", path.display()))?;
    let t = t.trim().to_string();
    if t.len() < 16 {
        anyhow::bail!(
            "{}: the token must have at least 16 characters (delete the file to get a new one)",
            path.display()
        );
    }
    Ok(t)
}

/// Whether `given` is the token, in time independent of where they differ.
pub fn matches(token: &str, given: &str) -> bool {
    token.as_bytes().ct_eq(given.as_bytes()).into()
}

fn group_id(g: &str) -> anyhow::Result<u32> {
    if let Ok(id) = g.parse() {
        return Ok(id);
    }
    // /etc/group: name:password:gid:members
    let groups = std::fs::read_to_string("/etc/group").context("read /etc/group")?;
    groups
        .lines()
        .filter_map(|l| {
            let mut f = l.split(':');
            let name = f.next()?;
            let gid = f.nth(1)?.parse().ok()?;
            (name == g).then_some(gid)
        })
        .next()
        .with_context(|| format!("no group named {g:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn created_once_read_back_and_compared() {
        let dir = tempfile_dir();
        let p = dir.join("sub/bridge.token");
        assert!(ensure(&p, None).unwrap());
        assert!(!ensure(&p, None).unwrap());
        let t = load(&p).unwrap();
        assert_eq!(t.len(), 32);
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o007, 0, "not world-readable: {mode:o}");
        assert!(matches(&t, &t));
        assert!(!matches(&t, &t[..31]));
        assert!(!matches(&t, ""));
        let mut other = t.clone().into_bytes();
        other[0] ^= 1;
        assert!(!matches(&t, std::str::from_utf8(&other).unwrap()));
        std::fs::write(&p, "short\n").unwrap();
        assert!(load(&p).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn tempfile_dir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("rims-bridge-token-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}
