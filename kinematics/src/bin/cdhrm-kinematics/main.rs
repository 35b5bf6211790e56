//! `cdhrm-kinematics`: offline kinematics tools (fk, ik, estimate, workspace), JSON out,
//! SI units. Every bad input exits non-zero naming the field and the value.

mod offline;
mod serve;

use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "cdhrm-kinematics", version, about = "Kinematics of the cable-driven hyper-redundant manipulator")]
pub struct Cli {
    /// Configuration TOML (default: the paper's 5-joint prototype).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override the number of joints N (holes become 3N).
    #[arg(long, global = true, value_name = "N")]
    pub joints: Option<usize>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Forward kinematics: end-effector pose and every cable's length and displacement.
    Fk {
        /// Joint angles a1,b1,a2,b2,... in rad (2N values).
        #[arg(long, allow_hyphen_values = true, required_unless_present = "batch")]
        angles: Option<String>,
        /// Read one JSON request per stdin line: {"angles":[..]}.
        #[arg(long)]
        batch: bool,
    },
    /// Inverse kinematics: joint angles that put the end-effector on a target.
    Ik {
        /// Target position x,y,z in m.
        #[arg(long, allow_hyphen_values = true, required_unless_present = "batch")]
        target: Option<String>,
        /// Also prescribe the tool-axis direction dx,dy,dz.
        #[arg(long, allow_hyphen_values = true)]
        direction: Option<String>,
        /// Start from these angles (2N values, rad); default straight (a cold solve).
        #[arg(long, allow_hyphen_values = true)]
        seed: Option<String>,
        #[arg(long, value_enum, default_value_t = Method::MinimumNorm)]
        method: Method,
        /// One JSON request per stdin line: {"target":[..],"direction":[..],"seed":[..]};
        /// without a seed each line warm-starts from the previous line's solution.
        #[arg(long)]
        batch: bool,
    },
    /// Cables to joints: angles and pose from measured cable displacements.
    Estimate {
        /// Cable displacements from the straight pose, m (3N values, r = 3(k-1)+(j-1)).
        #[arg(long, allow_hyphen_values = true, required_unless_present = "batch")]
        displacements: Option<String>,
        /// One JSON request per stdin line: {"displacements":[..]}.
        #[arg(long)]
        batch: bool,
    },
    /// Run as the IK/cable-solver process of the pipeline (TaskSetpoint -> CableSetpoint).
    Serve {
        /// Service-name prefix of this run.
        #[arg(long, default_value = cdhrm_shared::services::DEFAULT_DOMAIN)]
        domain: String,
        #[arg(long)]
        lockstep: bool,
        /// Planning load for latency benchmarks: this many extra cold IK solves of each
        /// task point (results discarded), as a heavier planner would cost.
        #[arg(long, default_value_t = 0)]
        planning_load: u32,
    },
    /// Sample the reachable workspace: CSV of points, SVG of three projections.
    Workspace {
        #[arg(long, default_value_t = 20000)]
        samples: usize,
        #[arg(long, default_value = "runs/workspace")]
        out: PathBuf,
        /// Seed of the sampler (the same seed gives the same points).
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Method {
    MinimumNorm,
    Fabrik,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match offline::run(cli) {
        Ok(code) => code,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::from(2)
        }
    }
}
