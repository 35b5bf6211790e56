//! The planner process: it starts where the arm is (the first pose estimate), plans and
//! checks the whole task, and then streams TaskSetpoints ahead of the clock, each
//! stamped with the tick it is for, `planner.lead_ticks` ahead of the newest feedback.
//!
//! Bumpless restart: the planner records its stream's first tick and start position
//! (`--stream-state`) when it starts streaming. A restarted planner finding the record
//! plans the same trajectory from the same start (planning is deterministic) and resumes
//! it after the clock's newest tick; what its predecessor had streamed ahead the solver
//! already has, and drops when it comes again. Planning anew from where the arm was
//! instead started the task over.

use crate::task::{plan, replan, Plan, Task};
use crate::trajectory::Trajectory;
use cdhrm_kinematics::Chain;
use cdhrm_runtime::{Flow, Process, Runtime, Startup};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, process_alive, Error, Inbox, Outbox};
use cdhrm_shared::{Exit, LinkStatus, PoseEstimate, ProcessKind, ProcessState, SensorFeedback, TaskSetpoint};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// How long the planner waits for the first pose estimate.
const POSE_WAIT: Duration = Duration::from_secs(10);
/// Without a clock notification for this long the planner delivers its history to new
/// subscribers.
const CLOCK_QUIET: Duration = Duration::from_millis(20);
/// Without a sample for this long the planner asks whether hal-sim's node is alive.
const CLOCK_SILENT: Duration = Duration::from_secs(1);

pub struct PlannerProcess {
    feedback_in: Inbox<SensorFeedback>,
    /// The link to the arm's host, when the clock is across one (`cdhrm-bridge`).
    link_in: Inbox<LinkStatus>,
    link: Option<LinkStatus>,
    link_down_said: bool,
    task_out: Outbox<TaskSetpoint>,
    traj: Trajectory,
    gripper: bool,
    /// A follow-the-leader task: its setpoints carry the stage.
    follow: bool,
    cables: usize,
    lead: u64,
    /// The tick of the first setpoint, one after the newest feedback when streaming began.
    first_tick: Option<u64>,
    /// Where the stream is recorded when it starts (None: a resumed stream, or no file).
    record_to: Option<(PathBuf, StreamState)>,
    /// A recorded stream to resume after the clock's first tick seen.
    resuming: bool,
    sent: u64,
    now: u64,
    last_feedback: Instant,
    outcome: Option<ExitCode>,
}

impl PlannerProcess {
    /// Wait for the arm's pose, plan from it and check; a refusal exits with its code.
    /// With a stream recorded at `state` (a restart), plan from its start and resume it.
    pub fn start(rt: &mut Runtime, chain: &Chain, task: &Task, state: Option<&Path>) -> Result<Self, Startup> {
        let (node, domain) = (&rt.node, &rt.domain);
        // Woken every few ticks (sparse): with 200 ticks of lead it tops up the stream in
        // batches, and a wake-up per tick would take a core from the control loop.
        let feedback_in = Inbox::taking(node, domain, Topic::SensorFeedback, Party::PLANNER)?;
        let pose_in = Inbox::<PoseEstimate>::taking(node, domain, Topic::PoseEstimate, Party::PLANNER)?;
        let task_out = Outbox::producing(node, domain, Topic::TaskSetpoint)?;
        let link_in = Inbox::taking(node, domain, Topic::Link, Party::PLANNER)?;
        rt.health.publish(ProcessState::Starting, 0)?;
        let resumed = state.and_then(StreamState::read);
        let (start, traj, bow_m) = match &resumed {
            // Checked by its predecessor: planned again as it was accepted.
            Some(s) => (
                Vector3::from(s.start_m),
                replan(task, &rt.config, s.start_m.into(), s.bow_m).map_err(Startup::Exit)?,
                s.bow_m,
            ),
            None => {
                let start = first_pose(rt, &pose_in)?;
                let Plan { traj, bow_m } = plan(task, &rt.config, chain, start).map_err(Startup::Exit)?;
                (start, traj, bow_m)
            }
        };
        if let Some(s) = resumed.as_ref().filter(|s| s.samples != traj.samples.len() as u64) {
            // Not the same trajectory (another task or config under the same file).
            error!(recorded = s.samples, planned = traj.samples.len(), "the recorded stream is not this task's");
            return Err(Startup::Exit(ExitCode::from(1)));
        }
        info!(
            samples = traj.samples.len(),
            duration_s = traj.samples.len() as f64 * traj.dt,
            start_m = ?[start.x, start.y, start.z],
            resumed_from_tick = resumed.as_ref().map(|s| s.first_tick),
            "trajectory accepted; streaming"
        );
        let samples = traj.samples.len() as u64;
        let record_to = match (&resumed, state) {
            (None, Some(path)) => {
                Some((path.to_path_buf(), StreamState { first_tick: 0, start_m: start.into(), samples, bow_m }))
            }
            _ => None,
        };
        Ok(Self {
            record_to,
            feedback_in,
            link_in,
            link: None,
            link_down_said: false,
            task_out,
            traj,
            gripper: rt.config.gripper.present,
            follow: matches!(task, Task::Follow),
            cables: rt.config.arm.cables(),
            lead: rt.config.planner.lead_ticks,
            first_tick: resumed.as_ref().map(|s| s.first_tick),
            resuming: resumed.is_some(),
            sent: 0,
            now: 0,
            last_feedback: Instant::now(),
            outcome: None,
        })
    }

