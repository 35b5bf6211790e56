//! Processes as /proc shows them: a launcher's children, whether one still runs, its
//! resident memory. For the evaluators that watch a run from outside.

/// (pid, command name) of every live child of `parent`.
pub fn children(parent: u32) -> Vec<(u32, String)> {
    std::fs::read_to_string(format!("/proc/{parent}/task/{parent}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .filter(|&pid| running(pid))
        .map(|pid| (pid, name(pid)))
        .collect()
}

/// The command name of `pid` (the kernel keeps 15 characters: "cdhrm-kinematic").
pub fn name(pid: u32) -> String {
    std::fs::read_to_string(format!("/proc/{pid}/comm")).unwrap_or_default().trim().to_string()
}

/// Whether `pid` still runs (a zombie waiting for its reaper does not).
pub fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| stat.rsplit_once(") ").map(|(_, rest)| !rest.starts_with('Z')))
        .unwrap_or(false)
}

/// Resident memory of `pid`, KiB: its private (anonymous) pages, RssAnon, and the
/// shared memory it has mapped in, RssShmem.
pub fn resident_kib(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = status.lines().find(|l| l.starts_with(name))?;
        line.split_whitespace().nth(1)?.parse().ok()
    };
    Some((field("RssAnon:")?, field("RssShmem:")?))
}
