#!/usr/bin/env bash
# Run a task on the simulated arm: builds the release binaries it needs, then starts
# recorder, hal-sim, servo, kinematics and planner, and writes the report to runs/<id>/.
#   ./launch.sh                 the prototype writing "ZJU" in real time
#   ./launch.sh --lockstep      the same, deterministic and as fast as the machine allows
#   ./launch.sh --two-hosts [--lockstep]
#                               the same run split as across two hosts on this machine:
#                               the base controller's part (runs/<id>-base) and the
#                               operator's (runs/<id>, with the report), each in its own
#                               shared-memory domain, joined only by cdhrm-bridge over
#                               Zenoh on loopback port $CDHRM_LINK_PORT (default 7447)
#   ./launch.sh --hal ethercat [--lockstep]
#                               the same run over real EtherCAT frames: the simulated
#                               arm behind emulated EPOS4 drives on a veth pair into a
#                               network namespace (root), driven by the EtherCAT master
#   ./launch.sh --hal ethercat:eth1 [--scan]
#                               real drives on eth1 (--scan: list and check the bus,
#                               enable nothing)
#   ./launch.sh --help          every option
# Exit codes (cdhrm_shared::Exit): 0 done, 2 bad config or option, 3 trajectory refused,
#   4 a process failed, 5 faults (watchdog trip or safe stop), 6 domain in use by a live run,
#   7 done after a process was restarted, 8 the run log could not be written,
#   130 interrupted.
set -euo pipefail
cd "$(dirname "$0")"
# Build only what this run starts: the control processes, the recorder and the launcher
# always; the live view's server and the bridge (Zenoh) only when the run asks for them.
bins=(cdhrm-launch cdhrm-hal-sim cdhrm-servo cdhrm-kinematics cdhrm-planner cdhrm-record)
for arg in "$@"; do
    case "$arg" in
        --view) bins+=(cdhrm-view) ;;
        --two-hosts | --host | --host=*) bins+=(cdhrm-bridge) ;;
        ethercat | ethercat:* | --hal=ethercat*) bins+=(cdhrm-hal) ;;
    esac
done
# A first build says what it builds and how long it takes; cargo shows its progress
# (a rebuild after a change names what it compiles, an up-to-date build one line).
for bin in "${bins[@]}"; do
    if [[ ! -x "target/release/$bin" ]]; then
        echo "launch.sh: building ${bins[*]} (release: the first build takes about 3.5 minutes on 2 cores, more with --view or --two-hosts; later ones seconds)" >&2
        break
    fi
done
cargo build --release --locked "${bins[@]/#/--bin=}"
if [[ "${1:-}" != "--two-hosts" ]]; then
    exec target/release/cdhrm-launch "$@"
fi
shift
endpoint="tcp/127.0.0.1:${CDHRM_LINK_PORT:-7447}"
id="$(date -u +%Y%m%dT%H%M%SZ)-$$"
target/release/cdhrm-launch --host base --connect "$endpoint" --link "cdhrm-$$" \
    --run-id "$id-base" --domain "cdhrm-$$-base" "$@" &
base=$!
# A background job of a script ignores Ctrl-C: pass it on, so both parts stop in order.
trap 'kill -INT "$base" 2>/dev/null || true' INT TERM
operator_code=0
target/release/cdhrm-launch --host operator --listen "$endpoint" --link "cdhrm-$$" \
    --run-id "$id" --domain "cdhrm-$$-operator" "$@" || operator_code=$?
base_code=0
wait "$base" || base_code=$?
echo "two hosts: operator part exit $operator_code (runs/$id), base part exit $base_code (runs/$id-base)" >&2
exit $(( operator_code > base_code ? operator_code : base_code ))
