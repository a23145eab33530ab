//! The external-command evaluator: a long-running child process of any language speaking
//! JSON lines on stdin/stdout (`docs/protocol.md`). One request per line,
//! `{"id": N, "params": [..]}`; one answer per line, `{"id": N, "objectives": [..],
//! "violation": V}` or `{"id": N, "error": ".."}`. A child that dies or answers garbage
//! fails that task with the reason; one that hangs past the timeout has stopped it, which
//! the coordinator hands out again (`Unscored::WallClock`). Either way the child is started
//! afresh for the next one.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use serde::Deserialize;

use crate::evaluator::{Evaluated, Evaluator};
use brachyfit_common::outcome::Unscored;

pub struct External {
    command: Vec<String>,
    objectives: usize,
    timeout: Duration,
    /// Allowed beyond `timeout` for a fresh child's first answer.
    startup: Duration,
    state: Mutex<State>,
}

#[derive(Default)]
struct State {
    child: Option<Running>,
    next_id: u64,
}

struct Running {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<String>,
    /// No answer yet: the next one includes the child's start.
    fresh: bool,
}

#[derive(Deserialize)]
struct Answer {
    id: u64,
    #[serde(default)]
    objectives: Option<Vec<f64>>,
    #[serde(default)]
    violation: Option<f64>,
    #[serde(default)]
    error: Option<String>,
}

impl External {
    pub fn new(command: Vec<String>, objectives: usize, timeout: Duration, startup: Duration) -> Self {
        Self { command, objectives, timeout, startup, state: Mutex::new(State::default()) }
    }

    fn spawn(&self) -> Result<Running, String> {
        let mut child = Command::new(&self.command[0])
            .args(&self.command[1..])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("starting {:?}: {e}", self.command[0]))?;
        let stdin = child.stdin.take().ok_or("child has no stdin")?;
        let stdout = child.stdout.take().ok_or("child has no stdout")?;
        let (tx, lines) = channel();
        // A reader thread, so that a silent child cannot block us past the timeout.
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok(Running { child, stdin, lines, fresh: true })
    }
}

fn stop(mut running: Running) -> String {
    let _ = running.child.kill();
    match running.child.wait() {
        Ok(status) => status.to_string(),
        Err(e) => format!("unknown status ({e})"),
    }
}

impl Evaluator for External {
    fn evaluate(&self, params: &[f64]) -> Result<Evaluated, Unscored> {
        let mut state = self.state.lock().map_err(|_| "evaluator state poisoned".to_string())?;
        state.next_id += 1;
        let id = state.next_id;
        let mut running = match state.child.take() {
            Some(r) => r,
            None => self.spawn()?,
        };
        let request = serde_json::json!({ "id": id, "params": params });
        if writeln!(running.stdin, "{request}").and_then(|_| running.stdin.flush()).is_err() {
            let status = stop(running);
            return Err(format!("external command died before the request ({status})").into());
        }
        let limit = if running.fresh { self.timeout + self.startup } else { self.timeout };
        let deadline = Instant::now() + limit;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match running.lines.recv_timeout(left) {
                Ok(line) => {
                    let answer: Answer = match serde_json::from_str(&line) {
                        Ok(a) => a,
                        Err(e) => {
                            stop(running);
                            return Err(format!("external command answered a malformed line ({e}): {line:.200}").into());
                        }
                    };
                    if answer.id != id {
                        continue; // a stale answer to a request that timed out earlier
                    }
                    running.fresh = false;
                    state.child = Some(running);
                    if let Some(error) = answer.error {
                        return Err(error.into());
                    }
                    let objectives = answer.objectives.ok_or("answer has neither objectives nor error")?;
                    if objectives.len() != self.objectives {
                        return Err(format!("expected {} objectives, got {}", self.objectives, objectives.len()).into());
                    }
                    // Checked here, as a failure of the task: the coordinator would refuse
                    // such a result and hand the task out again, to the same answer. (JSON
                    // cannot hold a non-finite objective.)
                    let violation = answer.violation.unwrap_or(0.0);
                    if !(violation.is_finite() && violation >= 0.0) {
                        return Err(format!("answer's violation must be finite and >= 0, got {violation}").into());
                    }
                    return Ok(Evaluated { objectives, violation, details: None });
                }
                Err(RecvTimeoutError::Timeout) => {
                    stop(running);
                    return Err(Unscored::WallClock(format!("external command timed out after {limit:?}; restarted")));
                }
                Err(RecvTimeoutError::Disconnected) => {
                    let status = stop(running);
                    return Err(format!("external command exited ({status}); restarted").into());
                }
            }
        }
    }
}

