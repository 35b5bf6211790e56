//! The offline tools of `cdhrm-kinematics` (fk, ik, estimate, workspace) and the
//! dispatch to the `serve` process: JSON out, SI units, every bad input named.

use crate::serve;
use crate::workspace;
use cdhrm_kinematics::{CableEstimator, Chain, IkMethod, IkOptions, IkSolver, IkTarget};
use cdhrm_runtime::RunArgs;
use cdhrm_shared::Config;
use clap::{Parser, Subcommand, ValueEnum};
use nalgebra::Vector3;
use serde::Deserialize;
use serde_json::{json, Value};
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;

/// Why an offline tool refused, naming the option or field and its value.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    #[error(transparent)]
    Config(#[from] cdhrm_shared::ConfigError),
    #[error("invalid config (after --joints): {}", join(.0))]
    ConfigAfterJoints(Vec<cdhrm_shared::FieldError>),
    #[error("bad request: {0}")]
    BadRequest(#[from] serde_json::Error),
    #[error("{field}[{index}] = '{text}' is not a number")]
    NotANumber { field: String, index: usize, text: String },
    #[error("{field} has {got} values, expected {expected}")]
    Count { field: String, got: usize, expected: usize },
    #[error("{field}[{index}] = {value} is not finite")]
    NotFinite { field: String, index: usize, value: f64 },
    #[error("{field}[{index}] ({name}) = {value} rad is outside its limits [{lo}, {hi}] rad")]
    OutsideLimits { field: String, index: usize, name: String, value: f64, lo: f64, hi: f64 },
    #[error("{prefix}{source}")]
    Ik { prefix: &'static str, source: cdhrm_kinematics::ik::IkError },
    #[error("--samples = 0: must be at least 1")]
    NoSamples,
    #[error(transparent)]
    Workspace(#[from] workspace::WriteError),
    #[error("--out {}: {source}", path.display())]
    Out { path: PathBuf, source: std::io::Error },
    #[error("reading stdin: {0}")]
    Stdin(std::io::Error),
    #[error("writing stdout: {0}")]
    Stdout(std::io::Error),
    #[error("{0} request line(s) refused")]
    Refused(usize),
}

fn join(problems: &[cdhrm_shared::FieldError]) -> String {
    problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
}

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
    /// The arm as a URDF: each universal joint two revolute joints in the paper's order,
    /// the tubes as visuals and collisions, the masses from `[mechanics]`.
    Urdf {
        /// Write it here (default: standard output).
        #[arg(long)]
        out: Option<PathBuf>,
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

fn load_config(cli: &Cli) -> Result<Config, OfflineError> {
    let mut config = match &cli.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    if let Some(n) = cli.joints {
        config.arm = config.arm.with_joints(n);
        let problems = config.problems();
        if !problems.is_empty() {
            return Err(OfflineError::ConfigAfterJoints(problems));
        }
    }
    Ok(config)
}

pub fn run(cli: Cli) -> Result<ExitCode, OfflineError> {
    let config = load_config(&cli)?;
    let chain = cdhrm_kinematics::as_built::controller_chain(&config);
    match cli.command {
        Command::Fk { angles, batch } => {
            if batch {
                return run_batch(|line| {
                    #[derive(Deserialize)]
                    #[serde(deny_unknown_fields)]
                    struct Req {
                        angles: Vec<f64>,
                    }
                    let req: Req = serde_json::from_str(line)?;
                    fk(&chain, &req.angles, "angles")
                })
                .map(|()| ExitCode::SUCCESS);
            }
            let q = parse_list("--angles", angles.as_deref().unwrap_or_default(), chain.angle_count())?;
            print_json(&fk(&chain, &q, "--angles")?);
        }
        Command::Ik { target, direction, seed, method, batch } => {
            ik_command(&chain, target.as_deref(), direction.as_deref(), seed.as_deref(), method, batch)?;
        }
        Command::Estimate { displacements, batch } => {
            let mut estimator = CableEstimator::new();
            if batch {
                return run_batch(|line| {
                    #[derive(Deserialize)]
                    #[serde(deny_unknown_fields)]
                    struct Req {
                        displacements: Vec<f64>,
                    }
                    let req: Req = serde_json::from_str(line)?;
                    estimate(&chain, &mut estimator, &req.displacements, "displacements")
                })
                .map(|()| ExitCode::SUCCESS);
            }
            let d = parse_list("--displacements", displacements.as_deref().unwrap_or_default(), chain.cable_count())?;
            print_json(&estimate(&chain, &mut estimator, &d, "--displacements")?);
        }
        Command::Serve { domain, lockstep, planning_load } => {
            let run = RunArgs { domain, config: cli.config.clone(), lockstep, wakeup: Default::default() };
            let kind = cdhrm_shared::ProcessKind::Kinematics;
            let process = |rt: &mut cdhrm_runtime::Runtime| serve::KinematicsProcess::new(rt, planning_load);
            return Ok(cdhrm_runtime::run(kind, &run, cdhrm_runtime::Scheduling::default(), process));
        }
        Command::Urdf { out } => {
            let text = cdhrm_kinematics::urdf::urdf(&config);
            match out {
                Some(path) => std::fs::write(&path, text).map_err(|source| OfflineError::Out { path, source })?,
                None => print!("{text}"),
            }
        }
        Command::Workspace { samples, out, seed } => {
            if samples == 0 {
                return Err(OfflineError::NoSamples);
            }
            let summary = workspace::write(&chain, samples, seed, &out)?;
            print_json(&serde_json::to_value(summary).expect("summary serialises"));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `ik`: one target from the options, or (`batch`) a JSON request per line of stdin,
/// each seeded by the previous answer unless it names its seed.
fn ik_command(
    chain: &Chain,
    target: Option<&str>,
    direction: Option<&str>,
    seed: Option<&str>,
    method: Method,
    batch: bool,
) -> Result<(), OfflineError> {
    let options = IkOptions {
        method: match method {
            Method::MinimumNorm => IkMethod::MinimumNorm,
            Method::Fabrik => IkMethod::Fabrik,
        },
        ..IkOptions::default()
    };
    let mut solver = IkSolver::with_options(chain.clone(), options);
    if batch {
        let mut previous = vec![0.0; chain.angle_count()];
        return run_batch(|line| {
            #[derive(Deserialize)]
            #[serde(deny_unknown_fields)]
            struct Req {
                target: Vec<f64>,
                direction: Option<Vec<f64>>,
                seed: Option<Vec<f64>>,
            }
            let req: Req = serde_json::from_str(line)?;
            let seed = req.seed.unwrap_or_else(|| previous.clone());
            let (answer, angles) = ik(&mut solver, &req.target, req.direction.as_deref(), &seed, "")?;
            previous = angles;
            Ok(answer)
        });
    }
    let t = parse_list("--target", target.unwrap_or_default(), 3)?;
    let d = direction.map(|d| parse_list("--direction", d, 3)).transpose()?;
    let s = match seed {
        Some(s) => parse_list("--seed", s, chain.angle_count())?,
        None => vec![0.0; chain.angle_count()],
    };
    print_json(&ik(&mut solver, &t, d.as_deref(), &s, "--")?.0);
    Ok(())
}

/// Comma-separated numbers for `field`, exactly `expected` of them, all finite.
fn parse_list(field: &str, text: &str, expected: usize) -> Result<Vec<f64>, OfflineError> {
    let values = text
        .split(',')
        .enumerate()
        .map(|(index, item)| {
            item.trim().parse::<f64>().map_err(|_| OfflineError::NotANumber {
                field: field.into(),
                index,
                text: item.trim().into(),
            })
        })
        .collect::<Result<Vec<f64>, OfflineError>>()?;
    check_values(field, &values, expected)?;
    Ok(values)
}

fn check_values(field: &str, values: &[f64], expected: usize) -> Result<(), OfflineError> {
    if values.len() != expected {
        return Err(OfflineError::Count { field: field.into(), got: values.len(), expected });
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(OfflineError::NotFinite { field: field.into(), index: i, value: values[i] });
    }
    Ok(())
}

fn angle_name(m: usize) -> String {
    format!("{}{}", if m.is_multiple_of(2) { "a" } else { "b" }, m / 2 + 1)
}

fn fk(chain: &Chain, q: &[f64], field: &str) -> Result<Value, OfflineError> {
    check_values(field, q, chain.angle_count())?;
    if let Some((m, value, lo, hi)) = chain.first_limit_violation(q) {
        let (field, name) = (field.into(), angle_name(m));
        return Err(OfflineError::OutsideLimits { field, index: m, name, value, lo, hi });
    }
    let frames = chain.frames(q);
    let pose = frames.end();
    let mut lengths = vec![0.0; chain.cable_count()];
    let mut displacements = vec![0.0; chain.cable_count()];
    chain.cable_lengths_from(&frames, &mut lengths);
    chain.cable_displacements_from(&frames, &mut displacements);
    Ok(json!({
        "position": pose.position.as_slice(),
        "rotation": rows(&pose.rotation),
        "cable_lengths": lengths,
        "cable_displacements": displacements,
    }))
}

fn ik(
    solver: &mut IkSolver,
    target: &[f64],
    direction: Option<&[f64]>,
    seed: &[f64],
    prefix: &'static str,
) -> Result<(Value, Vec<f64>), OfflineError> {
    let n = solver.chain().angle_count();
    check_values(&format!("{prefix}target"), target, 3)?;
    if let Some(d) = direction {
        check_values(&format!("{prefix}direction"), d, 3)?;
    }
    check_values(&format!("{prefix}seed"), seed, n)?;
    let goal =
        IkTarget { position: Vector3::from_column_slice(target), direction: direction.map(Vector3::from_column_slice) };
    let s = solver.solve_or_restart(&goal, seed).map_err(|source| OfflineError::Ik { prefix, source })?;
    let mut answer = json!({
        "angles": s.angles,
        "position": s.position.as_slice(),
        "position_error_m": s.position_error_m,
        "reachable": s.reachable,
        "iterations": s.iterations,
        "restarted": s.restarted,
    });
    if direction.is_some() {
        answer["direction_error_rad"] = json!(s.direction_error_rad);
    }
    Ok((answer, s.angles))
}

fn estimate(chain: &Chain, estimator: &mut CableEstimator, d: &[f64], field: &str) -> Result<Value, OfflineError> {
    check_values(field, d, chain.cable_count())?;
    let e = estimator.estimate(chain, d);
    Ok(json!({
        "angles": e.angles,
        "position": e.pose.position.as_slice(),
        "rotation": rows(&e.pose.rotation),
        "residual_m": e.residual_rms,
        "residual_max_m": e.residual_max,
    }))
}

fn rows(m: &nalgebra::Matrix3<f64>) -> [[f64; 3]; 3] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

fn print_json(v: &Value) {
    println!("{v}");
}

/// One answer line per request line, in order; a bad line answers {"error": ...} and the
/// rest go on. Exits non-zero at the end if any line was bad, so scripts notice.
fn run_batch(mut answer: impl FnMut(&str) -> Result<Value, OfflineError>) -> Result<(), OfflineError> {
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut bad = 0usize;
    for (i, line) in stdin.lock().lines().enumerate() {
        let line = line.map_err(OfflineError::Stdin)?;
        if line.trim().is_empty() {
            continue;
        }
        let v = answer(&line).unwrap_or_else(|e| {
            bad += 1;
            json!({ "error": format!("line {}: {e}", i + 1) })
        });
        writeln!(out, "{v}").map_err(OfflineError::Stdout)?;
    }
    out.flush().map_err(OfflineError::Stdout)?;
    if bad > 0 {
        return Err(OfflineError::Refused(bad));
    }
    Ok(())
}
