//! The shipped Dockerfile and compose file (`deploy/docker/`) on this machine's Docker
//! engine: the image built from the Dockerfile unchanged, one coordinator and three workers
//! brought up on the compose file's private network, a seeded study run through a killed
//! worker, a worker cut off from the network for longer than a lease (the other paused
//! meanwhile), and the coordinator's container restarted; the study ends on the front of an
//! uninterrupted run with every evaluation recorded once. No registry is reachable here, so
//! the base image the Dockerfile names is made first from Debian's packages (debootstrap,
//! then `docker import`), unless the engine has it. Everything the test created
//! (containers, network, volume, images) is removed at the end, and checked to be gone.

use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use brachyfit_common::benchmark::Kind;
use brachyfit_tests::docker::{BASE, docker, make_base, repository};
use brachyfit_tests::{
    Remote, Scratch, assert_each_evaluation_once, binary, bits, checked, free_port, parse_front, reference_front,
};

const BUDGET: u64 = 20_000;
const SEED: u64 = 13;
const LEASE_MS: u64 = 3_000;

/// What one test brought up, torn down on drop if the test did not get to it.
struct Deployment {
    project: String,
    image: String,
    port: u16,
    /// Whether the base image was made here (and so is removed here).
    made_base: bool,
    down: bool,
}

impl Deployment {
    fn compose(&self, args: &[&str]) -> Output {
        Command::new("docker-compose")
            .args(["-p", &self.project, "-f"])
            .arg(repository().join("deploy/docker/compose.yaml"))
            .args(args)
            .env("BRACHYFIT_IMAGE", &self.image)
            .env("BRACHYFIT_PORT", self.port.to_string())
            .env("BRACHYFIT_LEASE_TIMEOUT_MS", LEASE_MS.to_string())
            .stdin(Stdio::null())
            .output()
            .expect("running docker-compose")
    }

    fn containers(&self, service: &str) -> Vec<String> {
        let ids = checked(self.compose(&["ps", "-q", service]), "docker-compose ps");
        ids.lines().map(str::to_string).collect()
    }

    /// Everything of the compose project's still known to the engine.
    fn leftovers(&self) -> Vec<String> {
        let label = format!("label=com.docker.compose.project={}", self.project);
        let mut left = Vec::new();
        for kind in [["ps", "-a"], ["network", "ls"], ["volume", "ls"]] {
            let out = docker(&[kind[0], kind[1], "-q", "--filter", &label]);
            left.extend(String::from_utf8_lossy(&out.stdout).lines().map(|l| format!("{} {l}", kind[0])));
        }
        for image in [Some(self.image.as_str()), self.made_base.then_some(BASE)].into_iter().flatten() {
            if docker(&["image", "inspect", image]).status.success() {
                left.push(format!("image {image}"));
            }
        }
        left
    }

    fn tear_down(&mut self) {
        if self.down {
            return;
        }
        self.down = true;
        let _ = self.compose(&["down", "--volumes", "--remove-orphans", "--timeout", "10"]);
        let _ = docker(&["rmi", "--force", &self.image]);
        if self.made_base {
            let _ = docker(&["rmi", BASE]);
        }
    }
}

impl Drop for Deployment {
    fn drop(&mut self) {
        self.tear_down();
    }
}