impl Drop for External {
    fn drop(&mut self) {
        if let Ok(mut state) = self.state.lock()
            && let Some(r) = state.child.take()
        {
            stop(r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(script: &str, timeout_ms: u64) -> External {
        sh_starting(script, timeout_ms, 0)
    }

    fn sh_starting(script: &str, timeout_ms: u64, startup_ms: u64) -> External {
        let command = vec!["sh".into(), "-c".into(), script.into()];
        External::new(command, 2, Duration::from_millis(timeout_ms), Duration::from_millis(startup_ms))
    }

    #[test]
    fn answers_failures_and_restarts() {
        // Answers with the request id taken from the line (`"id": N` is its second field).
        let echo = r#"while read -r line; do id=$(echo "$line" | sed 's/.*"id":\([0-9]*\).*/\1/'); echo "{\"id\":$id,\"objectives\":[1.5,2.5],\"violation\":0.25}"; done"#;
        let e = sh(echo, 5_000);
        assert_eq!(
            e.evaluate(&[0.1]).unwrap(),
            Evaluated { objectives: vec![1.5, 2.5], violation: 0.25, details: None }
        );
        assert_eq!(e.evaluate(&[0.2]).unwrap().objectives, vec![1.5, 2.5]);

        let dies = sh("read -r line; exit 3", 5_000);
        let err = dies.evaluate(&[0.1]).unwrap_err().reason().to_string();
        assert!(err.contains("exited") && err.contains('3'), "{err}");
        assert!(
            dies.evaluate(&[0.1]).unwrap_err().reason().contains("exited"),
            "a fresh child is started and fails again"
        );

        let hangs = sh("read -r line; sleep 30", 200);
        let start = Instant::now();
        // A hang is the wall clock's, told apart from the failures, which are the child's.
        assert!(matches!(hangs.evaluate(&[0.1]).unwrap_err(), Unscored::WallClock(r) if r.contains("timed out")));
        assert!(start.elapsed() < Duration::from_secs(5));

        let garbage = sh("read -r line; echo not-json", 5_000);
        assert!(matches!(garbage.evaluate(&[0.1]).unwrap_err(), Unscored::Failed(r) if r.contains("malformed")));
        // Answers the coordinator would refuse are failures here, not retried for ever.
        for (answer, want) in [
            (r#"{"id":1,"objectives":[1.0,2.0],"violation":-1}"#, "violation must be finite and >= 0, got -1"),
            // JSON has no infinity; a number past a double's range is refused as malformed.
            (r#"{"id":1,"objectives":[1.0,1e999]}"#, "malformed line (number out of range"),
        ] {
            let bad = sh(&format!("read -r line; echo '{answer}'"), 5_000);
            assert!(matches!(bad.evaluate(&[0.1]).unwrap_err(), Unscored::Failed(r) if r.contains(want)), "{answer}");
        }

        let missing =
            External::new(vec!["/nonexistent/brachyfit-sim".into()], 2, Duration::from_secs(1), Duration::ZERO);
        assert!(missing.evaluate(&[0.1]).unwrap_err().reason().contains("starting"));
    }

    /// A child that takes longer to start than the limit is not stopped for it when the
    /// start-up allowance covers it; its later answers get the limit alone.
    #[test]
    fn a_fresh_childs_first_answer_is_allowed_its_start() {
        let echo = r#"while read -r line; do id=$(echo "$line" | sed 's/.*"id":\([0-9]*\).*/\1/'); echo "{\"id\":$id,\"objectives\":[1.0,2.0]}"; done"#;
        let slow_start = format!("sleep 0.6; {echo}");
        let stopped = sh_starting(&slow_start, 300, 0);
        assert!(matches!(stopped.evaluate(&[0.1]).unwrap_err(), Unscored::WallClock(_)), "no allowance: stopped");
        let allowed = sh_starting(&slow_start, 300, 3_000);
        assert_eq!(allowed.evaluate(&[0.1]).unwrap().objectives, vec![1.0, 2.0]);
        assert_eq!(allowed.evaluate(&[0.2]).unwrap().objectives, vec![1.0, 2.0]);
        let hangs_second =
            sh_starting(r#"read -r line; echo '{"id":1,"objectives":[1.0,2.0]}'; read -r line; sleep 30"#, 300, 3_000);
        assert_eq!(hangs_second.evaluate(&[0.1]).unwrap().objectives, vec![1.0, 2.0]);
        let start = Instant::now();
        assert!(matches!(hangs_second.evaluate(&[0.2]).unwrap_err(), Unscored::WallClock(r) if r.contains("300ms")));
        assert!(start.elapsed() < Duration::from_secs(2), "the second answer has the limit alone");
    }
}
