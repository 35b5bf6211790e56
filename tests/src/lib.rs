//! Helpers of the system tests: where the binaries are, fresh run directories, and a
//! launcher call. The tests themselves are in `tests/tests/`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The directory holding this build's binaries (target/<profile>/).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps/<test>").to_path_buf();
    for name in [
        "cdhrm-launch",
        "cdhrm-hal-sim",
        "cdhrm-servo",
        "cdhrm-kinematics",
        "cdhrm-planner",
        "cdhrm-record",
        "cdhrm-view",
        "cdhrm-bridge",
    ] {
        assert!(
            dir.join(name).exists(),
            "{} missing: build the workspace (`cargo test --workspace` does)",
            dir.join(name).display()
        );
    }
    dir
}

/// A fresh, empty directory for one test.
pub fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cdhrm-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Run the launcher with `args`, its runs under `runs`, in a domain of its own.
pub fn launch(runs: &Path, tag: &str, args: &[&str]) -> Output {
    Command::new(bin_dir().join("cdhrm-launch"))
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", runs.to_str().unwrap(), "--run-id", tag])
        .args(["--domain", &format!("test-{tag}-{}", std::process::id())])
        .args(args)
        .output()
        .expect("launcher starts")
}

pub fn summary(run_dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run_dir.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text).unwrap()
}

/// Two network namespaces joined by a veth pair, standing for the operator station and
/// the arm's base controller: a process started in one reaches the other only over the
/// pair (each has its own loopback too). Shared memory is not namespaced: each host's
/// part still keeps to its own iceoryx2 domain. Needs root and `ip`; removed on drop.
pub struct TwoHosts {
    pub operator: String,
    pub base: String,
    pub operator_ip: &'static str,
    pub base_ip: &'static str,
    veth: String,
}

impl TwoHosts {
    /// The pair, or why it cannot be made here.
    pub fn create(tag: &str) -> Result<Self, String> {
        let id = std::process::id() % 100_000;
        let hosts = Self {
            operator: format!("cdhrm-{tag}-op-{id}"),
            base: format!("cdhrm-{tag}-base-{id}"),
            operator_ip: "10.77.0.1",
            base_ip: "10.77.0.2",
            veth: format!("vo{id}"),
        };
        // Made step by step; a step that fails leaves `hosts` to undo the ones before.
        let (vo, vb) = (hosts.veth.clone(), format!("vb{id}"));
        let steps: Vec<Vec<String>> = vec![
            vec!["netns".into(), "add".into(), hosts.operator.clone()],
            vec!["netns".into(), "add".into(), hosts.base.clone()],
            vec![
                "link".into(),
                "add".into(),
                vo.clone(),
                "type".into(),
                "veth".into(),
                "peer".into(),
                "name".into(),
                vb.clone(),
            ],
            vec!["link".into(), "set".into(), vo.clone(), "netns".into(), hosts.operator.clone()],
            vec!["link".into(), "set".into(), vb.clone(), "netns".into(), hosts.base.clone()],
            vec![
                "-n".into(),
                hosts.operator.clone(),
                "addr".into(),
                "add".into(),
                format!("{}/24", hosts.operator_ip),
                "dev".into(),
                vo.clone(),
            ],
            vec![
                "-n".into(),
                hosts.base.clone(),
                "addr".into(),
                "add".into(),
                format!("{}/24", hosts.base_ip),
                "dev".into(),
                vb.clone(),
            ],
            vec!["-n".into(), hosts.operator.clone(), "link".into(), "set".into(), vo, "up".into()],
            vec!["-n".into(), hosts.base.clone(), "link".into(), "set".into(), vb, "up".into()],
            vec!["-n".into(), hosts.operator.clone(), "link".into(), "set".into(), "lo".into(), "up".into()],
            vec!["-n".into(), hosts.base.clone(), "link".into(), "set".into(), "lo".into(), "up".into()],
        ];
        for step in steps {
            let out = Command::new("ip").args(&step).output().map_err(|e| format!("ip: {e}"))?;
            if !out.status.success() {
                return Err(format!("ip {}: {}", step.join(" "), String::from_utf8_lossy(&out.stderr).trim()));
            }
        }
        Ok(hosts)
    }

    /// `program` to be run inside namespace `ns`.
    pub fn command(ns: &str, program: &Path) -> Command {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", ns]).arg(program);
        command
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for ns in [&self.operator, &self.base] {
            let _ = Command::new("ip").args(["netns", "del", ns]).output();
        }
        // Left in the root namespace only by a failed step.
        let _ = Command::new("ip").args(["link", "del", &self.veth]).output();
    }
}
