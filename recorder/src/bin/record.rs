//! `cdhrm-record`: records every topic of a run into a checksummed log
//! (`cdhrm_recorder::process::RecorderProcess` in the node runtime).

use cdhrm_recorder::process::RecorderProcess;
use cdhrm_runtime::{RunArgs, Scheduling};
use cdhrm_shared::ProcessKind;
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

// mimalloc, not glibc's malloc: the recorder allocates and frees about 150 000 times a
// second in bursts (a drain's records, their JSON), and under that glibc's heap crept
// up about 0.6 KB/s in real time (a 3 min run: private RSS +1.8 %) while heaptrack
// showed the live heap flat. With mimalloc, the same run: flat to the KiB. Counted, so
// that the recorder's log says what its heap holds (`cdhrm_recorder::heap`).
#[global_allocator]
static ALLOCATOR: cdhrm_runtime::heap::CountedMimalloc = cdhrm_runtime::heap::CountedMimalloc;

#[derive(Parser)]
#[command(name = "cdhrm-record", version, about = "Records every topic of a run into a checksummed log")]
struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Log file to write.
    #[arg(long)]
    out: PathBuf,
}

fn main() -> ExitCode {
    let args = Args::parse();
    cdhrm_runtime::run(ProcessKind::Recorder, &args.run, Scheduling::default(), |rt| {
        RecorderProcess::new(rt, &args.out)
    })
}
