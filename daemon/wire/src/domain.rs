//! The shared-memory domain jservo owns: where its iceoryx2 files live and who may touch them.
//!
//! iceoryx2 by itself puts every user's files under one prefix (`iox2_`) and one directory
//! (`/tmp/iceoryx2`), reads `config/iceoryx2.toml` from the working directory, and creates its
//! global management segment `rw-rw-rw-`: another local user can then lock every jservo process
//! out (16 junk bytes in that file) or move a jservod onto their own plant. jservo instead:
//!
//! - builds its iceoryx2 configuration in code, per user, robot and `JSERVO_DOMAIN` name:
//!   files in `/dev/shm` are prefixed `jservo_<uid>_<tag>_` (the tag: 12 hex digits hashed
//!   from the domain and robot names), the rest lives in `/tmp/jservo-<uid>/s-<tag>/`, in a
//!   directory that must be the user's own and closed to everyone else (`0700`, not a
//!   symlink);
//! - removes a robot's files when no process uses them (a `flock` every user holds shared):
//!   what killed or crashed processes left, or a segment someone corrupted, would otherwise
//!   crash or lock out the next start;
//! - pins iceoryx2's global configuration (which it falls back to when it cleans up after a
//!   dead process) to the same settings, from a file in that private directory, so no file in
//!   the working directory, `$HOME` or `/etc` is ever read;
//! - before and after connecting, checks every `/dev/shm` file of the domain: owned by the user
//!   (else a one-line error naming the file and the fix) and writable by nobody else (iceoryx2's
//!   `rw-rw-rw-` management segment is closed to `rw-------` at once).
//!
//! Processes of one uid share a robot's domain; another user gets their own and cannot reach
//! this one.
//! `docs/security.md` gives the threat model.

use std::fmt;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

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
    /// Held (shared) for the life of the process: while any process holds it, nobody clears.
    users: UsersLock,
}

/// How long a process waits for another one of the same robot to finish opening the domain.
const SETUP_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

/// The robot's users' lock, an advisory `flock` on a file beside the domain: every process
/// that uses the robot's shared memory holds it shared; one that gets it exclusive knows that
/// no process uses the domain, so whatever is in it (files of killed processes, a segment
/// someone corrupted) is garbage and is removed before use. A second lock, held only while
/// this decision is made, keeps two processes starting at once from both deciding.
#[derive(Debug)]
struct UsersLock {
    file: std::fs::File,
    cleared: usize,
}

impl UsersLock {
    /// Takes the lock beside `root` (clearing `root` and the `/dev/shm` files of `prefix` when
    /// nobody else holds it).
    fn take(root: &Path, prefix: &str) -> Result<UsersLock, DomainError> {
        let setup = lock_file(&root.with_extension("setup.lock"))?;
        let users = lock_file(&root.with_extension("users.lock"))?;
        if !flock_within(&setup, SETUP_WAIT)? {
            return Err(DomainError(format!(
                "another jservo process has been opening this robot's shared memory for {} s \
                 ({} is locked): it hangs; stop it (`jservo down`, or kill it) and try again",
                SETUP_WAIT.as_secs(),
                root.with_extension("setup.lock").display()
            )));
        }
        let cleared = if flock(&users, libc::LOCK_EX)? {
            clear(prefix, root)?
        } else {
            0
        };
        // Exclusive becomes shared, or shared joins the others' (nobody holds it exclusive
        // without the setup lock, which is ours).
        if !flock(&users, libc::LOCK_SH)? {
            return Err(DomainError(format!(
                "{} is locked by a process that did not go through {}",
                root.with_extension("users.lock").display(),
                root.with_extension("setup.lock").display()
            )));
        }
        Ok(UsersLock {
            file: users,
            cleared,
        })
    }

    /// At exit: if no other process uses the domain any more, removes its files (the last one
    /// out leaves nothing behind, iceoryx2's management segment included). Under the setup
    /// lock, so that a process starting meanwhile either sees them gone or keeps them.
    fn leave(&self, prefix: &str, root: &Path) {
        let Ok(setup) = lock_file(&root.with_extension("setup.lock")) else {
            return;
        };
        if !flock_within(&setup, std::time::Duration::from_secs(1)).unwrap_or(false) {
            return;
        }
        if flock(&self.file, libc::LOCK_EX).unwrap_or(false) {
            let _ = clear(prefix, root);
            // Let go at once: a process starting while this one still exits must find the
            // lock free (held exclusive, it refused to start: "locked by a process that did
            // not go through the setup lock").
            let _ = flock(&self.file, libc::LOCK_UN);
        }
    }
}

