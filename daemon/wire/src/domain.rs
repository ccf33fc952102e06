//! The shared-memory domain jservo owns: where its iceoryx2 files live and who may touch them.
//!
//! iceoryx2 by itself puts every user's files under one prefix (`iox2_`) and one directory
//! (`/tmp/iceoryx2`), reads `config/iceoryx2.toml` from the working directory, and creates its
//! global management segment `rw-rw-rw-`: another local user can then lock every jservo process
//! out (16 junk bytes in that file) or move a jservod onto their own plant. jservo instead:
//!
//! - builds its iceoryx2 configuration in code, per user (and per `JSERVO_DOMAIN` name):
//!   files in `/dev/shm` are prefixed `jservo_<uid>_[<domain>_]`, the rest lives in
//!   `/tmp/jservo-<uid>/iceoryx2[-<domain>]/`, a directory that must be the user's own and
//!   closed to everyone else (`0700`, not a symlink);
//! - pins iceoryx2's global configuration (which it falls back to when it cleans up after a
//!   dead process) to the same settings, from a file in that private directory, so no file in
//!   the working directory, `$HOME` or `/etc` is ever read;
//! - before and after connecting, checks every `/dev/shm` file of the domain: owned by the user
//!   (else a one-line error naming the file and the fix) and writable by nobody else (iceoryx2's
//!   `rw-rw-rw-` management segment is closed to `rw-------` at once).
//!
//! Users of one uid share a domain; another user gets their own and cannot reach this one.
//! `docs/security.md` gives the threat model.

use std::fmt;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use iceoryx2::prelude::{Config, SemanticString};

/// Where iceoryx2 keeps its shared-memory objects (POSIX shared memory on Linux).
const SHM_DIR: &str = "/dev/shm";

/// Environment variable naming an isolated domain (several independent setups for one user).
pub const DOMAIN_ENV: &str = "JSERVO_DOMAIN";

/// Why the domain cannot be used.
#[derive(Debug, Clone, PartialEq)]
pub struct DomainError(pub String);

impl fmt::Display for DomainError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for DomainError {}

/// One user's (and domain name's) shared-memory domain.
#[derive(Debug)]
pub struct Domain {
    /// The private directory (`/tmp/jservo-<uid>`), checked to be the user's own and `0700`.
    pub private_dir: PathBuf,
    /// iceoryx2's root directory inside it.
    pub root: PathBuf,
    /// The prefix of every file iceoryx2 creates for this domain.
    pub prefix: String,
    /// The configuration every node of the domain uses.
    pub config: Config,
}

/// The effective user id.
pub fn uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The domain name from `JSERVO_DOMAIN` (`None`: the user's default domain).
fn domain_name() -> Result<Option<String>, DomainError> {
    match std::env::var(DOMAIN_ENV) {
        Err(_) => Ok(None),
        Ok(n) if n.is_empty() => Ok(None),
        Ok(n) => {
            let ok = n.len() <= 32
                && n.bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
            if ok {
                Ok(Some(n))
            } else {
                Err(DomainError(format!(
                    "{DOMAIN_ENV}={n:?}: a domain name is 1 to 32 of a-z, 0-9 and -"
                )))
            }
        }
    }
}

/// Makes `dir` (mode `0700`) if it is missing, then checks that it is a real directory (not a
/// symlink) owned by the user and closed to group and others. The error names the path and
/// the fix.
pub fn private_dir(dir: &Path) -> Result<(), DomainError> {
    use std::os::unix::fs::DirBuilderExt;
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => {
            return Err(DomainError(format!(
                "cannot create the private directory {}: {e}",
                dir.display()
            )))
        }
    }
    let meta = std::fs::symlink_metadata(dir)
        .map_err(|e| DomainError(format!("cannot inspect {}: {e}", dir.display())))?;
    let fix = format!(
        "remove it (`rm -rf {}`, as its owner or root) and start again",
        dir.display()
    );
    if meta.file_type().is_symlink() || !meta.is_dir() {
        return Err(DomainError(format!(
            "{} is not a directory but a {}: {fix}",
            dir.display(),
            if meta.file_type().is_symlink() {
                "symlink"
            } else {
                "file"
            }
        )));
    }
    if meta.uid() != uid() {
        return Err(DomainError(format!(
            "{} belongs to uid {}, not to you (uid {}): {fix}",
            dir.display(),
            meta.uid(),
            uid()
        )));
    }
    if meta.mode() & 0o077 != 0 {
        // Ours: close it rather than refuse (an old jservo or a umask may have opened it).
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).map_err(|e| {
            DomainError(format!("cannot make {} private (0700): {e}", dir.display()))
        })?;
    }
    Ok(())
}

