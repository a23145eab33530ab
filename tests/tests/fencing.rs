//! Who may lease and submit: a wrong token is refused on every call, another protocol
//! version, evaluator build or arithmetic at registration, a worker without the problem's
//! digest gets no task and cannot submit one, and a result arriving after its lease expired
//! is recorded at most once.

use std::time::Duration;

use brachyfit_proto::v1::work_client::WorkClient;
use brachyfit_proto::v1::*;
use brachyfit_tests::{Daemon, Scratch, Worker};
use tonic::transport::Channel;
use tonic::{Code, Request, Status};

type Auth = Box<dyn FnMut(Request<()>) -> Result<Request<()>, Status> + Send>;
type Client = WorkClient<tonic::service::interceptor::InterceptedService<Channel, Auth>>;

async fn client(d: &Daemon, token: &str) -> Client {
    let channel = Channel::from_shared(d.url()).unwrap().connect().await.unwrap();
    let header: tonic::metadata::MetadataValue<_> = format!("Bearer {token}").parse().unwrap();
    let auth: Auth = Box::new(move |mut r: Request<()>| {
        r.metadata_mut().insert("authorization", header.clone());
        Ok(r)
    });
    WorkClient::with_interceptor(channel, auth)
}

/// What a worker of this build on this machine sends, with the protocol version given.
fn register_request(version: u32) -> RegisterRequest {
    RegisterRequest {
        worker_name: "probe".into(),
        protocol_version: version,
        evaluator_version: brachyfit_case::EVALUATOR.into(),
        cores: 1,
        arithmetic: brachyfit_fem::arithmetic::fingerprint().into(),
    }
}

fn result_for(id: &str, t: &Task, f: [f64; 2]) -> SubmitRequest {
    SubmitRequest {
        worker_id: id.into(),
        lease_id: t.lease_id,
        run_id: t.run_id,
        generation: t.generation,
        index: t.index,
        objectives: f.to_vec(),
        violation: 0.0,
        error: String::new(),
        seconds: 0.0,
        problem: t.problem.clone(),
        details: String::new(),
        timed_out: false,
    }
}

/// Leases exactly one task of `digest`.
async fn lease_one(client: &mut Client, id: &str, digest: &str) -> Task {
    let request = LeaseRequest { worker_id: id.into(), problems: vec![digest.into()], max_tasks: 1, wait_ms: 1000 };
    let mut tasks = client.lease(request).await.unwrap().into_inner().tasks;
    assert_eq!(tasks.len(), 1);
    tasks.remove(0)
}

