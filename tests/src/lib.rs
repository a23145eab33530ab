//! Helpers for the cross-process tests: building and running the workspace's binaries,
//! a coordinator daemon that can be killed and restarted, worker processes, and the
//! reference front of an uninterrupted in-process run.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use brachyfit_common::benchmark::{Benchmark, Kind};
use brachyfit_coordinator::optimizer::Config;

/// The `target/<profile>` directory holding this test binary's sibling executables.
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>
    exe.parent().and_then(|p| p.parent()).expect("target directory").to_path_buf()
}

/// Builds (if needed) and returns the path of a workspace binary. Tests in this crate do
/// not depend on the binaries' crates as binaries, so cargo does not build them for us.
pub fn binary(name: &str) -> PathBuf {
    static BUILT: std::sync::OnceLock<()> = std::sync::OnceLock::new();
    BUILT.get_or_init(|| {
        // The whole workspace's binaries, once per test process, with dependency features
        // resolved as for `cargo test --workspace`, so that nothing is compiled twice:
        // `--bins` alone leaves out dev-dependencies' features (tokio's `test-util`, which
        // the worker's tests ask for), and every crate above tokio would be built again.
        // Naming the examples (one, built by `cargo test` already) is what makes cargo
        // resolve them in.
        let mut cmd = Command::new(env!("CARGO"));
        cmd.args(["build", "--quiet", "--workspace", "--bins", "--examples"]);
        // Cargo gives this test process its own package's variables (CARGO_PKG_NAME,
        // CARGO_MANIFEST_DIR, ...). Build scripts that watch them (ring's does) would see
        // them change from the outer `cargo test` and run again, rebuilding everything
        // above ring here (100 s of a clean run) and once more at the next `cargo test`.
        let package = ["CARGO_PKG_", "CARGO_MANIFEST_", "CARGO_CRATE_NAME", "CARGO_BIN_NAME", "CARGO_PRIMARY_PACKAGE"];
        for (key, _) in std::env::vars_os() {
            let key = key.to_string_lossy();
            if package.iter().any(|p| key.starts_with(p)) || key == "CARGO_TARGET_TMPDIR" || key == "OUT_DIR" {
                cmd.env_remove(&*key);
            }
        }
        if target_dir().ends_with("release") {
            cmd.arg("--release");
        }
        let status = cmd.current_dir(env!("CARGO_MANIFEST_DIR")).status().expect("running cargo build");
        assert!(status.success(), "building the workspace's binaries");
    });
    target_dir().join(name)
}

pub fn run(name: &str, args: &[&str]) -> Output {
    Command::new(binary(name)).args(args).output().expect("running binary")
}

/// A fresh scratch directory, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("brachyfit-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch directory");
        Self(dir)
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A free loopback port (bound and released; the daemon binds it next).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").expect("binding a port").local_addr().expect("address").port()
}

/// A coordinator daemon process on a fixed port, restartable on the same database.
pub struct Daemon {
    pub port: u16,
    pub db: PathBuf,
    pub token: PathBuf,
    lease_timeout_ms: u64,
    /// Certificate, key and the CA that verifies them, when serving TLS.
    tls: Option<(PathBuf, PathBuf, PathBuf)>,
    /// Where its log goes, appended across restarts (else the test's own stderr).
    log: Option<PathBuf>,
    child: Option<Child>,
}

impl Daemon {
    pub fn start(dir: &Path, lease_timeout_ms: u64) -> Self {
        Self::start_with(dir, lease_timeout_ms, None)
    }

    /// With `tls = Some((cert, key, ca))` the daemon serves TLS and clients verify it
    /// against `ca`.
    pub fn start_with(dir: &Path, lease_timeout_ms: u64, tls: Option<(PathBuf, PathBuf, PathBuf)>) -> Self {
        Self::launch(dir, lease_timeout_ms, tls, None)
    }

