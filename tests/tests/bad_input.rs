//! Malformed commands and values end with a clear error and a non-zero exit, and leave
//! the database as it was (or never create it).

use brachyfit_tests::{Daemon, Scratch, run};

fn fails_with(args: &[&str], expect: &str) {
    let out = run("brachyfit", args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(stderr.contains(expect), "{args:?}: expected `{expect}` in:\n{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn bad_values_create_no_database() {
    let scratch = Scratch::new("bad-input");
    let db = scratch.path("never.db");
    let db = db.to_str().unwrap();
    fails_with(&["run", "--budget", "0", "--db", db], "budget");
    fails_with(&["run", "--dims", "1", "--db", db], "at least 2 variables");
    fails_with(&["run", "--problem", "zdt7", "--db", db], "unknown problem");
    fails_with(&["run", "--workers", "0", "--db", db], "workers");
    fails_with(&["export", "--db", db, "--run", "1", "--what", "front", "--out", "x.csv"], "does not exist");
    fails_with(&["serve", "--listen", "not-an-address", "--db", db], "invalid value");
    fails_with(&["serve", "--lease-timeout-ms", "5", "--db", db], "lease-timeout-ms");
    fails_with(&["serve", "--lease-timeout-ms", "299", "--db", db], "300..=86400000");
    fails_with(&["serve", "--heartbeat-ms", "99", "--db", db], "100..=86400000");
    fails_with(&["serve", "--lease-timeout-ms", "4294967396", "--db", db], "lease-timeout-ms");
    fails_with(
        &["serve", "--lease-timeout-ms", "30000", "--heartbeat-ms", "60000", "--db", db],
        "--heartbeat-ms 60000 must be shorter than --lease-timeout-ms 30000",
    );
    let missing = scratch.path("missing.scene");
    let missing = missing.to_str().unwrap();
    fails_with(&["run", "--scene", missing, "--db", db], "missing.scene");
    fails_with(&["run", "--scene", missing, "--problem", "zdt1", "--db", db], "cannot be used with");
    // Refused before the built-in phantom is written to the working directory.
    fails_with(&["run", "--timeout=-1", "--db", db], "--timeout: a number of seconds that must be positive");
    fails_with(&["run", "--timeout", "1e20", "--db", db], "at most 604800 (a week), got 100000000000000000000");
    fails_with(&["run", "--dims", "18446744073709551615", "--db", db], "at most 1000 variables");
    let cache = scratch.path("never.cache");
    fails_with(&["run", "--problem", "zdt1", "--db", cache.to_str().unwrap()], "name the store otherwise");
    assert!(!cache.exists() && !scratch.path("never.cache.token").exists(), "nothing was written");
    assert!(!std::path::Path::new("brachyfit-phantom").exists());
    let out = scratch.path("sim");
    let out = out.to_str().unwrap();
    fails_with(&["simulate", "--scene", missing, "--out", out], "missing.scene");
    fails_with(&["simulate", "--scene", missing, "--out", out, "--params", "force_x"], "NAME=VALUE");
    fails_with(&["simulate", "--scene", missing, "--out", out, "--params", "force_x=inf"], "finite number");
    fails_with(
        &["simulate", "--scene", missing, "--out", out, "--params", "force_x=1,force_x=2"],
        "`force_x` is given twice",
    );
    fails_with(
        &["prepare", "--case", missing, "--out", out, "--resolution", "9"],
        "--resolution: resolution 9 is outside",
    );
    fails_with(&["bench", "accuracy", "--out", out, "--resolutions", "0.1"], "--resolutions: 0.1 is outside");
    fails_with(&["bench", "accuracy", "--out", out, "--tolerances", "2"], "--tolerances: 2 is not in (0, 1)");
    fails_with(&["bench", "accuracy", "--out", out, "--case", "patient9"], "no built-in phantom `patient9`");
    fails_with(
        &["bench", "sim", "--scale", "1e9"],
        "--scale: every multiple of the study's mesh must be from 0.05 to 16",
    );
    fails_with(&["bench", "sim", "--scale", "1,0.01"], "got 0.01");
    fails_with(&["bench", "optimizer", "--threads", "0"], "'--threads <THREADS>': 0 is not in 1..=256");
    fails_with(&["simulate", "--scene", missing, "--out", out, "--threads", "257"], "257 is not in 1..=256");
    fails_with(&["report", "--db", db, "--out", out], "does not exist");
    fails_with(&["report", "--db", db, "--out", out, "--solution", "1-2"], "RUN-GENERATION-INDEX");
    fails_with(&["report", "--db", db, "--out", out, "--allow-failed"], "--solution <SOLUTION>");
    // A reader given an empty file says so, and leaves it empty rather than making a store of it.
    let empty = scratch.path("empty.db");
    std::fs::write(&empty, b"").unwrap();
    let empty_str = empty.to_str().unwrap();
    fails_with(&["report", "--db", empty_str, "--out", out], "is empty: it is not a brachyfit store");
    fails_with(&["export", "--db", empty_str, "--run", "1", "--what", "front", "--out", "x.csv"], "is empty");
    assert_eq!(std::fs::metadata(&empty).unwrap().len(), 0);
    assert!(!std::path::Path::new(out).exists(), "no output folder was created");
    assert!(!std::path::Path::new(db).exists(), "no database was created");
    assert!(!std::path::Path::new("x.csv").exists());
}

/// The operator's commands check the address and CA file before dialling, as workers do
/// (`brachyfit_proto::endpoint`), and name the flag; port 9 is never dialled.
#[test]
fn a_mistaken_coordinator_address_or_ca_file_is_named_by_its_flag() {
    let scratch = Scratch::new("bad-address");
    let no_certificate = scratch.path("no-certificate.pem");
    std::fs::write(&no_certificate, b"not a certificate\n").unwrap();
    let no_certificate = no_certificate.to_str().unwrap();
    let token = scratch.path("token");
    std::fs::write(&token, b"a-token-of-twenty-chars\n").unwrap();
    let token = token.to_str().unwrap();
    fails_with(&["health", "--coordinator", "127.0.0.1:9"], "--coordinator 127.0.0.1:9: the address needs its scheme");
    fails_with(&["health", "--coordinator", "https://127.0.0.1:9"], "an https:// address needs --ca-file");
    fails_with(
        &["health", "--coordinator", "https://127.0.0.1:9", "--ca-file", no_certificate],
        "--ca-file: holds no PEM certificate",
    );
    fails_with(
        &["status", "--coordinator", "http://127.0.0.1:9", "--token-file", token, "--ca-file", no_certificate],
        "--ca-file is given, so the address should be https://",
    );
    fails_with(
        &["status", "--coordinator", "https://127.0.0.1:9", "--token-file", token, "--ca-file", "missing.pem"],
        "--ca-file: reading missing.pem",
    );
}

#[test]
fn bad_requests_leave_the_database_as_it_was() {
    let scratch = Scratch::new("bad-requests");
    let mut d = Daemon::start(&scratch.0, 1_000);
    let ok = d.cli(&["study", "submit", "--problem", "zdt2", "--dims", "4", "--budget", "100", "--seeds", "3"]);
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    let status_before = String::from_utf8(d.cli(&["status"]).stdout).unwrap();

    for (args, expect) in [
        (vec!["study", "submit", "--problem", "zdt2", "--dims", "4", "--seeds", "1,1"], "seeds must be distinct"),
        (vec!["study", "submit", "--problem", "zdt2", "--dims", "4", "--seeds", "x"], "invalid value"),
        (vec!["study", "submit", "--problem", "zdt2", "--dims", "0", "--seeds", "1"], "at least 2 variables"),
    ] {
        let out = d.cli(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(stderr.contains(expect), "{args:?}: {stderr}");
    }
    // A token file that does not hold the token is refused by the daemon.
    let wrong = scratch.path("wrong.token");
    std::fs::write(&wrong, "0123456789abcdef0123456789abcdef\n").unwrap();
    let out = run("brachyfit", &["status", "--coordinator", &d.url(), "--token-file", wrong.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bearer token"));

    let status_after = String::from_utf8(d.cli(&["status"]).stdout).unwrap();
    assert_eq!(status_before, status_after, "nothing was added");
    let out = run(
        "brachyfit",
        &[
            "export",
            "--db",
            d.db.to_str().unwrap(),
            "--run",
            "7",
            "--what",
            "front",
            "--out",
            scratch.path("f.csv").to_str().unwrap(),
        ],
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no run 7"));
    assert!(!scratch.path("f.csv").exists());
    // An export that cannot be put in place leaves nothing behind.
    let folder = scratch.path("a-folder");
    std::fs::create_dir(&folder).unwrap();
    let db = d.db.to_str().unwrap();
    let out =
        run("brachyfit", &["export", "--db", db, "--run", "1", "--what", "front", "--out", folder.to_str().unwrap()]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("a-folder: could not write"));
    let left: Vec<_> = std::fs::read_dir(&scratch.0).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(
        !left.iter().any(|n| n.to_string_lossy().contains("partial") || n.to_string_lossy().ends_with(".tmp")),
        "{left:?}"
    );
    // A report is of placements; a benchmark study's store has none to show.
    let report = scratch.path("report");
    let out = run("brachyfit", &["report", "--db", d.db.to_str().unwrap(), "--out", report.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no applicator-placement runs"));
    assert!(!report.exists());

    // A resume typed with another seed starts a new run, and says which runs it could have
    // resumed instead.
    d.kill();
    let args = ["run", "--problem", "zdt2", "--dims", "4", "--budget", "100", "--seed", "4", "--workers", "1"];
    let out = run("brachyfit", &[&args[..], &["--db", d.db.to_str().unwrap()]].concat());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("starting run 2 in")
            && stderr.contains("unfinished runs of this problem: run 1 (--seed 3 --budget 100)"),
        "{stderr}"
    );
}

/// A run whose local workers all exit (here each fails to make its cache, whose path a
/// file holds) ends with an error that says so, instead of waiting for ever; the store
/// keeps the run for a resume.
#[test]
fn a_run_whose_workers_all_exit_ends() {
    let scratch = Scratch::new("workers-exit");
    let db = scratch.path("w.db");
    std::fs::write(scratch.path("w.cache"), b"a file, not a folder").unwrap();
    let mut child = std::process::Command::new(brachyfit_tests::binary("brachyfit"))
        .args(["run", "--problem", "zdt1", "--budget", "40", "--db", db.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(180);
    while child.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > deadline {
            child.kill().unwrap();
            panic!("`brachyfit run` still waits three minutes after its workers exited");
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("creating problem cache"), "the workers' own errors are shown: {stderr}");
    assert!(stderr.contains("local worker local0 exited") && stderr.contains("local worker local1 exited"), "{stderr}");
    assert!(stderr.contains("every local worker exited before the run finished"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    std::fs::remove_file(scratch.path("w.cache")).unwrap();
    let again = run("brachyfit", &["run", "--problem", "zdt1", "--budget", "40", "--db", db.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success() && stderr.contains("resuming run 1 from"), "{stderr}");
}
