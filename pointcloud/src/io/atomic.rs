//! Writes that never leave a half-written file in place of an old one.

use std::io::{BufWriter, Write};
use std::path::Path;

use crate::error::{Error, Result};

/// Writes a file by filling a temporary file in the same folder and renaming it over `path`.
///
/// `fill` writes the content; if it fails, or the process dies midway, `path` keeps its old content.
///
/// # Errors
/// [`Error::Io`] naming `path` when the folder cannot be written, or the error that `fill` returns.
pub fn write_atomic<F>(path: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut dyn Write) -> std::io::Result<()>,
{
    let tmp = temp_beside(path)?;
    {
        let mut w = BufWriter::new(tmp.as_file());
        fill(&mut w).map_err(|e| Error::io(path, e))?;
        w.flush().map_err(|e| Error::io(path, e))?;
    }
    tmp.as_file().sync_all().map_err(|e| Error::io(path, e))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// A temporary file in the folder of `path` (so that renaming it over `path` is atomic), with ordinary file
/// permissions.
///
/// # Errors
/// [`Error::Io`] naming `path` when the folder cannot be written.
pub fn temp_beside(path: &Path) -> Result<tempfile::NamedTempFile> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut builder = tempfile::Builder::new();
    builder.prefix(".heapscan-").suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // Ordinary file permissions (tempfile's default is owner-only).
        builder.permissions(std::fs::Permissions::from_mode(0o644));
    }
    builder.tempfile_in(dir).map_err(|e| Error::io(path, e))
}

/// Reads a whole file, naming it in the error.
///
/// # Errors
/// [`Error::Io`] naming `path`.
pub fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_fill_keeps_old_content() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|e| Error::io(Path::new("tmp"), e))?;
        let path = dir.path().join("out.txt");
        write_atomic(&path, |w| w.write_all(b"old"))?;
        let res = write_atomic(&path, |w| {
            w.write_all(b"new, half")?;
            Err(std::io::Error::other("interrupted"))
        });
        assert!(res.is_err());
        assert_eq!(read_bytes(&path)?, b"old");
        let leftovers = std::fs::read_dir(dir.path()).map_err(|e| Error::io(dir.path(), e))?.count();
        assert_eq!(leftovers, 1, "the temporary file is removed");
        Ok(())
    }
}
