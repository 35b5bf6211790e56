#!/usr/bin/env bash
# Run a task on the simulated arm: builds the release binaries if needed, then starts
# recorder, hal-sim, servo, kinematics and planner, and writes the report to runs/<id>/.
#   ./launch.sh                 the prototype writing "ZJU" in real time
#   ./launch.sh --lockstep      the same, deterministic and as fast as the machine allows
#   ./launch.sh --help          every option
# Exit codes (cdhrm_shared::Exit): 0 done, 2 bad config or option, 3 trajectory refused,
#   4 a process failed, 5 faults (watchdog trip or safe stop), 6 domain in use by a live run,
#   7 done after a process was restarted, 8 the run log could not be written,
#   130 interrupted.
set -euo pipefail
cd "$(dirname "$0")"
cargo build --release --quiet --bins
exec target/release/cdhrm-launch "$@"
