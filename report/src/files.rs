//! Files the tools write: whole or not at all.

use std::io::Write;
use std::path::Path;

/// Write `bytes` to `path` atomically: into a temporary file beside it, synced, then
/// renamed over it. A reader (or a crash, or a full disk) sees the old file or the new
/// one, never a part: a JSON file is valid or absent, never empty.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path.file_name().map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let temporary = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let written = std::fs::File::create(&temporary).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    match written.and_then(|()| std::fs::rename(&temporary, path)) {
        Ok(()) => Ok(()),
        Err(e) => {
            let _ = std::fs::remove_file(&temporary);
            Err(e)
        }
    }
}

/// A run's `task.json`: its task in words for the report, and the planner's task
/// arguments. The launcher writes it before anything starts; a run without one (its
/// processes started by hand) is described from its config.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TaskFile {
    pub description: String,
    pub planner_args: Vec<String>,
}

impl TaskFile {
    pub const NAME: &'static str = "task.json";

    pub fn write(&self, run_dir: &Path) -> std::io::Result<()> {
        let json = serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?;
        write_atomic(&run_dir.join(Self::NAME), &json)
    }

    /// The run's task file, if it has a readable one.
    pub fn read(run_dir: &Path) -> Option<Self> {
        let text = std::fs::read_to_string(run_dir.join(Self::NAME)).ok()?;
        serde_json::from_str(&text).ok()
    }
}

/// The safe stop the launcher's `supervision.json` in `run_dir` records, if any (the
/// file is the launcher's; only the fields a safe stop needs are read).
pub fn safe_stop(run_dir: &Path) -> Option<crate::summary::SafeStop> {
    #[derive(serde::Deserialize)]
    struct Event {
        tick: u64,
        process: String,
        event: String,
        detail: String,
    }
    let text = std::fs::read_to_string(run_dir.join("supervision.json")).ok()?;
    let events: Vec<Event> = serde_json::from_str(&text).ok()?;
    let e = events.into_iter().find(|e| e.event == "safe stop")?;
    Some(crate::summary::SafeStop { tick: e.tick, process: e.process, detail: e.detail })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_whole_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("cdhrm-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.json");
        write_atomic(&path, b"{\"a\":1}").unwrap();
        write_atomic(&path, b"{\"a\":2}").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "{\"a\":2}");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left.len(), 1, "{left:?}");
        // A directory that is not there: an error, and nothing written.
        assert!(write_atomic(&dir.join("missing/b.json"), b"{}").is_err());
        let task =
            TaskFile { description: "Following the waypoints of c.csv".into(), planner_args: vec!["waypoints".into()] };
        task.write(&dir).unwrap();
        assert_eq!(TaskFile::read(&dir), Some(task));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
