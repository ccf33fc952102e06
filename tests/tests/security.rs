//! The shared-memory domain is the user's own: no file another user may write, nothing read
//! from the working directory, planted files refused with a clear error. The hostile-user parts
//! run as users the tests create (when they run as root, which CI does) and say why they
//! are skipped otherwise.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use jservo_tests::{bin, code, robot, run, run_env, scratch, stderr, stdout, Proc};
use jservo_wire::{domain, Names};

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

/// A user made for one test (no home, no login shell), removed when the test ends, however
/// it ends.
struct TestUser {
    name: String,
    uid: u32,
    gid: u32,
}

/// Runs `cmd`, which must succeed; its stdout, trimmed.
fn succeed(cmd: &mut Command) -> Result<String, String> {
    let o = cmd.output().map_err(|e| format!("{cmd:?}: {e}"))?;
    if o.status.success() {
        Ok(stdout(&o).trim().to_owned())
    } else {
        Err(format!("{cmd:?}: {}", stderr(&o)))
    }
}

impl TestUser {
    /// User `name` (in `group` too, if given); `Err` says why it cannot be made or cannot run
    /// the project's binaries here.
    fn make(name: &str, group: Option<&str>) -> Result<TestUser, String> {
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: cannot create users".into());
        }
        let mut add = Command::new("useradd");
        add.args(["-M", "-N", "-s", "/usr/sbin/nologin"]);
        if let Some(g) = group {
            add.args(["-G", g]);
        }
        succeed(add.arg(name))?;
        // Made: from here on, Drop removes it.
        let mut user = TestUser {
            name: name.to_owned(),
            uid: u32::MAX,
            gid: u32::MAX,
        };
        let id = |flag: &str| -> Result<u32, String> {
            succeed(Command::new("id").args([flag, name]))?
                .parse()
                .map_err(|e| format!("id {flag} {name}: {e}"))
        };
        user.uid = id("-u")?;
        user.gid = id("-g")?;
        succeed(user.cmd(bin("jservo")).arg("--version"))
            .map_err(|e| format!("user {name} cannot run jservo: {e}"))?;
        Ok(user)
    }

    /// `program` run as this user, with its groups, outside any `JSERVO_DOMAIN`.
    fn cmd(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("setpriv");
        c.args(self.setpriv())
            .arg(program)
            .env_remove("JSERVO_DOMAIN")
            .current_dir("/");
        c
    }

    /// The `setpriv` words that make a command run as this user.
    fn setpriv(&self) -> [String; 3] {
        [
            format!("--reuid={}", self.uid),
            format!("--regid={}", self.gid),
            "--init-groups".to_owned(),
        ]
    }
}

impl Drop for TestUser {
    fn drop(&mut self) {
        let _ = Command::new("userdel").arg(&self.name).output();
    }
}

/// A group made for one test, removed when it ends.
struct TestGroup(String);

impl TestGroup {
    fn make(name: &str) -> Result<TestGroup, String> {
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: cannot create groups".into());
        }
        succeed(Command::new("groupadd").arg(name))?;
        Ok(TestGroup(name.to_owned()))
    }
}

impl Drop for TestGroup {
    fn drop(&mut self) {
        let _ = Command::new("groupdel").arg(&self.0).output();
    }
}