impl Domain {
    fn open() -> Result<Domain, DomainError> {
        let uid = uid();
        let name = domain_name()?;
        let dir = PathBuf::from(format!("/tmp/jservo-{uid}"));
        private_dir(&dir)?;
        let (root, prefix) = match &name {
            None => (dir.join("iceoryx2"), format!("jservo_{uid}_")),
            Some(n) => (
                dir.join(format!("iceoryx2-{n}")),
                format!("jservo_{uid}_{n}_"),
            ),
        };
        private_dir(&root)?;
        let config = config_for(&root, &prefix)?;
        let domain = Domain {
            private_dir: dir,
            root,
            prefix,
            config,
        };
        domain.pin_global_config()?;
        domain.check_files()?;
        Ok(domain)
    }

    /// Makes iceoryx2's global configuration this domain's, from a file in the private
    /// directory, before anything can make iceoryx2 search the working directory for one.
    fn pin_global_config(&self) -> Result<(), DomainError> {
        let file = self.root.with_extension("toml");
        let text = toml::to_string(&self.config)
            .map_err(|e| DomainError(format!("cannot write the iceoryx2 configuration: {e}")))?;
        // Written afresh by every process (same content): a stale or foreign file is replaced.
        let tmp = self
            .root
            .with_extension(format!("toml.{}", std::process::id()));
        std::fs::write(&tmp, text)
            .and_then(|()| std::fs::rename(&tmp, &file))
            .map_err(|e| DomainError(format!("cannot write {}: {e}", file.display())))?;
        let path = iceoryx2_path(&file)?;
        // If iceoryx2 already has a global configuration (a second Connection in this process),
        // it keeps it: ours, since this runs first.
        Config::setup_global_config_from_file(&path)
            .map(|_| ())
            .map_err(|e| DomainError(format!("iceoryx2 refused {}: {e:?}", file.display())))
    }

    /// Every `/dev/shm` file of the domain must be the user's and writable by the user only;
    /// the user's own files that others may write (iceoryx2's management segment) are closed.
    pub fn check_files(&self) -> Result<(), DomainError> {
        // (No /dev/shm: nothing listed, and iceoryx2 itself will say what is wrong.)
        for path in self.shm_files() {
            let Ok(meta) = std::fs::symlink_metadata(&path) else {
                continue; // removed meanwhile
            };
            let what = if meta.file_type().is_symlink() {
                "is a symlink".to_owned()
            } else if meta.uid() != uid() {
                format!("belongs to uid {}, not to you (uid {})", meta.uid(), uid())
            } else {
                String::new()
            };
            if !what.is_empty() {
                return Err(DomainError(format!(
                    "{} {what}, yet it carries your shared-memory domain's name: someone \
                     planted it; have it removed (`rm {}`, as its owner or root), or use another \
                     domain ({DOMAIN_ENV}=NAME)",
                    path.display(),
                    path.display()
                )));
            }
            if meta.mode() & 0o077 != 0 {
                let mode = meta.mode() & 0o700;
                std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).map_err(
                    |e| DomainError(format!("cannot close {} to others: {e}", path.display())),
                )?;
            }
        }
        Ok(())
    }

    /// Where the daemon of `robot` writes its faults (JSON lines; `jservo faults` reads them):
    /// a private directory beside the iceoryx2 root, made on first use.
    pub fn faults_file(&self, robot: &str) -> Result<PathBuf, DomainError> {
        let dir = self.root.with_extension("faults");
        private_dir(&dir)?;
        Ok(dir.join(format!("{robot}.jsonl")))
    }

    /// Whether a `/dev/shm` name is one of this domain's: the prefix, then the 40 hex digits
    /// and `_` iceoryx2 puts after it (so that domain `abc`'s files, `jservo_0_abc_…`, are not
    /// the default domain's `jservo_0_…`).
    pub fn is_ours(&self, name: &str) -> bool {
        name.strip_prefix(&self.prefix).is_some_and(|rest| {
            let b = rest.as_bytes();
            b.len() > 40 && b[..40].iter().all(u8::is_ascii_hexdigit) && b[40] == b'_'
        })
    }

    /// The `/dev/shm` files of this domain (for the tests and `docs/security.md`'s listing).
    pub fn shm_files(&self) -> Vec<PathBuf> {
        std::fs::read_dir(SHM_DIR)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| self.is_ours(&e.file_name().to_string_lossy()))
            .map(|e| e.path())
            .collect()
    }
}

