//! A seeded run survives a coordinator killed with SIGKILL at random moments, and workers
//! killed and replaced: the final front equals, bit for bit, that of an uninterrupted run,
//! and every task has exactly one accepted result.

use std::time::Duration;

use brachyfit_common::benchmark::Kind;
use brachyfit_common::hypervolume::hypervolume_2d;
use brachyfit_tests::{Daemon, Lcg, Scratch, Worker, bits, checked, parse_front, reference_front};

const BUDGET: u64 = 20_000;
const SEED: u64 = 7;

fn check_result(scratch: &Scratch, d: &Daemon) {
    let got = parse_front(&d.export("front", &scratch.0));
    let want = reference_front(Kind::Zdt1, 10, BUDGET, SEED);
    assert!(!want.is_empty());
    assert_eq!(bits(&got), bits(&want), "front differs from the uninterrupted run");

    // `brachyfit status` measures the same front (the run is finished, so no generation is
    // open): its hypervolume below (1.1, 1.1).
    let status = checked(d.cli(&["status"]), "status");
    let row: Vec<&str> = status.lines().nth(1).expect("a run's row").split_whitespace().collect();
    let points: Vec<[f64; 2]> = got.iter().map(|&(a, b)| [a, b]).collect();
    assert_eq!(row[6], format!("{:.4}", hypervolume_2d(&points, [1.1, 1.1])), "{status}");

    brachyfit_tests::assert_each_evaluation_once(&d.export("evaluations", &scratch.0), BUDGET);
}

#[test]
fn coordinator_killed_three_times_gives_the_same_front() {
    let scratch = Scratch::new("crash");
    let mut d = Daemon::start(&scratch.0, 2_000);
    d.remote().submit_zdt1(BUDGET, SEED);
    let cache = scratch.path("cache");
    let _workers: Vec<Worker> = (0..3).map(|i| Worker::start(&d, &cache, &format!("w{i}"))).collect();
    let mut rng = Lcg(2026);
    for k in 0..3 {
        // Somewhere in the second, third and fourth fifth of the run.
        let at = BUDGET * (k + 1) / 5 + rng.below(BUDGET / 10);
        let seen = d.wait_progress(at, Duration::from_secs(120));
        assert!(seen < BUDGET, "killed mid-run (saw {seen} of {BUDGET})");
        d.kill();
        std::thread::sleep(Duration::from_millis(rng.below(300)));
        d.restart();
    }
    d.wait_finished(Duration::from_secs(300));
    check_result(&scratch, &d);
}

#[test]
fn a_third_of_the_workers_killed_and_replaced_gives_the_same_front() {
    let scratch = Scratch::new("workers");
    let d = Daemon::start(&scratch.0, 1_000);
    d.remote().submit_zdt1(BUDGET, SEED);
    let cache = scratch.path("cache");
    let mut workers: Vec<Worker> = (0..3).map(|i| Worker::start(&d, &cache, &format!("w{i}"))).collect();
    let mut rng = Lcg(7);
    for round in 0..3 {
        let at = BUDGET * (round + 1) / 5 + rng.below(BUDGET / 10);
        let seen = d.wait_progress(at, Duration::from_secs(120));
        assert!(seen < BUDGET, "killed mid-run (saw {seen} of {BUDGET})");
        let victim = workers.remove(rng.below(workers.len() as u64) as usize);
        victim.kill();
        workers.push(Worker::start(&d, &cache, &format!("replacement{round}")));
    }
    d.wait_finished(Duration::from_secs(300));
    check_result(&scratch, &d);
}
