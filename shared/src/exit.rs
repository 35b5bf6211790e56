//! The launcher's exit codes: one definition for the launcher, the planner (which exits
//! with `Refused` itself), the fault campaign, the benchmarks, the tests and the
//! `launch.sh` header (a test checks that it lists every code).

/// How a run ended. Ordered by code: of several outcomes, the launcher reports the
/// highest (`max`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Exit {
    /// The task ran to its end.
    Done = 0,
    /// A config value or an option was refused before anything started.
    BadConfig = 2,
    /// The planner's checks refused the task before anything moved.
    Refused = 3,
    /// A process failed (and was not brought back).
    ProcessFailed = 4,
    /// Faults: a watchdog trip or a safe stop.
    Faults = 5,
    /// The domain is in use by a live run.
    DomainBusy = 6,
    /// A process died and was restarted, and the task still ended.
    Recovered = 7,
    /// The run log could not be written (disk full, permission lost, I/O error, its
    /// directory removed): the arm was held, then stopped.
    LogLost = 8,
    /// Interrupted (SIGINT/SIGTERM).
    Interrupted = 130,
}

impl Exit {
    /// Every code, in order.
    pub const ALL: [Exit; 9] = [
        Exit::Done,
        Exit::BadConfig,
        Exit::Refused,
        Exit::ProcessFailed,
        Exit::Faults,
        Exit::DomainBusy,
        Exit::Recovered,
        Exit::LogLost,
        Exit::Interrupted,
    ];

    pub fn code(self) -> u8 {
        self as u8
    }

    /// The outcome of a process's exit code, if it is one of these.
    pub fn from_code(code: i32) -> Option<Exit> {
        Self::ALL.into_iter().find(|e| i32::from(e.code()) == code)
    }

    /// A few words for logs, `--help` and the JSON summary.
    pub fn meaning(self) -> &'static str {
        match self {
            Exit::Done => "done",
            Exit::BadConfig => "bad config or option",
            Exit::Refused => "trajectory refused",
            Exit::ProcessFailed => "a process failed",
            Exit::Faults => "faults (watchdog trip or safe stop)",
            Exit::DomainBusy => "domain in use by a live run",
            Exit::Recovered => "done after a process was restarted",
            Exit::LogLost => "the run log could not be written",
            Exit::Interrupted => "interrupted",
        }
    }

    /// Every code with its meaning, one per line (for `--help`).
    pub fn table() -> String {
        Self::ALL.iter().map(|e| format!("  {:>3}  {}", e.code(), e.meaning())).collect::<Vec<_>>().join("\n")
    }
}

impl From<Exit> for std::process::ExitCode {
    fn from(e: Exit) -> Self {
        std::process::ExitCode::from(e.code())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_order_by_code() {
        for e in Exit::ALL {
            assert_eq!(Exit::from_code(i32::from(e.code())), Some(e));
        }
        assert_eq!(Exit::from_code(1), None);
        assert!(Exit::ALL.windows(2).all(|w| w[0] < w[1] && w[0].code() < w[1].code()));
        assert_eq!(Exit::Faults.max(Exit::Recovered), Exit::Recovered);
    }

    /// `launch.sh`'s header lists every code with its number.
    #[test]
    fn launch_sh_header_lists_every_code() {
        let script = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../launch.sh")).unwrap();
        let header: String = script.lines().take_while(|l| l.starts_with('#')).collect::<Vec<_>>().join("\n");
        for e in Exit::ALL {
            assert!(
                header.contains(&format!("{} {}", e.code(), e.meaning())),
                "launch.sh header lacks {} {}",
                e.code(),
                e.meaning()
            );
        }
    }
}