    /// Whether hal-sim (the clock) may still be there: its node on this host, or across
    /// the link its liveliness token. A link that is down is not a dead clock: the
    /// stream waits for it (the servo holds on the arm's host meanwhile).
    fn clock_alive(&mut self, rt: &Runtime) -> Result<bool, Error> {
        if process_alive(&rt.domain, ProcessKind::HalSim.name()) {
            return Ok(true);
        }
        while let Some(status) = self.link_in.try_recv()? {
            self.link = Some(status);
        }
        let Some(link) = self.link else { return Ok(false) };
        if link.link_up == 0 {
            if !self.link_down_said {
                warn!(sent = self.sent, "the link to the arm's host is down: waiting for the clock");
                self.link_down_said = true;
            }
            return Ok(true);
        }
        self.link_down_said = false;
        Ok(link.remote_alive(ProcessKind::HalSim))
    }

    /// The newest tick among the pending feedback (a malformed sample must not move the
    /// stream's clock).
    fn newest_tick(&self) -> Result<Option<u64>, Error> {
        let mut newest: Option<u64> = None;
        while let Some(fb) = self.feedback_in.try_recv()? {
            if fb.is_well_formed(self.cables) {
                newest = Some(newest.map_or(fb.tick, |t| t.max(fb.tick)));
            }
        }
        Ok(newest)
    }

    /// Send every setpoint up to `lead` ticks ahead of `now`.
    fn top_up(&mut self, now: u64, first: u64) -> Result<(), Error> {
        let total = self.traj.samples.len() as u64;
        while self.sent < total && first + self.sent <= now + self.lead {
            let s = &self.traj.samples[self.sent as usize];
            let sp = TaskSetpoint {
                tick: first + self.sent,
                planner_published_ns: monotonic_ns(),
                position: s.position.into(),
                velocity: s.velocity.into(),
                direction: [0.0; 3],
                has_direction: 0,
                tool_down: u8::from(s.tool_down),
                last: u8::from(self.sent + 1 == total),
                // With a gripper, the tool is the gripper: closed while the tool is down.
                gripper: u8::from(self.gripper && s.tool_down),
                follow: u8::from(self.follow),
                _pad: [0; 3],
                sequence: self.sent,
                stage_m: s.stage_m,
            };
            self.task_out.send(&sp)?;
            self.sent += 1;
        }
        Ok(())
    }
}

/// What a restarted planner needs to resume the stream: the same trajectory (its start,
/// and its length as a check) and the tick it began at.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StreamState {
    pub first_tick: u64,
    pub start_m: [f64; 3],
    pub samples: u64,
    /// The accepted plan's bow of its first move (see `task::Plan`).
    #[serde(default)]
    pub bow_m: Option<f64>,
}

