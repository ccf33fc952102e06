//! The shared-memory domain is the user's own: no file another user may write, nothing read
//! from the working directory, planted files refused with a clear error. The hostile-user parts
//! run as `nobody` (uid 65534) when the tests run as root, and say why they are skipped
//! otherwise.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use jservo_tests::{bin, code, robot, run, run_env, scratch, stderr, stdout, Proc};
use jservo_wire::{domain, Names};

const NOBODY: u32 = 65534;

fn up(robot: &str, dir: &Path, env: &[(&str, &str)]) -> Output {
    run_env(
        "jservo",
        &[
            "up",
            "--robot",
            robot,
            "--run-dir",
            dir.to_str().unwrap(),
            "--no-rt",
        ],
        "",
        env,
    )
}

fn down(robot: &str, dir: &Path, env: &[(&str, &str)]) {
    let o = run_env(
        "jservo",
        &["down", "--robot", robot, "--run-dir", dir.to_str().unwrap()],
        "",
        env,
    );
    assert_eq!(code(&o), 0, "down: {}", stderr(&o));
}

/// Every file under `dir`, recursively (symlinks not followed).
fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        out.push(p.clone());
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            walk(&p, out);
        }
    }
}

fn as_nobody(cmd: &mut Command) -> &mut Command {
    cmd.uid(NOBODY).gid(NOBODY).env_remove("JSERVO_DOMAIN")
}

/// Whether this test can act as another user: root, and `nobody` can run the binaries.
fn nobody_available() -> Result<(), String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err("not root: cannot act as another user".into());
    }
    match as_nobody(&mut Command::new(bin("jservo")))
        .arg("--version")
        .output()
    {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(format!("nobody cannot run jservo: {}", stderr(&o))),
        Err(e) => Err(format!("nobody cannot run jservo: {e}")),
    }
}

