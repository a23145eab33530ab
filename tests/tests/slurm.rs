//! The shipped Slurm worker script (`deploy/slurm/brachyfit-worker.sbatch`) under real
//! Slurm daemons on this machine: munged, slurmctld and slurmd from Debian's packages
//! (`slurm-wlm`, `munge`; `scripts/test` installs them), a one-node cluster configured in
//! a scratch folder. The script is submitted with `sbatch` exactly as a user submits it;
//! one array task is cancelled mid-run and replaced, and the study still ends on the front
//! of an uninterrupted run, every evaluation recorded once.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use brachyfit_common::benchmark::Kind;
use brachyfit_tests::{
    Daemon, Scratch, assert_each_evaluation_once, binary, bits, checked, free_port, parse_front, reference_front,
};

const BUDGET: u64 = 20_000;
const SEED: u64 = 11;

/// A one-node Slurm cluster whose daemons this test started, stopped by process id.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    stopped: bool,
}

fn program(name: &str) -> PathBuf {
    for dir in ["/usr/sbin", "/usr/bin", "/sbin", "/bin"] {
        let p = Path::new(dir).join(name);
        if p.exists() {
            return p;
        }
    }
    panic!("{name} is not installed: the Slurm test needs Debian's slurm-wlm and munge (scripts/test installs them)");
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        let dir = dir.join("slurm");
        for sub in ["state", "spool", "log"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
        }
        let host = checked(Command::new("hostname").arg("-s").output().expect("hostname"), "hostname");
        let d = dir.display();
        // Four CPUs declared whatever the machine has (config_overrides), so that three
        // one-CPU tasks and a replacement run at once on a 2-core machine.
        let conf = format!(
            "ClusterName=brachyfit-test\n\
             SlurmctldHost={host}(127.0.0.1)\n\
             SlurmctldPort={ctld}\n\
             SlurmdPort={slurmd}\n\
             SlurmUser=root\n\
             SlurmdUser=root\n\
             AuthType=auth/munge\n\
             AuthInfo=socket={d}/munge.socket\n\
             CredType=cred/munge\n\
             StateSaveLocation={d}/state\n\
             SlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\n\
             SlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/log/slurmctld.log\n\
             SlurmdLogFile={d}/log/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\n\
             TaskPlugin=task/none\n\
             JobAcctGatherType=jobacct_gather/none\n\
             MpiDefault=none\n\
             ReturnToService=2\n\
             SchedulerType=sched/backfill\n\
             SelectType=select/cons_tres\n\
             SelectTypeParameters=CR_CPU\n\
             SlurmdParameters=config_overrides\n\
             KillWait=20\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs=4 State=UNKNOWN\n\
             PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            ctld = free_port(),
            slurmd = free_port(),
        );
        let conf_path = dir.join("slurm.conf");
        std::fs::write(&conf_path, conf).unwrap();
        let cluster = Cluster { dir: dir.clone(), conf: conf_path, stopped: false };
        let munged = Command::new(program("munged"))
            .arg(format!("--socket={d}/munge.socket"))
            .arg(format!("--pid-file={d}/munged.pid"))
            .arg(format!("--log-file={d}/log/munged.log"))
            .arg(format!("--seed-file={d}/munge.seed"))
            // munged refuses root without it; the test runs as root, as slurmd must.
            .arg("--force")
            .output()
            .expect("starting munged");
        checked(munged, "munged");
        for daemon in ["slurmctld", "slurmd"] {
            let out = Command::new(program(daemon)).arg("-f").arg(&cluster.conf).output().expect(daemon);
            checked(out, daemon);
        }
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            let state = cluster.slurm("sinfo", &["-h", "-o", "%t"]);
            if state.status.success() && String::from_utf8_lossy(&state.stdout).trim() == "idle" {
                return cluster;
            }
            assert!(Instant::now() < until, "the Slurm node did not come up:\n{}", cluster.logs());
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn slurm(&self, command: &str, args: &[&str]) -> Output {
        Command::new(program(command)).args(args).env("SLURM_CONF", &self.conf).output().expect(command)
    }

    fn logs(&self) -> String {
        ["slurmctld", "slurmd", "munged"]
            .iter()
            .map(|n| {
                let text = std::fs::read_to_string(self.dir.join(format!("log/{n}.log"))).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(15).collect();
                format!("--- {n}\n{}", tail.into_iter().rev().collect::<Vec<_>>().join("\n"))
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// `sbatch --parsable ARGS deploy/slurm/brachyfit-worker.sbatch` from `cwd`, as a user
    /// submits it, with the coordinator's address and token in the exported environment.
    fn submit_workers(&self, daemon: &Daemon, cwd: &Path, cache: &Path, array: &str) -> String {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm/brachyfit-worker.sbatch");
        let out = Command::new(program("sbatch"))
            .args(["--parsable", &format!("--array={array}")])
            .arg(script)
            // Passed on to `brachyfit-worker work`: a benchmark's evaluations take
            // microseconds, so round trips dominate unless a lease holds several.
            .args(["--max-tasks", "4"])
            .current_dir(cwd)
            .env("SLURM_CONF", &self.conf)
            .env("BRACHYFIT_COORDINATOR", daemon.url())
            .env("BRACHYFIT_TOKEN_FILE", &daemon.token)
            .env("BRACHYFIT_CACHE", cache)
            .env("BRACHYFIT_WORKER_BIN", binary("brachyfit-worker"))
            .env("RUST_LOG", "info")
            .output()
            .expect("sbatch");
        checked(out, "sbatch")
    }

    /// The states of a job's array tasks, by task id.
    fn task_states(&self, job: &str) -> Vec<(String, String)> {
        let out = self.slurm("squeue", &["-h", "-r", "-j", job, "-o", "%K %T"]);
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| l.split_once(' ').map(|(a, b)| (a.to_string(), b.to_string())))
            .collect()
    }

    fn wait_running(&self, job: &str, tasks: usize) {
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            let states = self.task_states(job);
            if states.iter().filter(|(_, s)| s == "RUNNING").count() == tasks {
                return;
            }
            assert!(Instant::now() < until, "job {job}'s tasks did not start: {states:?}\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn wait_gone(&self, job: &str) {
        let until = Instant::now() + Duration::from_secs(60);
        while !self.task_states(job).is_empty() {
            assert!(Instant::now() < until, "job {job} did not end: {:?}", self.task_states(job));
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Cluster {
    /// Ends the jobs, then stops the daemons this test started by their process ids;
    /// returns those still alive after 20 s.
    fn stop(&mut self) -> Vec<String> {
        // Jobs first, while slurmd can still end them.
        let _ = self.slurm("scancel", &["--full", "--user", "root"]);
        std::thread::sleep(Duration::from_secs(1));
        let mut alive = Vec::new();
        for daemon in ["slurmd", "slurmctld", "munged"] {
            let Ok(pid) = std::fs::read_to_string(self.dir.join(format!("{daemon}.pid"))) else { continue };
            let pid = pid.trim().to_string();
            let _ = Command::new("kill").arg(&pid).status();
            let until = Instant::now() + Duration::from_secs(20);
            while running(&pid) && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(100));
            }
            if running(&pid) {
                alive.push(format!("{daemon} ({pid})"));
            }
        }
        self.stopped = true;
        alive
    }
}

/// Whether `pid` is a live process (not gone, not a zombie awaiting its parent).
fn running(pid: &str) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| s.rsplit_once(')').map(|(_, rest)| !rest.trim_start().starts_with('Z')).unwrap_or(false))
        .unwrap_or(false)
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if !self.stopped {
            self.stop();
        }
    }
}

#[test]
fn a_job_array_with_a_task_cancelled_and_replaced_gives_the_same_front() {
    let scratch = Scratch::new("slurm");
    let mut cluster = Cluster::start(&scratch.0);
    let d = Daemon::start(&scratch.0, 2_000);
    d.remote().submit_zdt1(BUDGET, SEED);
    let cache = scratch.path("cache");
    let job = cluster.submit_workers(&d, &scratch.0, &cache, "0-2");
    cluster.wait_running(&job, 3);

    let seen = d.wait_progress(BUDGET / 4, Duration::from_secs(120));
    assert!(seen < BUDGET / 2, "cancelled mid-run (saw {seen} of {BUDGET})");
    checked(cluster.slurm("scancel", &[&format!("{job}_1")]), "scancel");
    let until = Instant::now() + Duration::from_secs(60);
    while cluster.task_states(&job).iter().any(|(t, _)| t == "1") {
        assert!(Instant::now() < until, "task 1 still listed: {:?}", cluster.task_states(&job));
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = std::fs::read_to_string(scratch.path(&format!("brachyfit-worker-{job}_1.log"))).unwrap_or_default();
    assert!(log.contains("stopped"), "the cancelled worker handed its leases back and stopped:\n{log}");
    let replacement = cluster.submit_workers(&d, &scratch.0, &cache, "1");
    cluster.wait_running(&replacement, 1);

    d.wait_finished(Duration::from_secs(300));
    let got = parse_front(&d.export("front", &scratch.0));
    let want = reference_front(Kind::Zdt1, 10, BUDGET, SEED);
    assert!(!want.is_empty());
    assert_eq!(bits(&got), bits(&want), "front differs from the uninterrupted run");
    assert_each_evaluation_once(&d.export("evaluations", &scratch.0), BUDGET);

    for j in [&job, &replacement] {
        checked(cluster.slurm("scancel", &[j.as_str()]), "scancel");
        cluster.wait_gone(j);
    }
    let alive = cluster.stop();
    assert!(alive.is_empty(), "daemons still running: {alive:?}");
}
