//! `cdhrm-view`: a running domain's topics live in Foxglove (see `cdhrm_viewer`).

use cdhrm_runtime::{init_logging, stop_with_supervisor};
use cdhrm_shared::{Config, Exit};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

// mimalloc, counted: see `cdhrm_runtime::heap` for why every process has it.
#[global_allocator]
static ALLOCATOR: cdhrm_runtime::heap::CountedMimalloc = cdhrm_runtime::heap::CountedMimalloc;

#[derive(Parser)]
#[command(
    name = "cdhrm-view",
    version,
    about = "Serves a running cdhrm domain live over the Foxglove WebSocket protocol (open it in Foxglove)"
)]
struct Args {
    /// The domain of the run to show (its launcher's --domain).
    #[arg(long, default_value = cdhrm_shared::services::DEFAULT_DOMAIN)]
    domain: String,
    /// The run's configuration TOML (default: the built-in prototype), for its arm's geometry.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Address to listen on; loopback unless told otherwise.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port to listen on (0: any free one; the log says which).
    #[arg(long, default_value_t = cdhrm_viewer::DEFAULT_PORT)]
    port: u16,
}

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    stop_with_supervisor();
    cdhrm_shared::transport::install_stop_handler();
    let config = match args.config.as_deref().map_or_else(|| Ok(Config::default()), Config::load) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("{e}");
            return Exit::BadConfig.into();
        }
    };
    let options = cdhrm_viewer::Options { domain: args.domain, config, host: args.host, port: args.port };
    match cdhrm_viewer::run(&options) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            Exit::ProcessFailed.into()
        }
    }
}