/// Opens (or creates, `0600`) a lock file of the private directory, not through a symlink.
fn lock_file(path: &Path) -> Result<std::fs::File, DomainError> {
    use std::os::unix::fs::OpenOptionsExt;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(|e| DomainError(format!("cannot open the lock file {}: {e}", path.display())))?;
    let meta = file
        .metadata()
        .map_err(|e| DomainError(format!("cannot inspect {}: {e}", path.display())))?;
    if meta.uid() != uid() || !meta.is_file() {
        return Err(DomainError(format!(
            "{} is not a file of yours: remove it (`rm {}`) and start again",
            path.display(),
            path.display()
        )));
    }
    Ok(file)
}

/// Tries a `flock` without waiting: `Ok(false)` when another process holds a conflicting one.
fn flock(file: &std::fs::File, op: libc::c_int) -> Result<bool, DomainError> {
    use std::os::fd::AsRawFd;
    loop {
        // SAFETY: flock on a descriptor this function borrows for the call only.
        if unsafe { libc::flock(file.as_raw_fd(), op | libc::LOCK_NB) } == 0 {
            return Ok(true);
        }
        let e = std::io::Error::last_os_error();
        match e.raw_os_error() {
            Some(libc::EWOULDBLOCK) => return Ok(false),
            Some(libc::EINTR) => continue,
            _ => return Err(DomainError(format!("flock: {e}"))),
        }
    }
}