#[test]
fn leases_and_results_are_fenced() {
    let scratch = Scratch::new("fencing");
    let d = Daemon::start(&scratch.0, 400);
    let out = d.cli(&["study", "submit", "--problem", "zdt1", "--dims", "4", "--budget", "200", "--seeds", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let token = std::fs::read_to_string(&d.token).unwrap().trim().to_string();
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        // A wrong token: refused on every call.
        let mut bad = client(&d, "not-the-token-0123456789").await;
        assert_eq!(bad.register(register_request(1)).await.unwrap_err().code(), Code::Unauthenticated);
        let lease = LeaseRequest { worker_id: "x".into(), problems: vec![], max_tasks: 1, wait_ms: 0 };
        assert_eq!(bad.lease(lease).await.unwrap_err().code(), Code::Unauthenticated);
        let fake = Task {
            lease_id: 1,
            problem: String::new(),
            run_id: 1,
            generation: 0,
            index: 0,
            attempt: 1,
            params: vec![],
        };
        assert_eq!(bad.submit(result_for("x", &fake, [0.0, 0.0])).await.unwrap_err().code(), Code::Unauthenticated);

        // Another protocol version: refused with a message that says so.
        let mut good = client(&d, &token).await;
        let e = good.register(register_request(99)).await.unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition);
        assert!(e.message().contains("protocol version 99"), "{}", e.message());
        // Another build of the evaluator, or a machine that rounds otherwise: refused, naming
        // both sides.
        let other = RegisterRequest {
            evaluator_version: "0.1.0+0123456789abcdef".into(),
            ..register_request(brachyfit_proto::PROTOCOL_VERSION)
        };
        let e = good.register(other).await.unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition);
        assert!(e.message().contains("0.1.0+0123456789abcdef") && e.message().contains(brachyfit_case::EVALUATOR));
        let other = RegisterRequest {
            arithmetic: "0000000000000000".into(),
            ..register_request(brachyfit_proto::PROTOCOL_VERSION)
        };
        let e = good.register(other).await.unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition);
        assert!(e.message().contains("arithmetic 0000000000000000 refused"), "{}", e.message());
        assert!(e.message().contains(brachyfit_fem::arithmetic::fingerprint()), "{}", e.message());

        let reg = good.register(register_request(brachyfit_proto::PROTOCOL_VERSION)).await.unwrap().into_inner();
        let digest = reg.problems[0].clone();
        let id = reg.worker_id;

        // Holding another digest: no task, and the real one is named to fetch.
        let other = "0".repeat(64);
        let r = good
            .lease(LeaseRequest { worker_id: id.clone(), problems: vec![other.clone()], max_tasks: 4, wait_ms: 200 })
            .await
            .unwrap()
            .into_inner();
        assert!(r.tasks.is_empty());
        assert_eq!(r.other_problems, vec![digest.clone()]);

        // Lease one task, let the lease expire, lease it again.
        let first = lease_one(&mut good, &id, &digest).await;
        let hb =
            good.heartbeat(HeartbeatRequest { worker_id: id.clone(), lease_ids: vec![first.lease_id] }).await.unwrap();
        assert!(hb.into_inner().lost.is_empty());
        tokio::time::sleep(Duration::from_millis(700)).await;
        let lost = good
            .heartbeat(HeartbeatRequest { worker_id: id.clone(), lease_ids: vec![first.lease_id] })
            .await
            .unwrap()
            .into_inner()
            .lost;
        assert_eq!(lost, vec![first.lease_id], "an expired lease is reported lost");
        let second = lease_one(&mut good, &id, &digest).await;
        assert_eq!((second.generation, second.index), (first.generation, first.index), "the task went out again");
        assert_eq!(second.attempt, first.attempt + 1);

        // A result claiming another problem is refused.
        let mut wrong = result_for(&id, &second, [0.5, 0.5]);
        wrong.problem = other;
        let reply = good.submit(wrong).await.unwrap().into_inner();
        assert!(!reply.accepted && reply.reason.contains("problem"), "{reply:?}");
        // Results that break the contract are refused with a reason.
        let mut short = result_for(&id, &second, [0.5, 0.5]);
        short.objectives.pop();
        let reply = good.submit(short).await.unwrap().into_inner();
        assert!(!reply.accepted && reply.reason.contains("objectives"), "{reply:?}");
        let mut negative = result_for(&id, &second, [0.5, 0.5]);
        negative.violation = -1.0;
        assert!(!good.submit(negative).await.unwrap().into_inner().accepted);
        let mut garbled = result_for(&id, &second, [0.5, 0.5]);
        garbled.details = "{\"dice\": [0.9,".into();
        let reply = good.submit(garbled).await.unwrap().into_inner();
        assert!(!reply.accepted && reply.reason.contains("JSON object"), "{reply:?}");

        // The late result arrives first: it is the task's first result and is taken; the
        // live lease's result is then a duplicate, acknowledged but not recorded again.
        let late = good.submit(result_for(&id, &first, [0.25, 0.75])).await.unwrap().into_inner();
        assert!(late.accepted && late.reason.is_empty(), "{late:?}");
        let again = good.submit(result_for(&id, &second, [0.3, 0.7])).await.unwrap().into_inner();
        assert!(again.accepted && again.reason.contains("already"), "{again:?}");
    });

    // Exactly one row for that task, holding the first result.
    let text = d.export("evaluations", &scratch.0);
    let rows: Vec<&str> = text.lines().skip(1).collect();
    assert_eq!(rows.len(), 1, "{text}");
    assert!(rows[0].contains(",0.25,0.75,"), "{}", rows[0]);

    // A worker process with a wrong token gives up at once with a clear error.
    let wrong_token = scratch.path("wrong.token");
    std::fs::write(&wrong_token, "ffffffffffffffffffffffffffffffff\n").unwrap();
    let cache = scratch.path("cache");
    let mut w = Worker::start_with_token(&d, &cache, "intruder", &wrong_token);
    let status = w.0.wait().unwrap();
    assert!(!status.success());
    let mut stderr = String::new();
    std::io::Read::read_to_string(w.0.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(stderr.contains("token"), "{stderr}");
}

/// A worker on a CPU that rounds otherwise (QEMU's Nehalem: no FMA) stops before it
/// registers, saying what the CPU lacks, and is never counted among the coordinator's
/// workers.
#[cfg(target_arch = "x86_64")]
#[test]
fn a_worker_on_a_cpu_that_rounds_otherwise_never_registers() {
    let scratch = Scratch::new("nehalem-worker");
    let d = Daemon::start(&scratch.0, 1_000);
    let out = d.cli(&["study", "submit", "--problem", "zdt1", "--dims", "4", "--budget", "100", "--seeds", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let worker = std::process::Command::new("qemu-x86_64")
        .args(["-cpu", "Nehalem"])
        .arg(brachyfit_tests::binary("brachyfit-worker"))
        .args(["work", "--coordinator", &d.url(), "--give-up-after", "10", "--token-file"])
        .arg(&d.token)
        .arg("--cache")
        .arg(scratch.path("cache"))
        .output()
        .expect("qemu-x86_64 runs (Debian's qemu-user; scripts/test installs it)");
    let err = String::from_utf8_lossy(&worker.stderr);
    assert!(!worker.status.success() && err.contains("this CPU lacks AVX2 and FMA"), "{err}");
    let status = d.cli(&["status"]);
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(text.contains("workers 0 live leases 0"), "{text}");
}

/// The health service is the one call that needs no token (container engines and load
/// balancers probe it without the secret); it says nothing about runs.
#[test]
fn health_answers_without_the_token_and_a_dead_address_fails() {
    let scratch = Scratch::new("health");
    let mut d = Daemon::start(&scratch.0, 1_000);
    let out = brachyfit_tests::run("brachyfit", &["health", "--coordinator", &d.url()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "serving");
    let wrong = scratch.path("wrong.token");
    std::fs::write(&wrong, "not-the-token").unwrap();
    let status = brachyfit_tests::run(
        "brachyfit",
        &["status", "--coordinator", &d.url(), "--token-file", wrong.to_str().unwrap()],
    );
    assert!(!status.status.success(), "status with a wrong token is refused, health or not");
    d.kill();
    let out = brachyfit_tests::run("brachyfit", &["health", "--coordinator", &d.url()]);
    assert!(!out.status.success(), "a stopped coordinator is not healthy");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("error:") && err.contains(&d.url()), "{err}");
}
