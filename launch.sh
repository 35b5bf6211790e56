#!/usr/bin/env bash
# Run a task on the simulated arm: builds the release binaries if needed, then starts
# recorder, hal-sim, servo, kinematics and planner, and writes the report to runs/<id>/.
#   ./launch.sh                 the prototype writing "ZJU" in real time
#   ./launch.sh --lockstep      the same, deterministic and as fast as the machine allows
#   ./launch.sh --help          every option
# Exit codes: 0 done, 2 bad config, 3 trajectory refused, 4 a process failed,
#             5 faults (watchdog trips), 6 domain in use by a live run, 130 interrupted.
set -euo pipefail
cd "$(dirname "$0")"
cargo build --release --quiet --bins
exec target/release/cdhrm-launch "$@"