impl StreamState {
    /// The recorded stream, if any (an unreadable record is said and ignored).
    fn read(path: &Path) -> Option<Self> {
        let text = std::fs::read_to_string(path).ok()?;
        serde_json::from_str(&text).map_err(|e| warn!("{}: {e}: planning anew", path.display())).ok()
    }

    /// Written whole or not at all (temp file + rename).
    fn write(&self, path: &Path) -> std::io::Result<()> {
        let temporary = path.with_extension("json.tmp");
        std::fs::write(&temporary, serde_json::to_vec(self).map_err(std::io::Error::other)?)?;
        std::fs::rename(&temporary, path)
    }
}

/// Start where the arm is: the position of the newest pose estimate, waiting up to
/// POSE_WAIT for one.
fn first_pose(rt: &Runtime, pose_in: &Inbox<PoseEstimate>) -> Result<Vector3<f64>, Startup> {
    let deadline = Instant::now() + POSE_WAIT;
    loop {
        let mut newest = None;
        while let Some(p) = pose_in.try_recv()? {
            newest = Some(p);
        }
        if let Some(p) = newest {
            return Ok(Vector3::from(p.position));
        }
        if Instant::now() >= deadline || !keep_running(&rt.node) {
            error!("no pose estimate within {POSE_WAIT:?}: is the kinematics process running?");
            return Err(Startup::Exit(ExitCode::from(1)));
        }
        pose_in.wait(Duration::from_millis(100))?;
    }
}

impl Process for PlannerProcess {
    fn step(&mut self, rt: &mut Runtime) -> Result<Flow, Error> {
        if !self.feedback_in.wait(CLOCK_QUIET)? {
            // A lockstep clock waits for the stream: a solver restarted meanwhile must
            // get what was streamed ahead (the topic's history) without a new send.
            self.task_out.update_connections()?;
        }
        if self.last_feedback.elapsed() > CLOCK_SILENT && !self.clock_alive(rt)? {
            // The clock is gone for good (its node is dead, not just slow): nothing to
            // stream against.
            error!(sent = self.sent, "hal-sim is dead (its node is gone): stopping the stream");
            self.outcome = Some(ExitCode::from(1));
            return Ok(Flow::Finish);
        }
        let Some(now) = self.newest_tick()? else { return Ok(Flow::Continue) };
        self.now = now;
        self.last_feedback = Instant::now();
        let first = *self.first_tick.get_or_insert(now + 1);
        if self.resuming {
            // From the first tick after the clock's.
            self.resuming = false;
            self.sent = (now + 1).saturating_sub(first).min(self.traj.samples.len() as u64);
            info!(tick = now, sample = self.sent, "resuming the recorded stream");
        }
        if let Some((path, mut state)) = self.record_to.take() {
            state.first_tick = first;
            if let Err(e) = state.write(&path) {
                warn!("cannot record the stream in {}: {e} (a restarted planner would start over)", path.display());
            }
        }
        self.top_up(now, first)?;
        rt.health.sample.cycles = self.sent;
        let total = self.traj.samples.len() as u64;
        if self.sent.is_multiple_of(1000) || self.sent == total {
            rt.health.publish(ProcessState::Running, now)?;
        }
        // Done once the clock has passed the last setpoint's tick.
        if self.sent == total && now > first + total {
            info!(setpoints = total, first_tick = first, "trajectory complete");
            self.outcome = Some(ExitCode::SUCCESS);
            return Ok(Flow::Finish);
        }
        Ok(Flow::Continue)
    }

    fn tick(&self) -> u64 {
        self.now
    }

    fn stop(&mut self, _rt: &mut Runtime) -> Result<(), Error> {
        if self.outcome.is_none() {
            info!(sent = self.sent, "planner interrupted");
        }
        Ok(())
    }

    fn exit_code(&self) -> ExitCode {
        self.outcome.unwrap_or(Exit::Interrupted.into())
    }
}