    /// `start` with the daemon's log (warnings and above) in `dir/daemon.log`.
    pub fn start_logged(dir: &Path, lease_timeout_ms: u64) -> Self {
        Self::launch(dir, lease_timeout_ms, None, Some(dir.join("daemon.log")))
    }

    fn launch(
        dir: &Path,
        lease_timeout_ms: u64,
        tls: Option<(PathBuf, PathBuf, PathBuf)>,
        log: Option<PathBuf>,
    ) -> Self {
        let mut d = Self {
            port: free_port(),
            db: dir.join("study.db"),
            token: dir.join("study.db.token"),
            lease_timeout_ms,
            tls,
            log,
            child: None,
        };
        d.restart();
        d
    }

    /// The daemon's log so far (empty unless started with `start_logged`).
    pub fn log_text(&self) -> String {
        self.log.as_ref().and_then(|l| std::fs::read_to_string(l).ok()).unwrap_or_default()
    }

    pub fn url(&self) -> String {
        let scheme = if self.tls.is_some() { "https" } else { "http" };
        format!("{scheme}://127.0.0.1:{}", self.port)
    }

    /// `--ca-file CA` when serving TLS.
    pub fn ca_args(&self) -> Vec<String> {
        self.tls.iter().flat_map(|(_, _, ca)| ["--ca-file".to_string(), ca.display().to_string()]).collect()
    }

    /// Starts the process and waits until it accepts connections.
    pub fn restart(&mut self) {
        assert!(self.child.is_none(), "already running");
        let mut cmd = Command::new(binary("brachyfit"));
        cmd.args(["serve", "--listen", &format!("127.0.0.1:{}", self.port), "--heartbeat-ms", "200"]);
        if let Some((cert, key, _)) = &self.tls {
            cmd.arg("--tls-cert").arg(cert).arg("--tls-key").arg(key);
        }
        cmd.arg("--db")
            .arg(&self.db)
            .args(["--lease-timeout-ms", &self.lease_timeout_ms.to_string()])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null());
        if let Some(log) = &self.log {
            let file =
                std::fs::OpenOptions::new().create(true).append(true).open(log).expect("opening the daemon's log");
            cmd.stderr(file);
        }
        let child = cmd.spawn().expect("starting brachyfit serve");
        self.child = Some(child);
        let until = Instant::now() + Duration::from_secs(30);
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(Instant::now() < until, "coordinator did not start listening");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL: no chance to flush or say goodbye.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            c.kill().expect("killing the coordinator");
            c.wait().expect("reaping the coordinator");
        }
    }

    /// What talks to it: its address, token and CA.
    pub fn remote(&self) -> Remote {
        Remote { url: self.url(), token: self.token.clone(), ca_args: self.ca_args() }
    }

    pub fn cli(&self, args: &[&str]) -> Output {
        self.remote().cli(args)
    }

    /// `brachyfit export` of run 1 into `dir`: the CSV's text.
    pub fn export(&self, what: &str, dir: &Path) -> String {
        let out_file = dir.join(format!("{what}.csv"));
        let out = run(
            "brachyfit",
            &[
                "export",
                "--db",
                self.db.to_str().unwrap(),
                "--run",
                "1",
                "--what",
                what,
                "--out",
                out_file.to_str().unwrap(),
            ],
        );
        assert!(out.status.success(), "export {what}: {}", String::from_utf8_lossy(&out.stderr));
        std::fs::read_to_string(&out_file).unwrap_or_else(|e| panic!("{}: {e}", out_file.display()))
    }

    pub fn progress(&self) -> Option<u64> {
        self.remote().progress()
    }

    pub fn wait_progress(&self, evaluations: u64, limit: Duration) -> u64 {
        self.remote().wait_progress(evaluations, limit)
    }

    pub fn wait_finished(&self, limit: Duration) {
        self.remote().wait_finished(limit)
    }
}

