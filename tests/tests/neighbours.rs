//! The runtime reports a neighbour's death: the solver and the recorder each say that
//! the planner died (its iceoryx2 node gone), besides the launcher's waitpid.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch};

#[test]
fn a_dead_planner_is_reported_by_the_solver_and_the_recorder() {
    let dir = scratch("neighbours");
    // The default task, killed a fifth of the way: the neighbours have seen the planner
    // alive by then (they survey every 250 ms), and the run goes on long enough after it
    // for the next survey.
    let out = launch(&dir, "run", &["--lockstep", "--inject", "kill:planner@3000"]);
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
}
