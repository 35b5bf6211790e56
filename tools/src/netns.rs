//! Two hosts on one machine: two network namespaces joined by a veth pair, for the
//! system tests and the link faults of the campaign.

use std::path::Path;
use std::process::Command;

/// Two network namespaces joined by a veth pair, standing for the operator station and
/// the arm's base controller: a process started in one reaches the other only over the
/// pair (each has its own loopback too). Shared memory is not namespaced: each host's
/// part still keeps to its own iceoryx2 domain. Needs root and `ip`; removed on drop.
pub struct TwoHosts {
    pub operator: String,
    pub base: String,
    pub operator_ip: &'static str,
    pub base_ip: &'static str,
    /// The operator's end of the pair (in the root namespace only while being made).
    veth: String,
    /// The base's end of the pair, in the base's namespace.
    base_veth: String,
}

impl TwoHosts {
    /// The pair, or why it cannot be made here.
    pub fn create(tag: &str) -> Result<Self, String> {
        // Unique among this machine's pairs: this process's id and its own count of them.
        static MADE: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let made = MADE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let id = std::process::id() % 100_000 * 10 + made % 10;
        let hosts = Self {
            operator: format!("cdhrm-{tag}-op-{id}"),
            base: format!("cdhrm-{tag}-base-{id}"),
            operator_ip: "10.77.0.1",
            base_ip: "10.77.0.2",
            veth: format!("vo{id}"),
            base_veth: format!("vb{id}"),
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

    /// Take the base's end of the link down (`false`) or up again: a cut cable, or a
    /// switch that lost power, as both hosts see it (their sockets stay open).
    pub fn set_link(&self, up: bool) -> Result<(), String> {
        let state = if up { "up" } else { "down" };
        let out = Command::new("ip")
            .args(["-n", &self.base, "link", "set", &self.base_veth, state])
            .output()
            .map_err(|e| format!("ip: {e}"))?;
        if !out.status.success() {
            return Err(format!("ip link set {state}: {}", String::from_utf8_lossy(&out.stderr).trim()));
        }
        Ok(())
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
