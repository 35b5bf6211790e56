//! The runtime reports a neighbour's death: the solver and the recorder each say that
//! the planner died (its iceoryx2 node gone), besides the launcher's waitpid; and the
//! launcher's own account of it (injected, died, restarted) is in the run's record: the
//! log, and the MCAP's `/log` as the launcher's lines.

use cdhrm_runlog::log::Record;
use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch};

#[test]
fn a_dead_planner_is_reported_by_the_solver_and_the_recorder() {
    let dir = scratch("neighbours");
    // The short task in real time, the planner killed 1.5 s in: the neighbours have seen
    // it alive by then (they survey every 250 ms), and the run goes on for seconds after
    // it. (In lockstep the whole default task took 0.65 s of wall time on a quiet
    // machine: the kill could fall after the recorder's last survey.)
    let out = launch(&dir, "run", &["--text", "-", "--inject", "kill:planner@1500"]);
    assert_eq!(
        out.status.code().and_then(Exit::from_code),
        Some(Exit::Recovered),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for process in ["kinematics", "recorder"] {
        let log = std::fs::read_to_string(dir.join("run").join(format!("{process}.log"))).unwrap();
        assert!(log.contains("planner is dead (its node is gone)"), "{process}.log:\n{log}");
    }
    let run = dir.join("run");
    let notes: Vec<String> = cdhrm_runlog::run::read_run(&run)
        .unwrap()
        .records
        .into_iter()
        .filter_map(|r| match r {
            Record::Supervision { text, .. } => Some(text.into_owned()),
            _ => None,
        })
        .collect();
    for event in ["planner injected", "planner died", "planner restarted"] {
        assert!(notes.iter().any(|n| n.starts_with(event)), "no '{event}' in the log's supervision notes: {notes:?}");
    }
    let mut launcher_lines = Vec::new();
    cdhrm_runlog::mcap::for_each_message(&run.join("run.mcap"), |topic, _, data| {
        let line: serde_json::Value = serde_json::from_slice(data).unwrap_or_default();
        if topic == "/log" && line["name"] == "launcher" {
            launcher_lines.push(line["message"].as_str().unwrap_or_default().to_string());
        }
    })
    .unwrap();
    assert_eq!(launcher_lines, notes, "the MCAP's /log has the launcher's events as the log does");
}