/// A user or group name of this test process: `jsv<pid><tag>`.
fn user_name(tag: &str) -> String {
    format!("jsv{}{tag}", std::process::id())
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
        // A symlink's own mode is always 0777 and grants nothing; jservo makes none, and the
        // one another test plants as the faults file is refused where it is opened.
        if m.file_type().is_symlink() {
            continue;
        }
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

    match TestUser::make(&user_name("s"), None) {
        Err(why) => println!("skipped the other-user part: {why}"),
        Ok(other) => {
            // Another user can neither write the management segment (16 junk bytes in it used
            // to lock every jservo process out) nor reach the daemon.
            let mgmt = d
                .shm_files()
                .into_iter()
                .find(|f| f.to_string_lossy().ends_with(".global_mgmt"))
                .unwrap();
            let o = other
                .cmd("sh")
                .args([
                    "-c",
                    &format!("printf 0123456789abcdef > '{}'", mgmt.display()),
                ])
                .output()
                .unwrap();
            assert!(!o.status.success(), "another user wrote {}", mgmt.display());
            let o = other
                .cmd(bin("jservo"))
                .args(["status", "--robot", &r])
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
    if let Ok(other) = TestUser::make(&user_name("p"), None) {
        std::fs::write(&planted, b"0123456789abcdef").unwrap();
        std::os::unix::fs::chown(&planted, Some(other.uid), Some(other.gid)).unwrap();
        let o = run_env("jservo", &["status", "--robot", &r], "", &env);
        assert_eq!(code(&o), 1, "{}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("belongs to uid {}", other.uid)),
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

/// The daemon's fault records are appended without following a symlink: one planted where the
/// faults file goes cannot make an e-stop's record land in another file, and the daemon says it
/// could not write the record instead.
#[test]
fn a_symlink_planted_as_the_faults_file_is_not_written_through() {
    let live = jservo_tests::Live::new("fltlink");
    let d = domain::domain(&Names::new(&live.name).unwrap()).expect("the test's own domain");
    let precious = live.dir.join("precious");
    std::fs::write(&precious, "keep me\n").unwrap();
    let faults = d.faults_file();
    let _ = std::fs::remove_file(&faults);
    std::os::unix::fs::symlink(&precious, &faults).unwrap();
    /// Removes the planted link however the test ends: it lies beside every robot's domain.
    struct Unplant(PathBuf);
    impl Drop for Unplant {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }
    let _unplant = Unplant(faults.clone());
    live.up(&["--no-rt"]);
    let o = live.jservo(&["stop"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    jservo_tests::wait_until(
        "the daemon to say it cannot write the e-stop's record",
        || live.log("jservod").contains("cannot write"),
    );
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "keep me\n");
    assert!(std::fs::symlink_metadata(&faults)
        .unwrap()
        .file_type()
        .is_symlink());
    live.down();
}

/// The production setup `docs/security.md` recommends: not root, but the binary given
/// `cap_sys_nice,cap_ipc_lock` by `setcap`. As a user the test creates, daemon and plant get
/// SCHED_FIFO and locked memory with the capabilities, and warn once per refusal without them
/// (the fallback runs too).
#[test]
fn setcap_gives_a_normal_user_the_real_time_settings() {
    let user = match TestUser::make(&user_name("c"), None) {
        Ok(u) => u,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    if Command::new("setcap").arg("-v").output().is_err() {
        println!("skipped: no setcap on this machine (Debian package libcap2-bin)");
        return;
    }
    let dir = scratch("setcap");
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    let words = user.setpriv();
    let as_user: Vec<&str> = std::iter::once("setpriv")
        .chain(words.iter().map(String::as_str))
        .collect();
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
                &as_user,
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

/// `--group`: its members read the status (and command, with `--group-may-command`) through
/// the daemon's operators' socket; a user outside it reaches nothing, and the shared memory
/// stays the owner's alone.
#[test]
fn operators_in_the_group_read_and_command_and_no_one_else_does() {
    let made = TestGroup::make(&user_name("g")).and_then(|g| {
        let member = TestUser::make(&user_name("m"), Some(&g.0))?;
        let outsider = TestUser::make(&user_name("o"), None)?;
        Ok((g, member, outsider))
    });
    // (Dropped in reverse: the users, then the group.)
    let (group, member, outsider) = match made {
        Ok(m) => m,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    // `jservo ARGS` as `who`, addressing this test's user's robots.
    let as_ = |who: &TestUser, args: &[&str]| {
        who.cmd(bin("jservo"))
            .args(args)
            .env("JSERVO_OWNER", domain::uid().to_string())
            .output()
            .unwrap()
    };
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
            &group.0,
        ];
        args.extend(extra);
        let o = run("jservo", &args, "");
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    };
    start(&[]);
    // The member reads the status, and may not command.
    let o = as_(&member, &["status", "--json", "--robot", &r]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stdout(&o).contains("\"running\""), "{}", stdout(&o));
    let o = as_(&member, &["goto", "0.3", "0", "0.5", "--robot", &r]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("status only"), "{}", stderr(&o));
    // Starting or stopping is the owner's: refused at once, not a second robot.
    for args in [&["up", "--robot", &r][..], &["down", "--robot", &r]] {
        let o = as_(&member, args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("names another user"), "{}", stderr(&o));
    }
    // The outsider reaches nothing, and can neither read nor remove the shared memory.
    for args in [
        &["status", "--robot", &r][..],
        &["goto", "0.3", "0", "0.5", "--robot", &r],
    ] {
        let o = as_(&outsider, args);
        assert_eq!(code(&o), 1, "{}", stderr(&o));
        assert!(stderr(&o).contains("permission denied"), "{}", stderr(&o));
    }
    let d = domain::domain(&Names::new(&r).unwrap()).unwrap();
    let files = d.shm_files();
    assert!(files.len() >= 10, "{files:?}");
    for who in [&member, &outsider] {
        for f in &files {
            let o = who
                .cmd("sh")
                .args(["-c", "cat \"$0\" > /dev/null || exit 1; rm -f \"$0\""])
                .arg(f)
                .output()
                .unwrap();
            assert!(!o.status.success(), "{} read {}", who.name, f.display());
            assert!(f.exists(), "{} removed {}", who.name, f.display());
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
    let o = as_(&member, &["goto", "0.3", "0", "0.5", "--robot", &r]);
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
        let o = as_(&member, args);
        assert_eq!(code(&o), 1, "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("may not make the daemon write"),
            "{}",
            stderr(&o)
        );
    }
    let o = as_(&outsider, &["status", "--robot", &r]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    // Without a daemon, the member is told so (exit 3).
    let o = run(
        "jservo",
        &["down", "--robot", &r, "--run-dir", dir.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = as_(&member, &["status", "--robot", &r]);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
}

/// Whatever arrives on the operators' socket (junk, a short frame, a request of no known
/// kind, a peer that sends nothing) is answered or hung up on: the daemon runs on, its target
/// unchanged, and the next real request is served.
#[test]
fn garbage_on_the_operators_socket_changes_nothing() {
    use std::io::{Read, Write};
    use std::os::unix::net::UnixStream;
    // Our own primary group: no other user needed.
    let group = match Command::new("id").arg("-gn").output() {
        Ok(o) if o.status.success() => stdout(&o).trim().to_owned(),
        _ => {
            println!("skipped: `id -gn` does not name this user's group");
            return;
        }
    };
    let r = robot("opsjunk");
    let dir = scratch("opsjunk");
    let dir_s = dir.to_str().unwrap();
    let o = run(
        "jservo",
        &[
            "up",
            "--robot",
            &r,
            "--run-dir",
            dir_s,
            "--no-rt",
            "--group",
            &group,
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let status = |r: &str| {
        let o = run("jservo", &["status", "--json", "--robot", r], "");
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        serde_json::from_str::<serde_json::Value>(stdout(&o).trim()).unwrap()
    };
    let before = status(&r)["target"].clone();
    let path = jservo_wire::operators::socket_path(domain::uid(), &r).unwrap();
    let request_len = std::mem::size_of::<jservo_wire::control::ControlRequest>();
    let mut junk_request = vec![1u8];
    junk_request.extend((0..request_len).map(|i| (i * 7919 % 251) as u8));
    let frames: Vec<Vec<u8>> = vec![
        vec![],                                       // connect, send nothing, close
        vec![9, 1, 2, 3],                             // an unknown frame kind
        vec![1, 0, 0],                                // a request cut short
        junk_request,                                 // a request of no known kind, NaNs and all
        (0..5000).map(|i| (i % 256) as u8).collect(), // a flood of bytes
    ];
    for f in &frames {
        let mut s = UnixStream::connect(&path).unwrap();
        s.set_read_timeout(Some(std::time::Duration::from_secs(5)))
            .unwrap();
        let _ = s.write_all(f);
        let _ = s.shutdown(std::net::Shutdown::Write);
        let mut answer = Vec::new();
        let _ = s.read_to_end(&mut answer);
        if f.len() == 1 + request_len {
            // Answered, and refused.
            let resp = answer
                .get(..4)
                .map(|c| u32::from_ne_bytes(c.try_into().unwrap()));
            assert!(
                !answer.is_empty() && resp != Some(0),
                "a junk request was not refused: {answer:?}"
            );
        }
    }
    // The daemon runs on, nothing changed, and it answers a real request through the socket.
    let after = status(&r);
    assert_eq!(after["state"], "running", "{after}");
    assert_eq!(after["target"], before);
    let client = jservo_wire::operators::OperatorsClient::new(domain::uid(), &r).unwrap();
    let req = jservo_wire::control::ControlRequest::of(&jservo_wire::control::Request::Goto([
        0.2, 0.0, 0.6,
    ]))
    .unwrap();
    let resp = client.request(&req).unwrap();
    assert!(resp.accepted(), "{}", resp.message());
    assert!(client.status().unwrap().steps > 0);
    down(&r, &dir, &[]);
}

/// A flood of silent connections from other users, to the Foxglove port (an outsider) and to
/// the operators' socket (a read-only member, reconnecting whenever it is hung up on), at
/// once: the owner's `stop` and `release` are answered every time, the floods are refused and
/// counted in the status, and the live view serves a client again once the flood is over.
#[test]
fn no_flood_of_connections_blocks_the_owners_stop() {
    let made = TestGroup::make(&user_name("fg")).and_then(|g| {
        let member = TestUser::make(&user_name("fm"), Some(&g.0))?;
        let outsider = TestUser::make(&user_name("fo"), None)?;
        Ok((g, member, outsider))
    });
    let (group, member, outsider) = match made {
        Ok(m) => m,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    let live = jservo_tests::Live::new("flood");
    live.up(&["--no-rt", "--foxglove", "127.0.0.1:0", "--group", &group.0]);
    let log = live.log("jservod");
    let port = log
        .split("ws://127.0.0.1:")
        .nth(1)
        .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
        .unwrap_or_else(|| panic!("no port in {log}"))
        .to_owned();
    let socket = jservo_wire::operators::socket_path(domain::uid(), &live.name).unwrap();
    let hold = |who: &TestUser, args: &[&str]| {
        let p = Proc::spawn_with(
            &[
                &["setpriv"][..],
                &who.setpriv().each_ref().map(String::as_str),
            ]
            .concat(),
            "jservo-hold-connections",
            args,
        );
        p.expect("held ");
        p
    };
    let tcp = format!("127.0.0.1:{port}");
    let mut outsiders = hold(&outsider, &["tcp", &tcp, "2000"]);
    let mut members = hold(
        &member,
        &["unix", socket.to_str().unwrap(), "100", "--reconnect"],
    );
    for _ in 0..20 {
        for (verb, says) in [("stop", "stopped"), ("release", "released")] {
            let o = live.jservo(&[verb]);
            assert_eq!(code(&o), 0, "{verb} during the flood: {}", stderr(&o));
            assert!(stdout(&o).contains(says), "{}", stdout(&o));
        }
    }
    let st = live.status();
    let l = &st["listeners"];
    assert!(l["live"]["refused"].as_u64().unwrap() > 0, "{l}");
    assert!(l["live"]["open"].as_u64().unwrap() <= 16, "{l}");
    assert!(l["operators"]["refused"].as_u64().unwrap() > 0, "{l}");
    assert!(l["operators"]["open"].as_u64().unwrap() <= 32, "{l}");
    outsiders.kill9();
    members.kill9();
    // The live view is back: a client gets the channels advertised.
    let mut req =
        tungstenite::client::IntoClientRequest::into_client_request(format!("ws://{tcp}")).unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let mut advertised = false;
    jservo_tests::wait_until("the live view to serve a client after the flood", || {
        let Ok((mut ws, _)) = tungstenite::connect(req.clone()) else {
            return false;
        };
        for _ in 0..2 {
            if let Ok(m) = ws.read() {
                advertised |= m.to_text().is_ok_and(|t| t.contains("\"advertise\""));
            }
        }
        advertised
    });
    live.down();
}

/// Every file the programs write replaces a symlink planted at its name instead of writing
/// through it: `stats --hgrm-dir` (the daemon writes it, perhaps as root), `sim --out`, the
/// figures of `plot`, the daemon's `--summary-json`. The files the links pointed at keep
/// their contents.
#[test]
fn no_written_file_follows_a_planted_symlink() {
    let dir = scratch("nofollow-files");
    let victim = dir.join("victim");
    std::fs::write(&victim, "precious").unwrap();
    let plant_link = |name: &str| {
        let p = dir.join(name);
        std::os::unix::fs::symlink(&victim, &p).unwrap();
        p
    };
    let hgrm = dir.join("hgrm");
    std::fs::create_dir_all(&hgrm).unwrap();
    std::os::unix::fs::symlink(&victim, hgrm.join("wake.hgrm")).unwrap();
    let summary = plant_link("summary.json");
    let live = jservo_tests::Live::new("nofollow");
    live.up(&["--no-rt", "--summary-json", summary.to_str().unwrap()]);
    let o = live.jservo(&["stats", "--hgrm-dir", hgrm.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    live.down();
    let csv = plant_link("run.csv");
    let o = run(
        "jservo",
        &["sim", "--duration", "0.5", "--out", csv.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots).unwrap();
    std::os::unix::fs::symlink(&victim, plots.join("tip.png")).unwrap();
    let o = run(
        "jservo",
        &[
            "plot",
            csv.to_str().unwrap(),
            "--out",
            plots.to_str().unwrap(),
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    for written in [hgrm.join("wake.hgrm"), summary, csv, plots.join("tip.png")] {
        let m = std::fs::symlink_metadata(&written).unwrap();
        assert!(m.is_file() && m.len() > 0, "{}", written.display());
    }
}

/// Another user who creates `/tmp/jservo-<uid>` and `/tmp/jservo-ops-<uid>` of a user before
/// that user ever runs jservo does not keep them from starting a robot: the squatted names are
/// moved past (to `.1`), never used, and the robot starts, answers and stops as usual, with
/// its operators' socket too.
#[test]
fn a_squatted_base_directory_is_moved_past() {
    let made = TestUser::make(&user_name("sv"), None).and_then(|victim| {
        let squatter = TestUser::make(&user_name("ss"), None)?;
        Ok((victim, squatter))
    });
    let (victim, squatter) = match made {
        Ok(m) => m,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    if std::path::Path::new(&format!("/run/user/{}", victim.uid)).exists() {
        println!("skipped: the victim has /run/user, which nobody can squat");
        return;
    }
    let base = format!("/tmp/jservo-{}", victim.uid);
    let ops = format!("/tmp/jservo-ops-{}", victim.uid);
    struct Gone(Vec<String>);
    impl Drop for Gone {
        fn drop(&mut self) {
            for d in &self.0 {
                let _ = std::fs::remove_dir_all(d);
            }
        }
    }
    let _gone = Gone(vec![
        base.clone(),
        format!("{base}.1"),
        ops.clone(),
        format!("{ops}.1"),
    ]);
    // (A user of this uid made and removed by an earlier test may have left them.)
    for d in &_gone.0 {
        let _ = std::fs::remove_dir_all(d);
    }
    for d in [&base, &ops] {
        let o = squatter
            .cmd("mkdir")
            .args(["-m", "0777", d])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let group = succeed(Command::new("id").args(["-gn", &victim.name])).unwrap();
    let r = robot("squat");
    let as_victim = |args: &[&str]| victim.cmd(bin("jservo")).args(args).output().unwrap();
    let o = as_victim(&["up", "--robot", &r, "--no-rt", "--group", &group]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    let o = as_victim(&["status", "--robot", &r]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        std::path::Path::new(&format!("{base}.1")).is_dir(),
        "the robot lives past the squatted name"
    );
    let sock = jservo_wire::operators::socket_path(victim.uid, &r).unwrap();
    assert!(
        sock.starts_with(format!("{ops}.1")) && sock.exists(),
        "{}",
        sock.display()
    );
    let o = as_victim(&["down", "--robot", &r]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // Nothing of the victim's went into the squatted directories.
    for d in [&base, &ops] {
        assert_eq!(std::fs::read_dir(d).unwrap().count(), 0, "{d}");
    }
}
