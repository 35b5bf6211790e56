//! Faults of the EtherCAT backend, on the simulated arm behind emulated EPOS4 drives
//! (`--hal ethercat`: a veth pair into a namespace, root): the master SIGKILLed, the
//! cable pulled, a drive's power stage faulting, a drive dropping out of OP (the
//! working counter comes back short) and a drive of the wrong identity at start-up.
//! Judged from the run log, the supervision record, the launcher's exit and what the
//! master (`hal-sim.log`: the hardware process is `cdhrm-hal run`) and the drives
//! (`drives.log`) said.

use super::{Judged, Kind, Outcome, FAULT_CABLE, MAX_SAFE_STOP_EXCURSION_M};
use cdhrm_launcher::supervision::EventKind;
use cdhrm_shared::Exit;
use std::path::Path;

/// The cable whose drive is of the wrong identity (0-based; bus position 6 as wired by
/// default).
pub(super) const WRONG_DRIVE_CABLE: usize = 6;

/// The launcher's options of an EtherCAT scenario, beyond `--hal ethercat --text -`.
pub(super) fn options(kind: Kind) -> Vec<String> {
    let t = super::FAULT_TICK;
    let cable = FAULT_CABLE + 1;
    match kind {
        Kind::EcatKillMaster => vec!["--inject".into(), format!("kill:hal-sim@{t}")],
        Kind::EcatUnplug => vec!["--inject".into(), format!("unplug:ethercat@{t}")],
        Kind::EcatDriveFault => vec!["--hw-fault".into(), format!("drive-fault:{cable}@{t}")],
        Kind::EcatBusError => vec!["--hw-fault".into(), format!("bus-error:{cable}@{t}")],
        _ => vec!["--hw-fault".into(), format!("wrong-drive:{}@0", WRONG_DRIVE_CABLE + 1)],
    }
}

/// What the master and the drives logged, and the launcher's stderr.
pub(super) struct Said {
    pub master: String,
    pub drives: String,
    pub launcher: String,
}

impl Said {
    pub fn read(run_dir: &Path, launcher: &str) -> Self {
        let read = |name: &str| std::fs::read_to_string(run_dir.join(name)).unwrap_or_default();
        Self { master: read("hal-sim.log"), drives: read("drives.log"), launcher: launcher.to_string() }
    }

    /// Every drive's SM watchdog trip: when its last process data came (CLOCK_MONOTONIC,
    /// ns) and how long it had gone without any then (its watchdog's own measure, ms).
    fn sm_watchdog_trips(&self) -> Vec<(u64, f64)> {
        let field = |l: &str, name: &str| l.split(name).nth(1)?.split_whitespace().next().map(str::to_string);
        self.drives
            .lines()
            .filter(|l| l.contains("SM watchdog"))
            .filter_map(|l| Some((field(l, "last_data_ns=")?.parse().ok()?, field(l, "silent_ms=")?.parse().ok()?)))
            .collect()
    }
}

/// A start-up refusal: the launcher's exit, and its stderr, before anything ran.
pub(super) fn judge_wrong_drive(o: &mut Outcome, exit: Option<Exit>, said: &Said) {
    o.detected_by = "master (the bus against the config, before anything is enabled)".into();
    let named = format!("bus position {WRONG_DRIVE_CABLE}");
    let all = format!("{}{}", said.master, said.launcher);
    o.detected = all.contains(&named) && all.contains("0x63500001");
    o.detected_after(0, 0.0);
    let enabled = said.drives.contains("every drive in OP");
    o.pass = o.detected && !enabled && exit == Some(Exit::ProcessFailed);
    o.detail =
        if enabled { "the drives reached OP".into() } else { format!("named {named} and the found product code") };
}

impl Judged {
    pub(super) fn judge_ethercat(&self, o: &mut Outcome, said: &Said, cables: usize, sm_watchdog_ms: f64) {
        match self.kind {
            Kind::EcatKillMaster | Kind::EcatUnplug => self.judge_silent_master(o, said, cables, sm_watchdog_ms),
            Kind::EcatDriveFault => {
                self.judge_hardware_fault(o);
                let code = said.master.contains("error_code=0x2320");
                o.pass &= code;
                o.detail = format!("{}; the master names the drive's error code 0x2320: {code}", o.detail);
            }
            _ => self.judge_bus_error(o, said),
        }
    }

