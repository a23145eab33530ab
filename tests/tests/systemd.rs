//! The shipped systemd unit (`deploy/systemd/`) under a real systemd: this machine's init is
//! not systemd, so systemd runs as the init of a container (the Dockerfile's Debian base
//! with Debian's systemd added). The unit and its sysusers file are installed as
//! docs/deploy.md says; systemd's checker finds nothing to say; the service starts as its
//! non-root user, keeps its state in the state directory, answers the health check, is
//! restarted after a SIGKILL (`Restart=on-failure`), and stops cleanly. The container, its
//! image and the base image (if made here) are removed at the end, and checked to be gone.

use std::time::{Duration, Instant};

use brachyfit_tests::docker::{BASE, docker, make_base, repository};
use brachyfit_tests::{Scratch, binary, checked};

const UNIT: &str = "brachyfit-coordinator.service";

/// The container and images one test made, removed on drop.
struct Machine {
    name: String,
    image: String,
    made_base: bool,
}

impl Machine {
    fn exec(&self, args: &[&str]) -> std::process::Output {
        let mut all = vec!["exec", self.name.as_str()];
        all.extend_from_slice(args);
        docker(&all)
    }

    fn sh(&self, script: &str) -> String {
        checked(self.exec(&["sh", "-c", script]), script)
    }

    fn property(&self, name: &str) -> String {
        self.sh(&format!("systemctl show --property {name} --value {UNIT}"))
    }

    fn wait_serving(&self, what: &str) {
        let until = Instant::now() + Duration::from_secs(60);
        while !self.exec(&["/usr/local/bin/brachyfit", "health"]).status.success() {
            let journal = self.exec(&["journalctl", "-u", UNIT, "--no-pager"]);
            assert!(
                Instant::now() < until,
                "{what}: not serving; journal:\n{}",
                String::from_utf8_lossy(&journal.stdout)
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn remove(&mut self) {
        let _ = docker(&["rm", "--force", &self.name]);
        let _ = docker(&["rmi", "--force", &self.image]);
        if self.made_base {
            let _ = docker(&["rmi", BASE]);
            self.made_base = false;
        }
    }
}

impl Drop for Machine {
    fn drop(&mut self) {
        self.remove();
    }
}

#[test]
fn the_unit_runs_under_systemd_as_its_user_restarts_on_failure_and_stops_cleanly() {
    checked(docker(&["info", "--format", "{{.ServerVersion}}"]), "the Docker engine is not reachable");
    let scratch = Scratch::new("systemd");
    let name = format!("brachyfit-test-systemd-{}", std::process::id());
    let mut machine = Machine { image: format!("{name}:latest"), name, made_base: make_base(&scratch) };

    let context = scratch.path("context");
    std::fs::create_dir_all(&context).unwrap();
    std::fs::write(
        context.join("Dockerfile"),
        format!(
            "FROM {BASE}\n\
             RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
             --no-install-recommends systemd systemd-sysv >/dev/null && rm -rf /var/lib/apt/lists/*\n\
             CMD [\"/lib/systemd/systemd\"]\n"
        ),
    )
    .unwrap();
    checked(
        docker(&["build", "-q", "-t", &machine.image, context.to_str().unwrap()]),
        "docker build of the systemd image",
    );
    checked(
        docker(&[
            "run",
            "--detach",
            "--name",
            &machine.name,
            "--tmpfs",
            "/run",
            "--tmpfs",
            "/run/lock",
            "--volume",
            "/sys/fs/cgroup:/sys/fs/cgroup:ro",
            &machine.image,
        ]),
        "docker run of systemd",
    );
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let state = machine.exec(&["systemctl", "is-system-running"]);
        let state = String::from_utf8_lossy(&state.stdout).trim().to_string();
        if state == "running" || state == "degraded" {
            break;
        }
        assert!(Instant::now() < until, "systemd did not come up: {state}");
        std::thread::sleep(Duration::from_millis(200));
    }

    // Installed as docs/deploy.md says.
    let deploy = repository().join("deploy/systemd");
    machine.sh("mkdir -p /etc/sysusers.d");
    for (from, to) in [
        (binary("brachyfit"), "/usr/local/bin/brachyfit".to_string()),
        (deploy.join(UNIT), format!("/etc/systemd/system/{UNIT}")),
        (deploy.join("brachyfit.sysusers"), "/etc/sysusers.d/brachyfit.conf".to_string()),
    ] {
        checked(docker(&["cp", from.to_str().unwrap(), &format!("{}:{to}", machine.name)]), "docker cp");
    }
    let said = machine.sh(&format!("systemd-analyze verify /etc/systemd/system/{UNIT} 2>&1"));
    assert!(said.is_empty(), "systemd-analyze verify:\n{said}");
    machine.sh(&format!("systemd-sysusers && systemctl daemon-reload && systemctl enable --now {UNIT}"));
    machine.wait_serving("started");

    let pid = machine.property("MainPID");
    let uid = machine.sh(&format!("awk '/^Uid:/ {{print $2}}' /proc/{pid}/status"));
    assert_eq!(uid, machine.sh("id -u brachyfit"), "runs as the unit's user");
    assert_ne!(uid, "0", "not as root");
    assert_eq!(machine.sh("stat -c '%a %U' /var/lib/brachyfit/token"), "600 brachyfit", "the token, private");
    assert_eq!(machine.sh("stat -c '%U' /var/lib/brachyfit/brachyfit.db"), "brachyfit");

    machine.sh(&format!("systemctl kill --signal=KILL {UNIT}"));
    let until = Instant::now() + Duration::from_secs(60);
    while machine.property("NRestarts") != "1" || machine.property("MainPID") == pid {
        assert!(Instant::now() < until, "not restarted after SIGKILL");
        std::thread::sleep(Duration::from_millis(200));
    }
    machine.wait_serving("restarted");

    machine.sh(&format!("systemctl stop {UNIT}"));
    assert_eq!(machine.property("ActiveState"), "inactive");
    assert_eq!(machine.property("Result"), "success", "a SIGTERM stop is a clean stop");
    assert_eq!(machine.property("ExecMainStatus"), "0");
    machine.sh("test -s /var/lib/brachyfit/brachyfit.db");

    let image = machine.image.clone();
    let made_base = machine.made_base;
    machine.remove();
    let mut left: Vec<String> = Vec::new();
    if docker(&["container", "inspect", &machine.name]).status.success() {
        left.push(machine.name.clone());
    }
    for i in [Some(image.as_str()), made_base.then_some(BASE)].into_iter().flatten() {
        if docker(&["image", "inspect", i]).status.success() {
            left.push(i.to_string());
        }
    }
    assert!(left.is_empty(), "left behind: {left:?}");
}