#[test]
fn no_file_of_the_domain_is_open_to_other_users() {
    let r = robot("sec");
    let dir = scratch("sec");
    let o = up(&r, &dir, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let d = domain::domain(&Names::new(&r).unwrap()).expect("the test's own domain");
    let meta = std::fs::symlink_metadata(&d.private_dir).unwrap();
    assert!(
        meta.is_dir() && meta.mode() & 0o777 == 0o700,
        "{:o}",
        meta.mode()
    );
    let mut files = d.shm_files();
    assert!(
        files
            .iter()
            .any(|f| f.to_string_lossy().ends_with(".global_mgmt")),
        "iceoryx2's management segment is in the domain: {files:?}"
    );
    // The robot's iceoryx2 root and, beside it, the locks and configuration.
    walk(d.root.parent().unwrap(), &mut files);
    for f in &files {
        // Other tests' nodes come and go meanwhile: a file that vanished is no finding.
        let Ok(m) = std::fs::symlink_metadata(f) else {
            continue;
        };
        assert_eq!(m.uid(), domain::uid(), "{} is not ours", f.display());
        assert_eq!(
            m.mode() & 0o022,
            0,
            "{} is writable by group or others ({:o})",
            f.display(),
            m.permissions().mode()
        );
    }
    println!("{} files checked", files.len());

    // A config file in the working directory does not move a client into another domain.
    let cwd = scratch("sec-cwd");
    std::fs::create_dir_all(cwd.join("config")).unwrap();
    std::fs::write(
        cwd.join("config/iceoryx2.toml"),
        "[global]\nroot-path = \"/tmp/elsewhere/\"\nprefix = \"evil_\"\n",
    )
    .unwrap();
    let o = Command::new(bin("jservo"))
        .args(["status", "--json", "--robot", &r])
        .current_dir(&cwd)
        .output()
        .unwrap();
    assert_eq!(
        code(&o),
        0,
        "status from a directory with its own iceoryx2.toml: {}",
        stderr(&o)
    );
    assert!(stdout(&o).contains("\"running\""), "{}", stdout(&o));

    match nobody_available() {
        Err(why) => println!("skipped the other-user part: {why}"),
        Ok(()) => {
            // Another user can neither write the management segment (16 junk bytes in it used
            // to lock every jservo process out) nor reach the daemon.
            let mgmt = d
                .shm_files()
                .into_iter()
                .find(|f| f.to_string_lossy().ends_with(".global_mgmt"))
                .unwrap();
            let o = as_nobody(&mut Command::new("sh"))
                .args([
                    "-c",
                    &format!("printf 0123456789abcdef > '{}'", mgmt.display()),
                ])
                .output()
                .unwrap();
            assert!(!o.status.success(), "nobody wrote {}", mgmt.display());
            let o = as_nobody(&mut Command::new(bin("jservo")))
                .args(["status", "--robot", &r])
                .current_dir("/")
                .output()
                .unwrap();
            assert_eq!(
                code(&o),
                3,
                "another user reached the daemon: {}",
                stderr(&o)
            );
            // And ours still answers.
            let o = run("jservo", &["status", "--robot", &r], "");
            assert_eq!(code(&o), 0, "{}", stderr(&o));
        }
    }
    down(&r, &dir, &[]);
}

#[test]
fn a_planted_file_in_the_domain_is_refused_by_name() {
    // An isolated domain, so that the planted file troubles no other test.
    let name = format!("t{}-plant", std::process::id());
    let env = [("JSERVO_DOMAIN", name.as_str())];
    let r = robot("planted");
    let prefix = domain::prefix(&name, &r);
    let planted = PathBuf::from(format!(
        "/dev/shm/{prefix}{}_node.0_10_0.global_mgmt",
        "0".repeat(40)
    ));
    let _ = std::fs::remove_file(&planted);
    // A symlink works for any user; as root, also a file that another user owns.
    std::os::unix::fs::symlink("/etc/hostname", &planted).unwrap();
    let dir = scratch("planted");
    let o = up(&r, &dir, &env);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains(&planted.display().to_string()) && err.contains("is a symlink"),
        "{err}"
    );
    std::fs::remove_file(&planted).unwrap();
    if nobody_available().is_ok() {
        std::fs::write(&planted, b"0123456789abcdef").unwrap();
        std::os::unix::fs::chown(&planted, Some(NOBODY), Some(NOBODY)).unwrap();
        let o = run_env("jservo", &["status", "--robot", &r], "", &env);
        assert_eq!(code(&o), 1, "{}", stderr(&o));
        assert!(
            stderr(&o).contains("belongs to uid 65534"),
            "{}",
            stderr(&o)
        );
        std::fs::remove_file(&planted).unwrap();
    }
    // Removed, the domain works again without any other cleanup.
    let o = up(&r, &dir, &env);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = run_env("jservo", &["status", "--json", "--robot", &r], "", &env);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // The isolated domain is not the default one: without the variable nothing runs.
    let o = run("jservo", &["status", "--robot", &r], "");
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    down(&r, &dir, &env);
}