/// Takes `file`'s lock exclusive, retrying for up to `wait`: `Ok(false)` if it stayed taken.
fn flock_within(file: &std::fs::File, wait: std::time::Duration) -> Result<bool, DomainError> {
    let deadline = std::time::Instant::now() + wait;
    while !flock(file, libc::LOCK_EX)? {
        if std::time::Instant::now() > deadline {
            return Ok(false);
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    Ok(true)
}

/// Removes a domain's files nobody uses: its `/dev/shm` files that are the user's own regular
/// files (a symlink or another user's file is left for [`Domain::check_files`] to refuse by
/// name) and iceoryx2's root directory. Returns how many `/dev/shm` files went, the
/// management segment aside (it outlives every clean exit).
fn clear(prefix: &str, root: &Path) -> Result<usize, DomainError> {
    let mut cleared = 0;
    for entry in std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !carries_prefix(prefix, &name) {
            continue;
        }
        let path = entry.path();
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.is_file() && meta.uid() == uid() {
            std::fs::remove_file(&path)
                .map_err(|e| DomainError(format!("cannot remove {}: {e}", path.display())))?;
            if !name.ends_with(".global_mgmt") {
                cleared += 1;
            }
        }
    }
    if std::fs::symlink_metadata(root).is_ok_and(|m| m.is_dir() && m.uid() == uid()) {
        // (remove_dir_all does not follow symlinks inside.)
        std::fs::remove_dir_all(root)
            .map_err(|e| DomainError(format!("cannot remove {}: {e}", root.display())))?;
    }
    Ok(cleared)
}

/// Whether a `/dev/shm` name is one of the domain with `prefix`: the prefix, then the 40 hex
/// digits and `_` iceoryx2 puts after it.
fn carries_prefix(prefix: &str, name: &str) -> bool {
    name.strip_prefix(prefix).is_some_and(|rest| {
        let b = rest.as_bytes();
        b.len() > 40 && b[..40].iter().all(u8::is_ascii_hexdigit) && b[40] == b'_'
    })
}

/// The effective user id.
pub fn uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The domain name from `JSERVO_DOMAIN` (`None`: the user's default domain).
/// The `JSERVO_DOMAIN` name, if set (an invalid one is an error).
pub fn domain_name() -> Result<Option<String>, DomainError> {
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

/// How many fallback names under `/tmp` are tried after the first (`/tmp/jservo-<uid>.1` …).
const FALLBACKS: usize = 8;

/// Whether `dir` is a real directory of this user's, closed to group and others.
fn owned_private(dir: &Path) -> bool {
    std::fs::symlink_metadata(dir)
        .is_ok_and(|m| m.is_dir() && m.uid() == uid() && m.mode() & 0o077 == 0)
}

/// The user's base directory for everything jservo keeps on this machine (the robots'
/// domains, the run directories of `up`), the same in every process of the user, made and
/// checked private (`0700`, the user's, no symlink), and one no other user can take first:
///
/// 1. `/run/user/<uid>/jservo` when `/run/user/<uid>` is the user's own private directory
///    (the login manager makes it; only root can create it, so no other user can squat it);
/// 2. else `/tmp/jservo-<uid>`, or if another user (or a symlink) holds that name, the first
///    of `/tmp/jservo-<uid>.1` … `.8` that is free or the user's: a squatted name is moved
///    past, never used;
/// 3. else an error naming every squatted name and the remedies.
///
/// Worked out once per process.
pub fn user_base() -> Result<PathBuf, DomainError> {
    static BASE: std::sync::OnceLock<Result<PathBuf, DomainError>> = std::sync::OnceLock::new();
    BASE.get_or_init(find_base).clone()
}

fn find_base() -> Result<PathBuf, DomainError> {
    let uid = uid();
    let run = PathBuf::from(format!("/run/user/{uid}"));
    if owned_private(&run) {
        let base = run.join("jservo");
        private_dir(&base)?;
        return Ok(base);
    }
    let mut squatted = Vec::new();
    for i in 0..=FALLBACKS {
        let dir = PathBuf::from(if i == 0 {
            format!("/tmp/jservo-{uid}")
        } else {
            format!("/tmp/jservo-{uid}.{i}")
        });
        match private_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) => squatted.push(e.0),
        }
    }
    Err(DomainError(format!(
        "no private directory for jservo: {} (every name under /tmp is taken by someone \
         else). Remedies: have root remove them (`rm -rf /tmp/jservo-{uid}*`), or run in a \
         login session that has /run/user/{uid} (systemd-logind makes it; no other user can \
         create it)",
        squatted.join("; ")
    )))
}

impl Domain {
    /// Opens robot `robot`'s domain: directories made and checked, the users' lock taken (and
    /// the files of a domain nobody uses removed first), iceoryx2's global configuration
    /// pinned, the files checked.
    fn open(robot: &str) -> Result<Domain, DomainError> {
        let name = domain_name()?;
        let dir = user_base()?;
        let name = name.as_deref().unwrap_or("");
        let prefix = prefix(name, robot);
        let root = dir.join(format!("s-{}", tag(name, robot)));
        let users = UsersLock::take(&root, &prefix)?;
        private_dir(&root)?;
        let config = config_for(&root, &prefix)?;
        let domain = Domain {
            private_dir: dir,
            root,
            prefix,
            config,
            users,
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

    /// How many shared-memory files (iceoryx2's management segment aside) of processes no
    /// longer running were removed on opening: the domain had no user, so they were garbage.
    pub fn cleared(&self) -> usize {
        self.users.cleared
    }

    /// Where the robot's daemon writes its faults (JSON lines; `jservo faults` reads them):
    /// beside the iceoryx2 root in the private directory, so that clearing the root keeps them.
    pub fn faults_file(&self) -> PathBuf {
        self.root.with_extension("faults.jsonl")
    }

    /// Whether a `/dev/shm` name is one of this domain's: its prefix, then iceoryx2's 40 hex
    /// digits and `_` (so that no other robot's or domain's file is taken for one).
    pub fn is_ours(&self, name: &str) -> bool {
        carries_prefix(&self.prefix, name)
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

/// The start of every `/dev/shm` name of robot `robot` in domain `domain` (`""`: the default).
pub fn prefix(domain: &str, robot: &str) -> String {
    format!("jservo_{}_{}_", uid(), tag(domain, robot))
}

/// The tag of `robot` in this process's `JSERVO_DOMAIN` (what names its files and sockets).
pub fn tag_of(robot: &str) -> Result<String, DomainError> {
    Ok(tag(domain_name()?.as_deref().unwrap_or(""), robot))
}

/// The 12 hex digits that name a (domain, robot) pair's files: FNV-1a over both names.
///
/// Short on purpose: iceoryx2 puts its event sockets at `<root><prefix><up to 39 digits>.event`,
/// and a Unix socket's path has 108 bytes at most. With both names spelt out (up to 32
/// characters each, in the directory and in the prefix) that was 200; with the tag it is 105 at
/// most (a 10-digit uid), 80 for uid 0.
fn tag(domain: &str, robot: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in domain.bytes().chain([0]).chain(robot.bytes()) {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{:012x}", h >> 16)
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

/// Opened in this process: robot name, and the domain or why not.
type Opened = Vec<(String, Result<&'static Domain, DomainError>)>;
static DOMAINS: std::sync::Mutex<Opened> = std::sync::Mutex::new(Vec::new());

/// For the end of `main`, once every connection is closed: each domain this process opened
/// that no other process uses any more is removed (its `/dev/shm` files and iceoryx2 root),
/// so a robot whose processes all ended cleanly leaves nothing in `/dev/shm`.
pub fn leave_all() {
    let all = DOMAINS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    for d in all.iter().filter_map(|(_, d)| d.as_ref().ok()) {
        d.users.leave(&d.prefix, &d.root);
    }
}

/// Robot `names`' domain in this process, opened (directories made and checked, the users'
/// lock taken, files checked) on first use.
pub fn domain(names: &crate::Names) -> Result<&'static Domain, DomainError> {
    let mut all = DOMAINS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let robot = names.robot();
    if let Some((_, d)) = all.iter().find(|(r, _)| r == robot) {
        return d.clone();
    }
    // Opened once per process and robot, and kept: its lock is held until the process ends.
    let d = Domain::open(robot).map(|d| &*Box::leak(Box::new(d)));
    all.push((robot.to_owned(), d.clone()));
    d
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
        let hash = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        let file = |prefix: &str| format!("{prefix}{hash}_node.0_10_0.global_mgmt");
        // Names that spelt out would run into each other: robot `a_b` and domain `a`'s
        // robot `b`, and so on.
        let pairs = [
            ("", "a"),
            ("", "a_b"),
            ("a", "b"),
            ("a", "a"),
            ("abc", "a"),
            ("", "b"),
        ];
        let prefixes: Vec<String> = pairs.iter().map(|(d, r)| prefix(d, r)).collect();
        for p in &prefixes {
            for q in &prefixes {
                assert_eq!(carries_prefix(p, &file(q)), p == q, "{p} claims {q}'s file");
            }
        }
        let p = &prefixes[0];
        assert!(!carries_prefix(p, "iox2_whatever") && !carries_prefix(p, &format!("{p}short")));
        // Stable across builds and machines (files and locks outlive a process, and a client
        // must find the daemon's): pinned values.
        assert_eq!(tag("", "youbot"), "b84f26bd4a36");
        assert_eq!(tag("probe", "r1"), "05cfabc2f102");
        assert_ne!(tag("", "youbot"), tag("youbot", ""));
    }

    #[test]
    fn a_domain_nobody_uses_is_cleared_and_one_in_use_is_not() {
        let base = std::env::temp_dir().join(format!("jservo-lock-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        let prefix = prefix(&format!("locktest{}", std::process::id()), "r");
        let shm = |n: &str| PathBuf::from(SHM_DIR).join(format!("{prefix}{}_{n}", "a".repeat(40)));
        let root = base.join("r");
        let leftovers = || {
            std::fs::create_dir_all(root.join("nodes")).unwrap();
            std::fs::write(shm("1.dynamic"), "junk").unwrap();
            std::fs::write(shm("node.global_mgmt"), "junk").unwrap();
        };
        leftovers();
        // Nobody holds it: the files go (the management segment is not counted).
        let first = UsersLock::take(&root, &prefix).unwrap();
        assert_eq!(first.cleared, 1);
        assert!(!shm("1.dynamic").exists() && !root.exists());
        // While a user holds it, a second opener clears nothing.
        leftovers();
        let second = UsersLock::take(&root, &prefix).unwrap();
        assert_eq!(second.cleared, 0);
        assert!(shm("1.dynamic").exists() && root.exists());
        drop((first, second));
        // All gone: the next one clears again. (Once no forked process holds the lock: a test
        // of this binary that spawns a child forks it, and until the child execs it holds
        // copies of every open descriptor, these locks' too. Measured: 17 of 100 runs of the
        // crate's tests took the third lock in such a window.)
        let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let third = loop {
            let lock = UsersLock::take(&root, &prefix).unwrap();
            if lock.cleared == 1 || std::time::Instant::now() > until {
                break lock;
            }
            drop(lock);
            std::thread::yield_now();
        };
        assert_eq!(third.cleared, 1);
        drop(third);
        let _ = std::fs::remove_file(shm("node.global_mgmt"));
        let _ = std::fs::remove_dir_all(&base);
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