    /// The drives on their own: every drive's SM watchdog fires within its time of the
    /// master's last frame (which comes up to a period before the kill or pull is
    /// logged), and the sliders are at rest in the truth's last sample.
    fn judge_silent_master(&self, o: &mut Outcome, said: &Said, cables: usize, sm_watchdog_ms: f64) {
        o.detected_by = match self.kind {
            Kind::EcatKillMaster => "every drive's SM watchdog, then launcher (waitpid)".into(),
            _ => "every drive's SM watchdog; master (process data timeout), then launcher".into(),
        };
        // Detection is each drive's own: how long it went without process data before its
        // watchdog stopped it. Each silence must have begun with the fault: its last data
        // within the kill or the pull (the link goes down somewhere within the `ip` call),
        // give or take a period for the last frame, all on CLOCK_MONOTONIC (log lines'
        // stamps are not: a loaded machine stamps them late).
        let trips = said.sm_watchdog_trips();
        let period_ns = (self.dt * 1e9) as u64;
        let acted = self.events.iter().find(|e| e.event == EventKind::Injected).and_then(|e| e.acted_ns);
        let caused = acted.is_some_and(|[from, to]| {
            let window = from.saturating_sub(2 * period_ns)..=to + period_ns;
            trips.iter().all(|(last_data_ns, _)| window.contains(last_data_ns))
        });
        let slowest_ms = trips.iter().map(|(_, ms)| *ms).reduce(f64::max);
        o.detected = trips.len() == cables && caused;
        o.detection_ms = slowest_ms;
        o.max_excursion_m = self.a.true_excursion_from(self.injected);
        let fastest = self.a.last_true_speed();
        let in_time = slowest_ms.is_some_and(|ms| (0.75 * sm_watchdog_ms..=3.0 * sm_watchdog_ms).contains(&ms));
        let named = self.kind == Kind::EcatKillMaster || said.master.contains("process data");
        o.pass = o.detected
            && in_time
            && named
            && fastest < 1e-4
            && self.exit == Some(Exit::ProcessFailed)
            && o.frames_lost == 0
            && o.max_excursion_m <= MAX_SAFE_STOP_EXCURSION_M;
        o.detail = format!(
            "{} of {cables} drives stopped on their SM watchdog ({sm_watchdog_ms} ms){}; fastest slider at the end {:.1} µm/s{}",
            trips.len(),
            if caused { String::new() } else { format!(", not all silent from the fault on ({})", offsets(&trips, acted)) },
            fastest * 1e6,
            if named { "" } else { "; the master did not name the process data" }
        );
    }

    /// A drive out of OP: the working counter short in a row, the master names the
    /// drive, its cable, its state and AL status code, and safe-stops the bus.
    fn judge_bus_error(&self, o: &mut Outcome, said: &Said) {
        o.detected_by = "master (working counter), safe stop, then launcher".into();
        let line = said.master.lines().find(|l| l.contains("working-counter errors in a row"));
        let cable = FAULT_CABLE + 1;
        let named =
            line.is_some_and(|l| l.contains(&format!("(cable {cable}) in SAFE-OP + error")) && l.contains("0x001a"));
        o.detected = named;
        if let Some(tick) = line.and_then(|l| l.split("tick=").nth(1)?.split_whitespace().next()?.parse::<u64>().ok()) {
            o.detected_after(tick.saturating_sub(self.injected), self.dt);
        }
        o.max_excursion_m = self.a.true_excursion_from(self.injected);
        o.pass = o.detected
            && o.detection_ticks.is_some_and(|t| t <= 5)
            && self.exit == Some(Exit::ProcessFailed)
            && o.frames_lost == 0
            && o.max_excursion_m <= MAX_SAFE_STOP_EXCURSION_M;
        o.detail = match line {
            Some(l) => l.split("ERROR ").nth(1).unwrap_or(l).to_string(),
            None => "the master never counted the working counter short".into(),
        };
    }
}

/// Where the drives' silences began against the fault, for the record of a miss: the
/// earliest and the latest last data, ms after the fault began.
fn offsets(trips: &[(u64, f64)], acted: Option<[u64; 2]>) -> String {
    let Some([from, _]) = acted else { return "the launcher did not time the fault".into() };
    let ms = |ns: u64| (ns as f64 - from as f64) / 1e6;
    let first = trips.iter().map(|t| ms(t.0)).reduce(f64::min);
    let last = trips.iter().map(|t| ms(t.0)).reduce(f64::max);
    match (first, last) {
        (Some(a), Some(b)) => format!("last data {a:+.1} to {b:+.1} ms from the fault"),
        _ => "no drive said when its last data came".into(),
    }
}