fn iceoryx2_path(p: &Path) -> Result<iceoryx2_bb_system_types::file_path::FilePath, DomainError> {
    let text = p
        .to_str()
        .ok_or_else(|| DomainError(format!("{} is not UTF-8", p.display())))?;
    iceoryx2_bb_system_types::file_path::FilePath::new(text.as_bytes())
        .map_err(|e| DomainError(format!("{text}: not a path iceoryx2 takes ({e:?})")))
}

/// iceoryx2's defaults with this domain's root directory and file prefix.
fn config_for(root: &Path, prefix: &str) -> Result<Config, DomainError> {
    let bad = |what: String| DomainError(format!("the iceoryx2 configuration: {what}"));
    let mut table: toml::Table = toml::to_string(&Config::default())
        .map_err(|e| bad(e.to_string()))?
        .parse()
        .map_err(|e: toml::de::Error| bad(e.to_string()))?;
    let global = table
        .get_mut("global")
        .and_then(|g| g.as_table_mut())
        .ok_or_else(|| bad("no [global] table".into()))?;
    let mut root_text = root.to_string_lossy().into_owned();
    root_text.push('/');
    global.insert("root-path".into(), toml::Value::String(root_text));
    global.insert("prefix".into(), toml::Value::String(prefix.to_owned()));
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| bad(e.to_string()))
}

/// This process's domain, opened (directories made and checked, files checked) on first use.
pub fn domain() -> Result<&'static Domain, DomainError> {
    static DOMAIN: OnceLock<Result<Domain, DomainError>> = OnceLock::new();
    DOMAIN
        .get_or_init(Domain::open)
        .as_ref()
        .map_err(Clone::clone)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_config_puts_everything_under_the_domain() {
        let c = config_for(Path::new("/tmp/jservo-7/iceoryx2"), "jservo_7_").unwrap();
        assert_eq!(c.global.prefix.to_string(), "jservo_7_");
        assert_eq!(c.global.root_path().to_string(), "/tmp/jservo-7/iceoryx2/");
        // Everything else stays iceoryx2's default.
        let mut d = Config::default();
        d.global.prefix = c.global.prefix;
        d.global.set_root_path(c.global.root_path());
        assert_eq!(c, d);
    }

    #[test]
    fn domains_do_not_claim_each_others_files() {
        let d = |prefix: &str| Domain {
            private_dir: PathBuf::new(),
            root: PathBuf::new(),
            prefix: prefix.to_owned(),
            config: Config::default(),
        };
        let hash = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        let default = d("jservo_0_");
        let abc = d("jservo_0_abc_");
        let own = format!("jservo_0_{hash}_node.0_10_0.global_mgmt");
        let other = format!("jservo_0_abc_{hash}_node.0_10_0.global_mgmt");
        assert!(default.is_ours(&own) && !default.is_ours(&other));
        assert!(abc.is_ours(&other) && !abc.is_ours(&own));
        assert!(!default.is_ours("iox2_whatever") && !default.is_ours("jservo_0_short"));
    }

    #[test]
    fn a_private_dir_that_is_not_private_is_refused_or_closed() {
        let base = std::env::temp_dir().join(format!("jservo-domain-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        // Ours but open: closed to 0700.
        let open = base.join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        private_dir(&open).unwrap();
        let mode = std::fs::metadata(&open).unwrap().mode() & 0o777;
        assert_eq!(mode, 0o700);
        // A symlink (to a directory we own, even) is refused with the fix.
        let link = base.join("link");
        std::os::unix::fs::symlink(&open, &link).unwrap();
        let e = private_dir(&link).unwrap_err().to_string();
        assert!(e.contains("symlink") && e.contains("rm -rf"), "{e}");
        // A file in the way, likewise.
        let file = base.join("file");
        std::fs::write(&file, "x").unwrap();
        assert!(private_dir(&file).unwrap_err().to_string().contains("file"));
        let _ = std::fs::remove_dir_all(&base);
    }
}