/// A coordinator as a client reaches it: wherever it runs (a process of the test's, a
/// container), the `brachyfit` commands that talk to it.
pub struct Remote {
    pub url: String,
    pub token: PathBuf,
    pub ca_args: Vec<String>,
}

impl Remote {
    /// `brachyfit study submit` of ZDT1 in 10 variables, one run of `budget` at `seed`: the
    /// seeded benchmark study whose front the cross-process tests compare.
    pub fn submit_zdt1(&self, budget: u64, seed: u64) {
        let args = [
            "study",
            "submit",
            "--problem",
            "zdt1",
            "--dims",
            "10",
            "--budget",
            &budget.to_string(),
            "--seeds",
            &seed.to_string(),
        ];
        checked(self.cli(&args), "study submit");
    }

    pub fn cli(&self, args: &[&str]) -> Output {
        let mut all: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        all.extend(["--coordinator".into(), self.url.clone(), "--token-file".into(), self.token.display().to_string()]);
        all.extend(self.ca_args.iter().cloned());
        let refs: Vec<&str> = all.iter().map(String::as_str).collect();
        run("brachyfit", &refs)
    }

    /// Evaluations recorded so far over all runs, from `brachyfit status` (`None` while the
    /// coordinator does not answer).
    pub fn progress(&self) -> Option<u64> {
        let out = self.cli(&["status"]);
        if !out.status.success() {
            return None;
        }
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        Some(
            text.lines()
                .skip(1)
                .filter(|l| !l.starts_with("workers"))
                .filter_map(|l| l.split_whitespace().nth(4)?.split('/').next()?.parse::<u64>().ok())
                .sum(),
        )
    }

