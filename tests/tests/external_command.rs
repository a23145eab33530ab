//! A study whose evaluations run in an external child process speaking JSON lines: here
//! `brachyfit-worker evaluate` itself, so the front must equal the built-in evaluator's;
//! a child that crashes or hangs on some inputs fails those tasks with a reason while the
//! study completes; and one that hangs only once on an input leaves the run as it would
//! have been.

use std::time::Duration;

use brachyfit_common::benchmark::{Benchmark, Kind};
use brachyfit_tests::{Daemon, Scratch, Worker, binary, bits, checked, parse_front, reference_front};

fn definition(command: Vec<String>, dims: usize, timeout: f64) -> String {
    let params = Benchmark::new(Kind::Zdt1, dims).unwrap().space();
    let params: Vec<_> = params.into();
    serde_json::json!({
        "kind": "external",
        "command": command,
        "params": params,
        "objectives": 2,
        "timeout_seconds": timeout,
    })
    .to_string()
}

fn submit(d: &Daemon, scratch: &Scratch, def: &str, budget: u64) {
    let file = scratch.path("problem.json");
    std::fs::write(&file, def).unwrap();
    let out = d.cli(&[
        "study",
        "submit",
        "--definition",
        file.to_str().unwrap(),
        "--budget",
        &budget.to_string(),
        "--seeds",
        "3",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// A Python child that runs `each` (indented Python; `req` is the request) for every
/// request and then delegates it to the reference child, `brachyfit-worker evaluate`.
fn delegating_child(scratch: &Scratch, name: &str, dims: usize, each: &str) -> Vec<String> {
    let script = scratch.path(name);
    let child = binary("brachyfit-worker").display().to_string();
    std::fs::write(
        &script,
        format!(
            r#"import json, subprocess, sys, time
ref = subprocess.Popen([{child:?}, "evaluate", "--problem", "zdt1", "--dims", "{dims}"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
for line in sys.stdin:
    req = json.loads(line)
{each}
    ref.stdin.write(line)
    ref.stdin.flush()
    sys.stdout.write(ref.stdout.readline())
    sys.stdout.flush()
"#
        ),
    )
    .unwrap();
    vec!["python3".into(), script.display().to_string()]
}

#[test]
fn an_external_child_gives_the_built_in_front() {
    let scratch = Scratch::new("external");
    let d = Daemon::start(&scratch.0, 5_000);
    let child = binary("brachyfit-worker").display().to_string();
    let command = vec![child, "evaluate".into(), "--problem".into(), "zdt1".into(), "--dims".into(), "6".into()];
    submit(&d, &scratch, &definition(command, 6, 10.0), 800);
    let cache = scratch.path("cache");
    let _w: Vec<Worker> = (0..2).map(|i| Worker::start(&d, &cache, &format!("x{i}"))).collect();
    d.wait_finished(Duration::from_secs(120));
    let front = parse_front(&d.export("front", &scratch.0));
    assert_eq!(bits(&front), bits(&reference_front(Kind::Zdt1, 6, 800, 3)));
}

/// A problem of three objectives is optimised and exported with all three: the front and
/// every evaluation, one column per objective.
#[test]
fn three_objectives_are_exported_whole() {
    let scratch = Scratch::new("external-three");
    let d = Daemon::start(&scratch.0, 5_000);
    let script = scratch.path("three.py");
    std::fs::write(
        &script,
        r#"import json, sys
for line in sys.stdin:
    req = json.loads(line)
    x = req["params"]
    print(json.dumps({"id": req["id"], "objectives": [x[0], 1.0 - x[0] + x[1] ** 2, x[1] + x[2] ** 2]}), flush=True)
"#,
    )
    .unwrap();
    let mut def: serde_json::Value =
        serde_json::from_str(&definition(vec!["python3".into(), script.display().to_string()], 3, 10.0)).unwrap();
    def["objectives"] = 3.into();
    submit(&d, &scratch, &def.to_string(), 150);
    let _w = Worker::start(&d, &scratch.path("cache"), "three");
    d.wait_finished(Duration::from_secs(120));
    let front = d.export("front", &scratch.0);
    let mut lines = front.lines();
    assert_eq!(lines.next(), Some("f1,f2,f3"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert!(!rows.is_empty() && rows.iter().all(|r| r.len() == 3), "{front}");
    let evaluations = d.export("evaluations", &scratch.0);
    let header = evaluations.lines().next().unwrap();
    assert!(header.starts_with("run,generation,index,status,f1,f2,f3,violation,error,worker"), "{header}");
    let second = evaluations.lines().nth(1).unwrap();
    let f: Vec<f64> = second.split(',').skip(4).take(3).map(|v| v.parse().unwrap()).collect();
    assert_eq!(f.len(), 3, "{second}");
}

#[test]
fn a_crashing_or_hanging_child_fails_tasks_not_the_study() {
    let scratch = Scratch::new("external-faulty");
    let d = Daemon::start(&scratch.0, 5_000);
    // Crashes when x2 > 0.9, hangs when x3 > 0.95, otherwise evaluates ZDT1 by delegating
    // to the reference child.
    let each = "    if req[\"params\"][1] > 0.9:\n        sys.exit(5)\n    if req[\"params\"][2] > 0.95:\n        time.sleep(60)";
    let command = delegating_child(&scratch, "faulty.py", 4, each);
    // A restarted child's first answer includes its start (Python, and the reference child
    // it starts): under load that took more than 0.5 s, three times in a row, so tasks
    // that never hang were recorded as stopped.
    submit(&d, &scratch, &definition(command, 4, 1.5), 300);
    let cache = scratch.path("cache");
    let _w: Vec<Worker> = (0..2).map(|i| Worker::start(&d, &cache, &format!("f{i}"))).collect();
    d.wait_finished(Duration::from_secs(240));
    let text = d.export("evaluations", &scratch.0);
    let rows: Vec<&str> = text.lines().skip(1).collect();
    assert_eq!(rows.len(), 300);
    let failed: Vec<&&str> = rows.iter().filter(|r| r.contains(",failed,")).collect();
    assert!(failed.iter().any(|r| r.contains("exited")), "a crash is recorded with its reason");
    assert!(
        failed.iter().any(|r| r.contains("timed out") && r.contains("stopped by the wall clock 3 times")),
        "a hang is recorded with its reason once it has been handed out three times"
    );
    assert!(rows.iter().filter(|r| r.contains(",ok,")).count() > 200, "the restarted child keeps serving");
}

/// A hang is the machine's (here: the first attempt of each task with x3 > 0.9, on
/// whichever worker), so the task is handed out again, and the run is the one it would
/// have been without it: no failure recorded, the built-in front bit for bit.
#[test]
fn a_task_stopped_by_the_wall_clock_goes_out_again_and_the_run_is_unchanged() {
    let scratch = Scratch::new("external-stopped");
    let mut d = Daemon::start_logged(&scratch.0, 5_000);
    let marks = scratch.path("marks");
    std::fs::create_dir(&marks).unwrap();
    let each = format!(
        "    import hashlib, os\n    mark = os.path.join({marks:?}, hashlib.sha1(repr(req[\"params\"]).encode()).hexdigest())\n    if req[\"params\"][2] > 0.9 and not os.path.exists(mark):\n        open(mark, \"w\").close()\n        time.sleep(60)",
        marks = marks.display().to_string()
    );
    let command = delegating_child(&scratch, "once.py", 4, &each);
    // Well above a restarted child's start under load, which is not the hang tested here.
    submit(&d, &scratch, &definition(command, 4, 2.0), 300);
    let cache = scratch.path("cache");
    let _w: Vec<Worker> = (0..2).map(|i| Worker::start(&d, &cache, &format!("o{i}"))).collect();
    d.wait_finished(Duration::from_secs(240));
    let stops = std::fs::read_dir(&marks).unwrap().count();
    assert!(stops > 0, "no task hung: the test tests nothing");
    let log = d.log_text();
    assert!(log.contains("handed out again (stop 1 of 3)"), "{log}");
    // Every stop is counted in status, and stored: a restarted coordinator still counts it.
    let logged = log.matches("handed out again (stop ").count() as u64;
    assert_eq!(stops_in_status(&d), logged, "{log}");
    d.kill();
    d.restart();
    assert_eq!(stops_in_status(&d), logged);
    let text = d.export("evaluations", &scratch.0);
    assert!(!text.contains(",failed,"), "a stop was recorded as a result:\n{text}");
    let front = parse_front(&d.export("front", &scratch.0));
    assert_eq!(bits(&front), bits(&reference_front(Kind::Zdt1, 4, 300, 3)));
}

/// Run 1's wall-clock stops, the last column of `brachyfit status`.
fn stops_in_status(d: &Daemon) -> u64 {
    let status = checked(d.cli(&["status"]), "status");
    let row = status.lines().nth(1).unwrap_or_else(|| panic!("no run in status:\n{status}"));
    row.split_whitespace().last().and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("{status}"))
}

/// Workers that lease several slow tasks at once keep every one of them alive while they
/// work through them: none expires and goes out again to be computed twice.
#[test]
fn a_batch_of_slow_tasks_is_held_until_each_is_done() {
    let scratch = Scratch::new("external-slow-batch");
    // Leases expire after 600 ms without a heartbeat; a batch of 4 takes 4 x 250 ms.
    let d = Daemon::start_logged(&scratch.0, 600);
    let command = delegating_child(&scratch, "slow.py", 4, "    time.sleep(0.25)");
    submit(&d, &scratch, &definition(command, 4, 10.0), 48);
    let cache = scratch.path("cache");
    let _w: Vec<Worker> = (0..2)
        .map(|i| Worker::start_with_args(&d, &cache, &format!("b{i}"), &d.token, &["--max-tasks", "4"]))
        .collect();
    d.wait_finished(Duration::from_secs(120));
    let log = d.log_text();
    assert!(!log.contains("leases expired"), "leased tasks expired while they waited their turn:\n{log}");
    let front = parse_front(&d.export("front", &scratch.0));
    assert_eq!(bits(&front), bits(&reference_front(Kind::Zdt1, 4, 48, 3)));
}
