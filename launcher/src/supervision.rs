//! The launcher's record of what happened to the processes of a run
//! (`runs/<id>/supervision.json`): written by the launcher, read back typed by the fault
//! campaign.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// What happened to a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum EventKind {
    /// A fault was injected into it (a signal).
    #[serde(rename = "injected")]
    Injected,
    /// It exited or was killed.
    #[serde(rename = "died")]
    Died,
    /// The launcher stopped it (a servo under an expired watchdog).
    #[serde(rename = "stopped")]
    Stopped,
    /// The launcher started it again.
    #[serde(rename = "restarted")]
    Restarted,
    /// The servo safe-stopped the arm on a hardware fault.
    #[serde(rename = "safe stop")]
    SafeStop,
    /// The recorder could not write the run log.
    #[serde(rename = "log lost")]
    LogLost,
    /// The run log was removed under the recorder and restored from its open file.
    #[serde(rename = "log restored")]
    LogRestored,
    /// The servo held the arm (before a stop the launcher asked for).
    #[serde(rename = "held")]
    Held,
}

impl EventKind {
    pub const fn name(self) -> &'static str {
        match self {
            EventKind::Injected => "injected",
            EventKind::Died => "died",
            EventKind::Stopped => "stopped",
            EventKind::Restarted => "restarted",
            EventKind::SafeStop => "safe stop",
            EventKind::LogLost => "log lost",
            EventKind::LogRestored => "log restored",
            EventKind::Held => "held",
        }
    }
}

impl EventKind {
    /// Its level in the run's record (`SupervisionNote::level`): 1 information,
    /// 2 warning, 3 error.
    pub const fn level(self) -> u8 {
        match self {
            EventKind::Injected | EventKind::Restarted | EventKind::Held => 1,
            EventKind::Died | EventKind::Stopped | EventKind::LogRestored => 2,
            EventKind::SafeStop | EventKind::LogLost => 3,
        }
    }
}

impl std::fmt::Display for EventKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One entry of `supervision.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Since the launcher started, s.
    pub time_s: f64,
    /// The newest DAQ tick the launcher had seen.
    pub tick: u64,
    pub process: String,
    pub event: EventKind,
    pub detail: String,
    /// An injection's own time: CLOCK_MONOTONIC ns just before and just after the signal
    /// was sent or the cable pulled, so that what other processes saw can be timed against
    /// it on their clock (the shared one), not against when a log line was stamped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acted_ns: Option<[u64; 2]>,
}

/// Why `supervision.json` could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{}: {source}", path.display())]
    Io { path: std::path::PathBuf, source: std::io::Error },
    #[error("{}: {source}", path.display())]
    Json { path: std::path::PathBuf, source: serde_json::Error },
}

/// The events of the run in `run_dir`; none when the file is absent.
pub fn read(run_dir: &Path) -> Result<Vec<Event>, ReadError> {
    let path = run_dir.join("supervision.json");
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).map_err(|source| ReadError::Json { path, source }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(source) => Err(ReadError::Io { path, source }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_read_back_as_written_with_the_names_the_file_has_always_used() {
        let e = Event {
            time_s: 1.5,
            tick: 7,
            process: "servo".into(),
            event: EventKind::SafeStop,
            detail: "x".into(),
            acted_ns: None,
        };
        let text = serde_json::to_string(&vec![e.clone()]).unwrap();
        assert!(text.contains("\"event\":\"safe stop\""), "{text}");
        let dir = std::env::temp_dir().join(format!("cdhrm-supervision-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("supervision.json"), &text).unwrap();
        assert_eq!(read(&dir).unwrap(), vec![e]);
        std::fs::write(dir.join("supervision.json"), "[{\"event\": \"melted\"}]").unwrap();
        assert!(read(&dir).unwrap_err().to_string().contains("supervision.json"));
        std::fs::remove_file(dir.join("supervision.json")).unwrap();
        assert_eq!(read(&dir).unwrap(), vec![]);
    }
}
