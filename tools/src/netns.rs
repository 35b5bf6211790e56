//! Two hosts on one machine: two network namespaces joined by a veth pair, for the
//! system tests and the link faults of the campaign.

use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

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

    /// Start `program` with `args` inside namespace `ns`, its stderr to `log`.
    pub fn spawn(ns: &str, program: &Path, args: &[String], log: &Path) -> Result<InNamespace, String> {
        let err = std::fs::File::create(log).map_err(|e| format!("{}: {e}", log.display()))?;
        let child = Self::command(ns, program)
            .args(args)
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .map_err(|e| format!("ip netns exec {}: {e}", program.display()))?;
        Ok(InNamespace(Some(child)))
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

/// A process started in one of the namespaces, SIGKILLed if left running (a scenario or
/// a bench that fails half-way leaves nothing behind).
pub struct InNamespace(Option<Child>);

impl Drop for InNamespace {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl InNamespace {
    pub fn child(&mut self) -> &mut Child {
        self.0.as_mut().expect("running")
    }

    /// Its exit code (None: killed, or not ended within `deadline`, and then left to drop).
    pub fn wait_until(&mut self, deadline: Instant) -> Option<i32> {
        let child = self.child();
        while child.try_wait().ok()?.is_none() {
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.0.take()?.wait().ok()?.code()
    }

    /// Wait for its exit, however long.
    pub fn wait(mut self) -> Result<ExitStatus, String> {
        self.0.take().expect("running").wait().map_err(|e| e.to_string())
    }

    /// SIGTERM (the way the launcher stops its children), and its exit: an error unless 0.
    pub fn stop(mut self) -> Result<(), String> {
        let mut child = self.0.take().expect("running");
        // SAFETY: our own child, not yet reaped.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let status = child.wait().map_err(|e| e.to_string())?;
        status.success().then_some(()).ok_or_else(|| format!("a helper exited {status}"))
    }
}