    /// Waits until at least `evaluations` are recorded; returns the count seen.
    pub fn wait_progress(&self, evaluations: u64, limit: Duration) -> u64 {
        let until = Instant::now() + limit;
        loop {
            if let Some(p) = self.progress().filter(|p| *p >= evaluations) {
                return p;
            }
            assert!(Instant::now() < until, "no progress to {evaluations} evaluations in time");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Polls `brachyfit status` until every run is finished.
    pub fn wait_finished(&self, limit: Duration) {
        let until = Instant::now() + limit;
        loop {
            let out = self.cli(&["status"]);
            let text = String::from_utf8_lossy(&out.stdout).to_string();
            let runs: Vec<&str> = text.lines().skip(1).filter(|l| !l.starts_with("workers")).collect();
            if out.status.success() && !runs.is_empty() && runs.iter().all(|l| l.contains("true")) {
                return;
            }
            assert!(Instant::now() < until, "runs did not finish in time; last status:\n{text}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A `brachyfit-worker work` process, killed on drop.
pub struct Worker(pub Child);

impl Worker {
    pub fn start(daemon: &Daemon, cache: &Path, name: &str) -> Self {
        Self::start_with_token(daemon, cache, name, &daemon.token)
    }

    pub fn start_with_token(daemon: &Daemon, cache: &Path, name: &str, token: &Path) -> Self {
        Self::start_with_args(daemon, cache, name, token, &[])
    }

    /// With further `brachyfit-worker work` arguments.
    pub fn start_with_args(daemon: &Daemon, cache: &Path, name: &str, token: &Path, args: &[&str]) -> Self {
        let child = Command::new(binary("brachyfit-worker"))
            .args(["work", "--coordinator", &daemon.url(), "--name", name, "--give-up-after", "120"])
            .args(args)
            .args(daemon.ca_args())
            .arg("--token-file")
            .arg(token)
            .arg("--cache")
            .arg(cache)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("starting a worker");
        Self(child)
    }

    pub fn kill(mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The final front of an uninterrupted in-process run, sorted as `export` writes it.
pub fn reference_front(kind: Kind, dims: usize, budget: u64, seed: u64) -> Vec<(f64, f64)> {
    let problem = Benchmark::new(kind, dims).expect("benchmark");
    let config = Config { budget, ..Config::default() };
    let (_, front) = brachyfit_coordinator::bench::optimizer::optimise(&problem, config, seed).expect("reference run");
    front.into_iter().map(|p| (p[0], p[1])).collect()
}

/// Parses an `f1,f2` CSV.
pub fn parse_front(text: &str) -> Vec<(f64, f64)> {
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("f1,f2"));
    lines
        .map(|l| {
            let (a, b) = l.split_once(',').expect("two columns");
            (a.parse().expect("f1"), b.parse().expect("f2"))
        })
        .collect()
}

/// A command's standard output, trimmed; the command's failure, with its output, fails
/// the test.
pub fn checked(out: Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what}: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// Checks an `export --what evaluations` CSV: `budget` rows, no (generation, index) twice,
/// so no evaluation was lost or counted twice.
pub fn assert_each_evaluation_once(csv: &str, budget: u64) {
    let mut keys: Vec<(u64, u64)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            (c[1].parse().expect("generation"), c[2].parse().expect("index"))
        })
        .collect();
    assert_eq!(keys.len() as u64, budget, "every evaluation of the budget recorded once");
    keys.sort();
    keys.dedup();
    assert_eq!(keys.len() as u64, budget, "no (generation, index) recorded twice");
}

/// Bit patterns, so that equality means bit-identical.
pub fn bits(front: &[(f64, f64)]) -> Vec<(u64, u64)> {
    front.iter().map(|(a, b)| (a.to_bits(), b.to_bits())).collect()
}

/// A small deterministic generator for "random" moments, so a failure can be replayed.
pub struct Lcg(pub u64);

impl Lcg {
    pub fn below(&mut self, n: u64) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 33) % n
    }
}

/// The Docker engine as the deployment tests use it, and the base image the shipped
/// Dockerfile names, made from Debian's packages where no registry is reachable.
pub mod docker {
    use super::{Scratch, checked};
    use std::path::{Path, PathBuf};
    use std::process::{Command, Output, Stdio};

    /// The image `deploy/docker/Dockerfile` starts from.
    pub const BASE: &str = "debian:bookworm-slim";

    pub fn repository() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("repository root").to_path_buf()
    }

    pub fn docker(args: &[&str]) -> Output {
        Command::new("docker").args(args).stdin(Stdio::null()).output().expect("running docker")
    }

    /// The Dockerfile's base, from Debian's packages: a minimal root made by debootstrap and
    /// imported under the name the Dockerfile gives. Returns whether it was made here (and so
    /// is the caller's to remove). The root's tar is kept in the temporary folder, so that
    /// the next test needing the image imports it instead of downloading it again.
    pub fn make_base(scratch: &Scratch) -> bool {
        if docker(&["image", "inspect", BASE]).status.success() {
            return false;
        }
        let cache = std::env::temp_dir().join("brachyfit-debootstrap-bookworm-minbase.tar");
        if !cache.exists() {
            let root = scratch.path("base-root");
            let out = Command::new("debootstrap")
                .args(["--variant=minbase", "bookworm"])
                .arg(&root)
                .arg("http://deb.debian.org/debian")
                .output()
                .expect("debootstrap is not installed (Debian's debootstrap; scripts/test installs it)");
            checked(out, "debootstrap");
            let partial = scratch.path("base-root.tar");
            let tar = Command::new("tar").arg("-C").arg(&root).arg("-cf").arg(&partial).arg(".").output().expect("tar");
            checked(tar, "tar of the base root");
            std::fs::rename(&partial, &cache)
                .or_else(|_| std::fs::copy(&partial, &cache).map(|_| ()))
                .expect("caching the base root");
        }
        let import = Command::new("docker")
            .args(["import", "-", BASE])
            .stdin(std::fs::File::open(&cache).expect("the base root's tar"))
            .output()
            .expect("docker import");
        checked(import, "docker import");
        true
    }
}
