//! The planner process: it starts where the arm is (the first pose estimate), plans and
//! checks the whole task, and then streams TaskSetpoints ahead of the clock, each
//! stamped with the tick it is for, `planner.lead_ticks` ahead of the newest feedback.

use crate::task::{plan, Task};
use crate::trajectory::Trajectory;
use cdhrm_kinematics::Chain;
use cdhrm_runtime::{Flow, Process, Runtime, Startup};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, process_alive, Error, Inbox, Outbox};
use cdhrm_shared::{Exit, PoseEstimate, ProcessKind, ProcessState, SensorFeedback, TaskSetpoint};
use nalgebra::Vector3;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tracing::{error, info};

/// How long the planner waits for the first pose estimate.
const POSE_WAIT: Duration = Duration::from_secs(10);
/// Without a sample for this long the planner asks whether hal-sim's node is alive.
const CLOCK_SILENT: Duration = Duration::from_secs(1);

pub struct PlannerProcess {
    feedback_in: Inbox<SensorFeedback>,
    task_out: Outbox<TaskSetpoint>,
    traj: Trajectory,
    gripper: bool,
    cables: usize,
    lead: u64,
    /// The tick of the first setpoint, one after the newest feedback when streaming began.
    first_tick: Option<u64>,
    sent: u64,
    now: u64,
    last_feedback: Instant,
    outcome: Option<ExitCode>,
}

impl PlannerProcess {
    /// Wait for the arm's pose, plan from it and check; a refusal exits with its code.
    pub fn start(rt: &mut Runtime, chain: &Chain, task: &Task) -> Result<Self, Startup> {
        let (node, domain) = (&rt.node, &rt.domain);
        // Woken every few ticks (sparse): with 100 ticks of lead it tops up the stream in
        // batches, and a wake-up per tick would take a core from the control loop.
        let feedback_in = Inbox::sparse(node, domain, Topic::SensorFeedback)?;
        let pose_in = Inbox::<PoseEstimate>::new(node, domain, Topic::PoseEstimate)?;
        let task_out = Outbox::new(node, domain, Topic::TaskSetpoint)?;
        rt.health.publish(ProcessState::Starting, 0)?;
        let start = first_pose(rt, &pose_in)?;
        let traj = plan(task, &rt.config, chain, start).map_err(Startup::Exit)?;
        info!(
            samples = traj.samples.len(),
            duration_s = traj.samples.len() as f64 * traj.dt,
            start_m = ?[start.x, start.y, start.z],
            "trajectory accepted; streaming"
        );
        Ok(Self {
            feedback_in,
            task_out,
            traj,
            gripper: rt.config.gripper.present,
            cables: rt.config.arm.cables(),
            lead: rt.config.planner.lead_ticks,
            first_tick: None,
            sent: 0,
            now: 0,
            last_feedback: Instant::now(),
            outcome: None,
        })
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
                _pad: [0; 4],
                sequence: self.sent,
            };
            self.task_out.send(&sp)?;
            self.sent += 1;
        }
        Ok(())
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
        self.feedback_in.wait(Duration::from_millis(100))?;
        if self.last_feedback.elapsed() > CLOCK_SILENT && !process_alive(&rt.domain, ProcessKind::HalSim.name()) {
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