/// The run directory of `up`/`down` is private and nothing in it is followed through a
/// symlink: a planted log symlink cannot make `up` overwrite another file, a planted PID file
/// symlink cannot make `down` signal anything.
#[test]
fn the_run_directory_cannot_be_hijacked() {
    let r = robot("hijack");
    let base = scratch("hijack");
    // A run directory that is a symlink is refused by name.
    let real = base.join("real");
    std::fs::create_dir(&real).unwrap();
    let link = base.join("link");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let o = up(&r, &link, &[]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("symlink"), "{}", stderr(&o));
    // A log symlink to a precious file: `up` fails and the file is untouched.
    let precious = base.join("precious");
    std::fs::write(&precious, "keep me\n").unwrap();
    let dir = base.join("run");
    std::fs::create_dir(&dir).unwrap();
    std::os::unix::fs::symlink(&precious, dir.join("jservod.log")).unwrap();
    let o = up(&r, &dir, &[]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("jservod.log"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "keep me\n");
    // An open run directory is closed to others before anything is written into it.
    std::fs::remove_file(dir.join("jservod.log")).unwrap();
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
    let o = up(&r, &dir, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let mode = std::fs::metadata(&dir).unwrap().mode() & 0o777;
    assert_eq!(mode, 0o700);
    for f in ["jservod.log", "jservod.pid"] {
        let m = std::fs::metadata(dir.join(f)).unwrap().mode() & 0o777;
        assert_eq!(m, 0o600, "{f}");
    }
    // A PID file swapped for a symlink: `down` refuses and signals nothing.
    let pid_file = dir.join("jservod.pid");
    let saved = std::fs::read_to_string(&pid_file).unwrap();
    std::fs::remove_file(&pid_file).unwrap();
    let decoy = base.join("decoy.pid");
    std::fs::write(&decoy, &saved).unwrap();
    std::os::unix::fs::symlink(&decoy, &pid_file).unwrap();
    let o = run(
        "jservo",
        &["down", "--robot", &r, "--run-dir", dir.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("is a symlink"), "{}", stderr(&o));
    let o = run("jservo", &["status", "--robot", &r], "");
    assert_eq!(code(&o), 0, "the daemon still runs: {}", stderr(&o));
    // Put back, `down` stops it.
    std::fs::remove_file(&pid_file).unwrap();
    std::fs::write(&pid_file, &saved).unwrap();
    down(&r, &dir, &[]);
}

/// The production setup `docs/security.md` recommends: not root, but the binary given
/// `cap_sys_nice,cap_ipc_lock` by `setcap`. As `nobody`, the daemon and the plant get
/// SCHED_FIFO and locked memory with the capabilities, and warn once per refusal without them
/// (the fallback runs too).
#[test]
fn setcap_gives_a_normal_user_the_real_time_settings() {
    if let Err(why) = nobody_available() {
        println!("skipped: {why}");
        return;
    }
    if Command::new("setcap").arg("-v").output().is_err() {
        println!("skipped: no setcap on this machine (Debian package libcap2-bin)");
        return;
    }
    let dir = scratch("setcap");
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    let nobody = [
        "setpriv",
        "--reuid=65534",
        "--regid=65534",
        "--clear-groups",
    ];
    for (name, args, ready) in [
        ("jservod", &[][..], "waiting for the plant"),
        ("jservo-plant", &["sim"][..], jservo_wire::PLANT_READY),
    ] {
        let plain = dir.join(format!("{name}-plain"));
        let capable = dir.join(name);
        for p in [&plain, &capable] {
            std::fs::copy(bin(name), p).unwrap();
            std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o755)).unwrap();
        }
        let o = Command::new("setcap")
            .arg("cap_sys_nice,cap_ipc_lock+ep")
            .arg(&capable)
            .output()
            .unwrap();
        if !o.status.success() {
            println!("skipped {name}: setcap failed here: {}", stderr(&o));
            continue;
        }
        // Started, its real-time requests answered (each refusal is a warning before this
        // line), then stopped.
        let start_log = |exe: &Path, tag: &str| {
            let r = robot(&format!("cap{tag}"));
            let mut p = Proc::spawn_with(
                &nobody,
                exe.to_str().unwrap(),
                &[args, &["--robot", &r]].concat(),
            );
            p.expect(ready);
            assert_eq!(p.stop(), 0, "{}", p.stderr());
            p.stderr()
        };
        let log = start_log(&capable, &format!("{name}-c"));
        assert!(
            !log.contains("refused"),
            "{name} with capabilities still refused: {log}"
        );
        let log = start_log(&plain, &format!("{name}-p"));
        for want in ["SCHED_FIFO", "mlockall"] {
            assert!(
                log.contains(want) && log.contains("refused"),
                "{name} without capabilities must warn about {want}: {log}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// Users and a group made for one test, removed when it ends (however it ends).
struct TestUsers {
    users: Vec<String>,
    group: String,
}

impl TestUsers {
    /// Group `<tag>g`, a member `<tag>m` and an outsider `<tag>o`; `Err` says why they cannot
    /// be made here.
    fn make(tag: &str) -> Result<TestUsers, String> {
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: cannot create users".into());
        }
        let ok = |cmd: &mut Command| {
            cmd.output()
                .map_err(|e| format!("{cmd:?}: {e}"))
                .and_then(|o| {
                    o.status
                        .success()
                        .then_some(())
                        .ok_or_else(|| format!("{cmd:?}: {}", stderr(&o)))
                })
        };
        let t = TestUsers {
            users: vec![format!("{tag}m"), format!("{tag}o")],
            group: format!("{tag}g"),
        };
        ok(Command::new("groupadd").arg(&t.group))?;
        let nologin = ["-M", "-N", "-s", "/usr/sbin/nologin"];
        ok(Command::new("useradd")
            .args(nologin)
            .args(["-G", &t.group, &t.users[0]]))?;
        ok(Command::new("useradd").args(nologin).arg(&t.users[1]))?;
        Ok(t)
    }

    /// `jservo ARGS` as `user` (with its groups), addressing robots of this test's user.
    fn jservo(&self, user: &str, args: &[&str]) -> Output {
        let mut cmd = Command::new("setpriv");
        cmd.args([&format!("--reuid={user}"), "--regid=users", "--init-groups"])
            .arg(bin("jservo"))
            .args(args)
            .env("JSERVO_OWNER", domain::uid().to_string())
            .env_remove("JSERVO_DOMAIN")
            .current_dir("/");
        cmd.output().unwrap()
    }
}

impl Drop for TestUsers {
    fn drop(&mut self) {
        for u in &self.users {
            let _ = Command::new("userdel").arg(u).output();
        }
        let _ = Command::new("groupdel").arg(&self.group).output();
    }
}

/// `--group`: its members read the status (and command, with `--group-may-command`) through
/// the daemon's operators' socket; a user outside it reaches nothing, and the shared memory
/// stays the owner's alone.
#[test]
fn operators_in_the_group_read_and_command_and_no_one_else_does() {
    let users = match TestUsers::make(&format!("jsv{}", std::process::id())) {
        Ok(u) => u,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    let (member, outsider) = (users.users[0].as_str(), users.users[1].as_str());
    let o = users.jservo(member, &["--version"]);
    if !o.status.success() {
        println!(
            "skipped: the test's users cannot run jservo: {}",
            stderr(&o)
        );
        return;
    }
    let r = robot("ops");
    let dir = scratch("ops");
    let start = |extra: &[&str]| {
        let mut args = vec![
            "up",
            "--robot",
            &r,
            "--run-dir",
            dir.to_str().unwrap(),
            "--no-rt",
            "--group",
            &users.group,
        ];
        args.extend(extra);
        let o = run("jservo", &args, "");
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    };
    start(&[]);
    // The member reads the status, and may not command.
    let o = users.jservo(member, &["status", "--json", "--robot", &r]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stdout(&o).contains("\"running\""), "{}", stdout(&o));
    let o = users.jservo(member, &["goto", "0.3", "0", "0.5", "--robot", &r]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("status only"), "{}", stderr(&o));
    // The outsider reaches nothing, and can neither read nor remove the shared memory.
    for args in [
        &["status", "--robot", &r][..],
        &["goto", "0.3", "0", "0.5", "--robot", &r],
    ] {
        let o = users.jservo(outsider, args);
        assert_eq!(code(&o), 1, "{}", stderr(&o));
        assert!(stderr(&o).contains("permission denied"), "{}", stderr(&o));
    }
    let d = domain::domain(&Names::new(&r).unwrap()).unwrap();
    let files = d.shm_files();
    assert!(files.len() >= 10, "{files:?}");
    for who in [member, outsider] {
        for f in &files {
            let o = Command::new("setpriv")
                .args([&format!("--reuid={who}"), "--regid=users", "--init-groups"])
                .args(["sh", "-c", "cat \"$0\" > /dev/null || exit 1; rm -f \"$0\""])
                .arg(f)
                .output()
                .unwrap();
            assert!(!o.status.success(), "{who} read {}", f.display());
            assert!(f.exists(), "{who} removed {}", f.display());
        }
    }
    let o = run(
        "jservo",
        &["down", "--robot", &r, "--run-dir", dir.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));

    // With --group-may-command the member commands, but never makes the daemon write a file.
    start(&["--group-may-command"]);
    let o = users.jservo(member, &["goto", "0.3", "0", "0.5", "--robot", &r]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stdout(&o).contains("accepted"), "{}", stdout(&o));
    for args in [
        &["stats", "--hgrm-dir", "/tmp", "--robot", &r][..],
        &[
            "record",
            "/tmp/jservo-ops-test.mcap",
            "--duration",
            "1",
            "--robot",
            &r,
        ],
    ] {
        let o = users.jservo(member, args);
        assert_eq!(code(&o), 1, "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("may not make the daemon write"),
            "{}",
            stderr(&o)
        );
    }
    let o = users.jservo(outsider, &["status", "--robot", &r]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    // Without a daemon, the member is told so (exit 3).
    let o = run(
        "jservo",
        &["down", "--robot", &r, "--run-dir", dir.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = users.jservo(member, &["status", "--robot", &r]);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
}
