//! File helpers shared by every reader and writer: whole-file reads with the path in the
//! error, and the one atomic write of the workspace (a uniquely named temporary file in the
//! same folder, fsync, rename, fsync of the folder), so a crash never leaves a half-written
//! result, checkpoint or report where a good one was, and two writers of one path (threads or
//! processes) never share a temporary.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::{DataError, Result};

/// Reads a whole file as bytes.
pub fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    fs::read(path).map_err(|e| DataError::io(path, e))
}

/// Reads a whole file as UTF-8 text.
pub fn read_text(path: &Path) -> Result<String> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes)
        .map_err(|e| DataError::parse(path, None, "encoding", format!("not UTF-8 text: {e}")))
}

/// Writes `bytes` to `path` atomically: a temporary sibling is written, synced and renamed
/// over the target, then the folder is synced. Parent folders are created.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |f| f.write_all(bytes))
}

/// As [`write_atomic`], with the content produced by `fill` writing into the temporary file.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut fs::File) -> std::io::Result<()>,
) -> Result<()> {
    write_atomic_via(path, |tmp| {
        let mut f = fs::File::options()
            .write(true)
            .open(tmp)
            .map_err(|e| DataError::io(path, e))?;
        fill(&mut f).map_err(|e| DataError::io(path, e))
    })
}

/// As [`write_atomic`], for writers that take a file path rather than a handle (a tensor
/// library's `save`, a zip writer): `write` fills the temporary at the path it is given, and
/// its error type only has to hold a [`DataError`]. The temporary exists (empty) when `write`
/// is called; it is removed again when anything fails, and the target is then untouched.
pub fn write_atomic_via<E: From<DataError>>(
    path: &Path,
    write: impl FnOnce(&Path) -> std::result::Result<(), E>,
) -> std::result::Result<(), E> {
    let (dir, tmp) = temp_sibling(path)?;
    fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
    // Creating it first reports a missing or unwritable folder under the target's name.
    fs::File::create(&tmp).map_err(|e| DataError::io(path, e))?;
    let result = write(&tmp).and_then(|()| {
        fs::File::open(&tmp)
            .and_then(|f| f.sync_all())
            .and_then(|()| fs::rename(&tmp, path))
            .map_err(|e| E::from(DataError::io(path, e)))
    });
    if result.is_err() {
        // Best effort: do not leave the temporary behind; the first error is what matters.
        let _ = fs::remove_file(&tmp);
        return result;
    }
    // Make the rename durable. Not every platform lets a folder be opened or synced (Windows
    // does not); the file itself is already synced, so this stays best effort.
    if let Ok(d) = fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Temporaries made by this process so far: with the process id, a name no other writer of the
/// same target (another thread here, or another process) can be using at the same time.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// The target's folder (`.` for a bare file name) and a fresh temporary name inside it.
fn temp_sibling(path: &Path) -> Result<(PathBuf, PathBuf)> {
    let name = path.file_name().ok_or_else(|| {
        DataError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path"),
        )
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    Ok((dir, tmp))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The names in `dir`.
    fn entries(dir: &Path) -> Vec<std::ffi::OsString> {
        fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect()
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub/out.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        let names = entries(p.parent().unwrap());
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn failed_fill_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        write_atomic(&p, b"good").unwrap();
        let err = write_atomic_with(&p, |_| Err(std::io::Error::other("boom"))).unwrap_err();
        assert!(err.to_string().contains("out.txt"), "{err}");
        assert_eq!(fs::read(&p).unwrap(), b"good");
    }

    #[test]
    fn temporaries_are_unique_per_call() {
        let p = Path::new("dir/out.txt");
        let (dir, a) = temp_sibling(p).unwrap();
        let (_, b) = temp_sibling(p).unwrap();
        assert_eq!(dir, Path::new("dir"));
        assert_ne!(a, b);
        assert_eq!(a.parent(), Some(Path::new("dir")));
        let (dir, _) = temp_sibling(Path::new("bare.txt")).unwrap();
        assert_eq!(dir, Path::new("."));
        assert!(temp_sibling(Path::new("/")).is_err());
    }

    #[test]
    fn two_threads_writing_one_path_never_collide() {
        const ROUNDS: usize = 200;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("shared.txt");
        // Distinct lengths too, so a torn or interleaved file could not pass for either.
        let contents = [vec![b'a'; 4096], vec![b'b'; 6000]];
        std::thread::scope(|s| {
            for c in &contents {
                let (p, contents) = (&p, &contents);
                s.spawn(move || {
                    for _ in 0..ROUNDS {
                        write_atomic(p, c).unwrap();
                        let now = fs::read(p).unwrap();
                        assert!(contents.contains(&now), "torn file of {} bytes", now.len());
                    }
                });
            }
        });
        let last = fs::read(&p).unwrap();
        assert!(
            contents.contains(&last),
            "final file of {} bytes",
            last.len()
        );
        let names = entries(dir.path());
        assert_eq!(names.len(), 1, "temporaries left behind: {names:?}");
    }

    #[test]
    fn write_via_path_and_its_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("via.bin");
        write_atomic_via(&p, |tmp| {
            fs::write(tmp, b"by path").map_err(|e| DataError::io(tmp, e))
        })
        .unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"by path");
        let err = write_atomic_via(&p, |_| {
            Err(DataError::Config {
                field: "f".into(),
                reason: "nope".into(),
            })
        })
        .unwrap_err();
        assert_eq!(err.to_string(), "f: nope");
        assert_eq!(fs::read(&p).unwrap(), b"by path");
        assert_eq!(entries(dir.path()).len(), 1);
    }

    #[test]
    fn missing_file_error_names_the_path() {
        let err = read_text(Path::new("/nonexistent/dir/x.json")).unwrap_err();
        assert!(
            err.to_string().starts_with("/nonexistent/dir/x.json"),
            "{err}"
        );
    }
}
