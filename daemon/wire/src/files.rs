//! Files in and out, bounded and safe: every file jservo reads (a config, a robot description,
//! a recording, a CSV) is read through [`read_bounded`] (a regular file, at most a size the
//! kind of file names, read no further than that even if it grows), and every file it writes
//! is either created new without following a symbolic link ([`create_new`]) or replaced
//! atomically ([`write_atomically`]: written to a new file beside it, then renamed over it, so
//! a symlink planted at the name is replaced, never written through, and a reader never sees
//! half a file). The limits are listed in `docs/data-files.md`.

use std::fs::File;
use std::io::{Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The largest config file (`--config`).
pub const CONFIG_MAX_BYTES: u64 = 1 << 20;
/// The largest robot description (`--robot-model`).
pub const URDF_MAX_BYTES: u64 = 4 << 20;
/// The largest recording or CSV `replay` and `plot` read (a recording of about 8 hours at
/// 1 kHz; it is read into memory whole).
pub const RECORDING_MAX_BYTES: u64 = 4 << 30;

/// Why a file could not be read or written; the message names the file.
#[derive(Debug)]
pub struct FileError(pub String);

impl std::fmt::Display for FileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for FileError {}

/// A byte count for people: `4 MiB`, `1.5 GiB`, `312 bytes`.
pub fn bytes(n: u64) -> String {
    const UNITS: [(&str, u64); 3] = [("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)];
    for (unit, size) in UNITS {
        if n >= size {
            let v = n as f64 / size as f64;
            return if v.fract() == 0.0 {
                format!("{v} {unit}")
            } else {
                format!("{v:.1} {unit}")
            };
        }
    }
    format!("{n} bytes")
}

/// The whole of `path`, a regular file of at most `limit` bytes; `what` names the kind of
/// file in the errors ("a config file").
pub fn read_bounded(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>, FileError> {
    let e = |why: String| FileError(format!("cannot read {} ({what}): {why}", path.display()));
    let f = File::open(path).map_err(|err| e(err.to_string()))?;
    let meta = f.metadata().map_err(|err| e(err.to_string()))?;
    if !meta.is_file() {
        return Err(e(format!(
            "not a regular file (a {}): jservo reads {what} only from a regular file",
            if meta.is_dir() {
                "directory"
            } else {
                "device, pipe or socket"
            }
        )));
    }
    if meta.len() > limit {
        return Err(e(format!(
            "{} is more than {what} may be ({})",
            bytes(meta.len()),
            bytes(limit)
        )));
    }
    let mut out = Vec::with_capacity(meta.len() as usize);
    f.take(limit + 1)
        .read_to_end(&mut out)
        .map_err(|err| e(err.to_string()))?;
    if out.len() as u64 > limit {
        return Err(e(format!(
            "it grew past what {what} may be ({}) while it was read",
            bytes(limit)
        )));
    }
    Ok(out)
}

/// [`read_bounded`], as UTF-8 text.
pub fn read_text_bounded(path: &Path, limit: u64, what: &str) -> Result<String, FileError> {
    let b = read_bounded(path, limit, what)?;
    String::from_utf8(b).map_err(|err| {
        FileError(format!(
            "cannot read {} ({what}): not UTF-8 text (byte {} is not)",
            path.display(),
            err.utf8_error().valid_up_to()
        ))
    })
}

/// Creates `path`, which must not exist, with `mode`, never following a symbolic link.
pub fn create_new(path: &Path, mode: u32) -> std::io::Result<File> {
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)
}

/// The temporary file beside `path` that [`write_atomically`] writes first.
fn temporary(path: &Path, attempt: u32) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.{attempt}.part", std::process::id()))
}

/// A file being written that takes its name only when done: created new beside `path`,
/// renamed over `path` by [`AtomicFile::commit`] (a symlink at `path` is replaced, not
/// followed; a reader never sees half a file); removed if dropped uncommitted.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<File>,
    mode: u32,
}

impl AtomicFile {
    /// Starts writing what will be `path` (mode `mode`).
    pub fn create(path: &Path, mode: u32) -> Result<AtomicFile, FileError> {
        let mut attempt = 0;
        loop {
            let tmp = temporary(path, attempt);
            match create_new(&tmp, mode) {
                Ok(f) => {
                    return Ok(AtomicFile {
                        path: path.to_owned(),
                        tmp,
                        file: Some(f),
                        mode,
                    })
                }
                Err(err) if err.kind() == std::io::ErrorKind::AlreadyExists && attempt < 16 => {
                    attempt += 1;
                }
                Err(err) => {
                    return Err(FileError(format!("cannot write {}: {err}", path.display())))
                }
            }
        }
    }

    /// The file to write into.
    pub fn file(&mut self) -> &mut File {
        self.file.as_mut().expect("open until committed")
    }

    /// Flushes it to disk and gives it its name.
    pub fn commit(mut self) -> Result<(), FileError> {
        let mut f = self.file.take().expect("open until committed");
        let done = f
            .flush()
            .and_then(|()| f.sync_all())
            .and_then(|()| f.set_permissions(std::fs::Permissions::from_mode(self.mode)))
            .and_then(|()| std::fs::rename(&self.tmp, &self.path));
        done.map_err(|err| FileError(format!("cannot write {}: {err}", self.path.display())))
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file().flush()
    }
}

/// Writes `path` (mode `mode` for a new file) through `write`, atomically ([`AtomicFile`]): a
/// failure leaves `path` as it was and removes the new file.
pub fn write_atomically_with(
    path: &Path,
    mode: u32,
    write: impl FnOnce(&mut File) -> std::io::Result<()>,
) -> Result<(), FileError> {
    let mut f = AtomicFile::create(path, mode)?;
    write(f.file()).map_err(|err| FileError(format!("cannot write {}: {err}", path.display())))?;
    f.commit()
}

/// [`write_atomically_with`] for bytes already in memory.
pub fn write_atomically(path: &Path, contents: &[u8], mode: u32) -> Result<(), FileError> {
    write_atomically_with(path, mode, |f| f.write_all(contents))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("jservo-files-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn reads_are_bounded_to_regular_files_of_a_size() {
        let d = scratch("read");
        let f = d.join("a.toml");
        std::fs::write(&f, "x = 1\n").unwrap();
        assert_eq!(
            read_text_bounded(&f, 100, "a config file").unwrap(),
            "x = 1\n"
        );
        let e = read_bounded(&f, 3, "a config file")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("6 bytes is more than a config file may be (3 bytes)"),
            "{e}"
        );
        let e = read_bounded(Path::new("/dev/zero"), 100, "a config file")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let e = read_bounded(&d, 100, "a config file")
            .unwrap_err()
            .to_string();
        assert!(e.contains("directory"), "{e}");
        std::fs::write(&f, [0xff, 0xfe]).unwrap();
        assert!(read_text_bounded(&f, 100, "a config file")
            .unwrap_err()
            .to_string()
            .contains("not UTF-8"));
        assert_eq!(bytes(4 << 20), "4 MiB");
        assert_eq!(bytes(1536), "1.5 KiB");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn writes_never_go_through_a_planted_symlink() {
        let d = scratch("write");
        let target = d.join("victim");
        std::fs::write(&target, "precious").unwrap();
        let link = d.join("out.hgrm");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        assert!(create_new(&link, 0o600).is_err());
        write_atomically(&link, b"new", 0o600).unwrap();
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "precious");
        assert_eq!(std::fs::read_to_string(&link).unwrap(), "new");
        assert!(!std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        // A failed write leaves the file as it was and nothing beside it.
        let failed = write_atomically_with(&link, 0o600, |_| Err(std::io::Error::other("full")));
        assert!(failed.unwrap_err().to_string().contains("full"));
        assert_eq!(std::fs::read_to_string(&link).unwrap(), "new");
        let left: Vec<_> = std::fs::read_dir(&d).unwrap().collect();
        assert_eq!(left.len(), 2, "{left:?}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
