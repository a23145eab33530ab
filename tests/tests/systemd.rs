//! The shipped systemd unit (`deploy/systemd/brachyfit-coordinator.service`): systemd's own
//! checker finds nothing to say about it, and its `ExecStart` command line, run as the
//! unit would run it (its variables at their defaults, the state directory in a scratch
//! folder), serves, answers the health check, and stops cleanly on the unit's
//! `KillSignal`. This machine's systemd is not its init, so the unit is not started by
//! systemd itself.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use brachyfit_tests::{Scratch, binary, free_port, run};

const UNIT: &str = include_str!("../../deploy/systemd/brachyfit-coordinator.service");

fn setting<'a>(key: &str) -> &'a str {
    UNIT.lines().find_map(|l| l.strip_prefix(key)).unwrap_or_else(|| panic!("the unit has no {key}"))
}

#[test]
fn the_unit_verifies_and_its_command_serves_and_stops_on_sigterm() {
    let scratch = Scratch::new("systemd");
    let brachyfit = binary("brachyfit");
    let unit = scratch.path("brachyfit-coordinator.service");
    std::fs::write(&unit, UNIT.replace("/usr/local/bin/brachyfit", brachyfit.to_str().unwrap())).unwrap();
    let verify = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit)
        .output()
        .expect("systemd-analyze is not installed (Debian's systemd; scripts/test installs it)");
    let said = String::from_utf8_lossy(&verify.stderr).to_string() + &String::from_utf8_lossy(&verify.stdout);
    assert!(verify.status.success() && said.trim().is_empty(), "systemd-analyze verify:\n{said}");

    assert_eq!(setting("KillSignal="), "SIGTERM");
    assert_eq!(setting("StateDirectory="), "brachyfit");
    let listen = format!("127.0.0.1:{}", free_port());
    let state = scratch.path("state");
    std::fs::create_dir_all(&state).unwrap();
    let command = setting("ExecStart=")
        .replace("${BRACHYFIT_LISTEN}", &listen)
        .replace("$BRACHYFIT_ARGS", "")
        .replace("/var/lib/brachyfit", state.to_str().unwrap())
        .replace("/usr/local/bin/brachyfit", brachyfit.to_str().unwrap());
    let words: Vec<&str> = command.split_whitespace().collect();
    let mut daemon = Command::new(words[0]).args(&words[1..]).stderr(Stdio::null()).spawn().expect("ExecStart");

    let url = format!("http://{listen}");
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        let health = run("brachyfit", &["health", "--coordinator", &url]);
        if health.status.success() {
            assert_eq!(String::from_utf8_lossy(&health.stdout).trim(), "serving");
            break;
        }
        assert!(
            Instant::now() < until,
            "the unit's command did not serve: {}",
            String::from_utf8_lossy(&health.stderr)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let token = state.join("token");
    assert!(state.join("brachyfit.db").exists() && token.exists(), "database and token in the state directory");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&token).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "the token is readable by its owner only");
    }
    let status = run("brachyfit", &["status", "--coordinator", &url, "--token-file", token.to_str().unwrap()]);
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));

    let kill = Command::new("kill").args(["-TERM", &daemon.id().to_string()]).status().expect("kill");
    assert!(kill.success());
    let until = Instant::now() + Duration::from_secs(30);
    let exit = loop {
        if let Some(exit) = daemon.try_wait().expect("waiting for the daemon") {
            break exit;
        }
        assert!(Instant::now() < until, "the daemon did not stop on SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(exit.success(), "a SIGTERM stop is a clean exit for Restart=on-failure: {exit:?}");
    assert!(Path::new(&state).join("brachyfit.db").exists());
}