#[test]
fn compose_with_a_worker_killed_one_partitioned_and_the_coordinator_restarted_gives_the_same_front() {
    checked(docker(&["info", "--format", "{{.ServerVersion}}"]), "the Docker engine is not reachable");
    let scratch = Scratch::new("docker");
    let project = format!("brachyfit-test-{}", std::process::id());
    let mut deployment = Deployment {
        image: format!("{project}:latest"),
        project,
        port: free_port(),
        made_base: make_base(&scratch),
        down: false,
    };

    // The context holds the binaries this test was built with; the Dockerfile is the
    // shipped one, its binaries' folder named by its BIN argument.
    let context = scratch.path("context");
    std::fs::create_dir_all(context.join("bin")).unwrap();
    for name in ["brachyfit", "brachyfit-worker"] {
        std::fs::copy(binary(name), context.join("bin").join(name)).unwrap();
    }
    let dockerfile = repository().join("deploy/docker/Dockerfile");
    let build = Command::new("docker")
        .arg("build")
        .arg("-f")
        .arg(&dockerfile)
        .args(["--build-arg", "BIN=bin", "-t", &deployment.image])
        .arg(&context)
        .output()
        .expect("docker build");
    checked(build, "docker build of deploy/docker/Dockerfile");

    checked(deployment.compose(&["up", "-d", "--no-build", "--scale", "worker=3"]), "docker-compose up");
    let coordinator = deployment.containers("coordinator").pop().expect("the coordinator's container");
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let health = docker(&["inspect", "--format", "{{.State.Health.Status}}", &coordinator]);
        if String::from_utf8_lossy(&health.stdout).trim() == "healthy" {
            break;
        }
        assert!(Instant::now() < until, "the coordinator's health check did not pass");
        std::thread::sleep(Duration::from_millis(250));
    }
    // The token, copied out of the volume as a user does, for the host's commands.
    let token = scratch.path("token");
    std::fs::write(&token, checked(docker(&["exec", &coordinator, "cat", "/var/lib/brachyfit/token"]), "token"))
        .unwrap();
    let remote = Remote { url: format!("http://127.0.0.1:{}", deployment.port), token, ca_args: vec![] };
    remote.submit_zdt1(BUDGET, SEED);

    let workers = deployment.containers("worker");
    assert_eq!(workers.len(), 3, "three workers: {workers:?}");
    let network = checked(
        docker(&[
            "network",
            "ls",
            "-q",
            "--filter",
            &format!("label=com.docker.compose.project={}", deployment.project),
        ]),
        "docker network ls",
    );

    let seen = remote.wait_progress(BUDGET / 5, Duration::from_secs(120));
    assert!(seen < BUDGET / 2, "a worker killed mid-run (saw {seen} of {BUDGET})");
    checked(docker(&["kill", &workers[0]]), "docker kill");

    let seen = remote.wait_progress(2 * BUDGET / 5, Duration::from_secs(120));
    assert!(seen < 3 * BUDGET / 5, "a worker cut off mid-run (saw {seen} of {BUDGET})");
    // The one other live worker is frozen for as long, so that the run cannot end during
    // the partition however fast its evaluations go (one worker alone once did the last
    // 12,000 in it).
    checked(docker(&["pause", &workers[2]]), "docker pause");
    checked(docker(&["network", "disconnect", &network, &workers[1]]), "docker network disconnect");
    // Longer than a lease: both workers' leases expire, their tasks go out again to whoever
    // asks (or at once as backups of a generation's last tasks), and whatever either sends
    // once it is back is checked against leases it no longer holds.
    std::thread::sleep(Duration::from_millis(3 * LEASE_MS));
    checked(docker(&["network", "connect", &network, &workers[1]]), "docker network connect");
    checked(docker(&["unpause", &workers[2]]), "docker unpause");

    let seen = remote.wait_progress(3 * BUDGET / 5, Duration::from_secs(120));
    assert!(seen < BUDGET, "the coordinator restarted mid-run (saw {seen} of {BUDGET})");
    checked(deployment.compose(&["restart", "--timeout", "10", "coordinator"]), "docker-compose restart");

    remote.wait_finished(Duration::from_secs(300));
    for w in &workers[1..] {
        let running = checked(docker(&["inspect", "--format", "{{.State.Running}}", w]), "docker inspect");
        assert_eq!(running, "true", "worker {w} outlived the partition and the coordinator's restart");
    }
    let export = |what: &str| -> String {
        let out = format!("/tmp/{what}.csv");
        checked(
            docker(&[
                "exec",
                &coordinator,
                "brachyfit",
                "export",
                "--db",
                "/var/lib/brachyfit/brachyfit.db",
                "--run",
                "1",
                "--what",
                what,
                "--out",
                &out,
            ]),
            "export",
        );
        checked(docker(&["exec", &coordinator, "cat", &out]), "reading the export")
    };
    let got = parse_front(&export("front"));
    let want = reference_front(Kind::Zdt1, 10, BUDGET, SEED);
    assert!(!want.is_empty());
    assert_eq!(bits(&got), bits(&want), "front differs from the uninterrupted run");
    assert_each_evaluation_once(&export("evaluations"), BUDGET);

    deployment.tear_down();
    let left = deployment.leftovers();
    assert!(left.is_empty(), "left behind: {left:?}");
}
