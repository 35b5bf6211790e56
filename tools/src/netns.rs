//! Two hosts on one machine: two network namespaces joined by a veth pair, for the
//! system tests and the link faults of the campaign.

use crate::error::{context, failed, ToolError};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The operator's bridge listens on this port of its address (each namespace has its own
/// ports: nothing of the machine's is taken).
pub const LINK_PORT: u16 = 7447;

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
    pub fn create(tag: &str) -> Result<Self, ToolError> {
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
            let out = Command::new("ip").args(&step).output().map_err(context("ip"))?;
            if !out.status.success() {
                return Err(failed(format!("ip {}: {}", step.join(" "), String::from_utf8_lossy(&out.stderr).trim())));
            }
        }
        Ok(hosts)
    }

    /// Take the base's end of the link down (`false`) or up again: a cut cable, or a
    /// switch that lost power, as both hosts see it (their sockets stay open).
    pub fn set_link(&self, up: bool) -> Result<(), ToolError> {
        let state = if up { "up" } else { "down" };
        let out = Command::new("ip")
            .args(["-n", &self.base, "link", "set", &self.base_veth, state])
            .output()
            .map_err(context("ip"))?;
        if !out.status.success() {
            return Err(failed(format!("ip link set {state}: {}", String::from_utf8_lossy(&out.stderr).trim())));
        }
        Ok(())
    }

    /// Start `program` with `args` inside namespace `ns`, its stderr to `log`.
    pub fn spawn(ns: &str, program: &Path, args: &[String], log: &Path) -> Result<InNamespace, ToolError> {
        let err = std::fs::File::create(log).map_err(context(log.display()))?;
        let child = Self::command(ns, program)
            .args(args)
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .map_err(context(format!("ip netns exec {}", program.display())))?;
        Ok(InNamespace(Some(child)))
    }

    /// `host`'s part (`operator` or `base`) of run `id` of `task`'s options, by
    /// `cdhrm-launch` in that host's namespace: its run directory `<id>` (the operator's)
    /// or `<id>-base`, its domain `<link>-<host>`, the operator listening on its address
    /// at [`LINK_PORT`] and the base connecting; the launcher's stderr in
    /// `<runs_dir>/<run directory>.launch.log`.
    pub fn launch_part(
        &self,
        host: &str,
        bin_dir: &Path,
        runs_dir: &Path,
        id: &str,
        link: &str,
        task: &[String],
    ) -> Result<InNamespace, ToolError> {
        let (ns, run_id, endpoint_option) = match host {
            "base" => (&self.base, format!("{id}-base"), "--connect"),
            _ => (&self.operator, id.to_string(), "--listen"),
        };
        let mut args: Vec<String> = vec!["--bin-dir".into(), bin_dir.display().to_string()];
        args.extend(["--runs-dir".into(), runs_dir.display().to_string()]);
        let domain = format!("{link}-{host}");
        args.extend(["--run-id", &run_id, "--domain", &domain, "--host", host, "--link", link].map(String::from));
        let endpoint = format!("tcp/{}:{LINK_PORT}", self.operator_ip);
        args.extend([endpoint_option.to_string(), endpoint]);
        args.extend_from_slice(task);
        let log = runs_dir.join(format!("{run_id}.launch.log"));
        Self::spawn(ns, &bin_dir.join("cdhrm-launch"), &args, &log)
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

pub use cdhrm_launcher::hal::EthercatWire;

/// `cdhrm-hal-sim --ethercat` on `wire`'s drives' end, with `args` after, its stderr to
/// `log`, once it says it is ready.
pub fn spawn_drives(
    wire: &EthercatWire,
    bin_dir: &Path,
    args: &[String],
    log: &Path,
) -> Result<InNamespace, ToolError> {
    let err = std::fs::File::create(log).map_err(context(log.display()))?;
    let child = wire
        .drives_command(bin_dir)
        .args(args)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .map_err(context("ip netns exec cdhrm-hal-sim"))?;
    let mut drives = InNamespace(Some(child));
    cdhrm_launcher::hal::await_drives_ready(drives.child(), log)?;
    Ok(drives)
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
    pub fn wait(mut self) -> Result<ExitStatus, ToolError> {
        Ok(self.0.take().expect("running").wait()?)
    }

    /// SIGTERM (the way the launcher stops its children), and its exit: an error unless 0.
    pub fn stop(mut self) -> Result<(), ToolError> {
        let mut child = self.0.take().expect("running");
        // SAFETY: our own child, not yet reaped.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let status = child.wait()?;
        status.success().then_some(()).ok_or_else(|| failed(format!("a helper exited {status}")))
    }
}

/// How the link between the two hosts is made worse while an [`Impaired`] lasts: each
/// packet that crosses the base's end of the pair, either way, is dropped with
/// probability `loss` (drawn from `seed`, so a run's pattern repeats), and the others
/// are held `delay` before they go on: a round trip grows by twice `delay`.
#[derive(Debug, Clone, Copy)]
pub struct Impairment {
    pub loss: f64,
    pub delay: Duration,
    pub seed: u64,
}

/// What an impairment did to the packets it saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Impaired {
    pub dropped: u64,
    pub delayed: u64,
}

/// The queue the base's packets are diverted through (NFQUEUE numbers are per namespace).
const IMPAIR_QUEUE: u16 = 7;

/// A lossy, slow link until [`ImpairedLink::restore`]d (or dropped). This kernel has no
/// `sch_netem` (the usual `tc qdisc ... netem loss 20% delay 50ms`), so the packets are
/// diverted to user space through NFQUEUE (`iptables-legacy`: the nft flavour would need
/// the kernel's nft queue, not built here) and a thread in the base's namespace gives
/// each its verdict: drop, or accept once its delay has passed. TCP then does what it
/// does on a real lossy link: retransmits, after its own timeouts.
pub struct ImpairedLink {
    base: String,
    veth: String,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<Impaired, ToolError>>>,
    diverted: bool,
}

/// The two rules that divert the base's traffic on the pair, as `iptables` arguments
/// after the action (`-I`/`-D`). `--queue-bypass`: with no one reading the queue the
/// packets pass rather than vanish.
fn divert_rules(veth: &str) -> [Vec<String>; 2] {
    let queue = IMPAIR_QUEUE.to_string();
    let rule = |chain: &str, dir: &str| {
        [chain, dir, veth, "-j", "NFQUEUE", "--queue-num", &queue, "--queue-bypass"].map(String::from).to_vec()
    };
    [rule("INPUT", "-i"), rule("OUTPUT", "-o")]
}

fn iptables(ns: &str, action: &str, rule: &[String]) -> Result<(), ToolError> {
    let out = Command::new("ip")
        .args(["netns", "exec", ns, "iptables-legacy", action])
        .args(rule)
        .output()
        .map_err(context(format!("ip netns exec {ns} iptables-legacy")))?;
    if !out.status.success() {
        return Err(failed(format!(
            "iptables-legacy {action} {}: {} (the lossy link needs the iptables package)",
            rule.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    Ok(())
}

impl TwoHosts {
    /// Make the link lossy and slow as `impairment` says, from now until restored.
    pub fn impair(&self, impairment: Impairment) -> Result<ImpairedLink, ToolError> {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (bound_tx, bound_rx) = std::sync::mpsc::channel();
        let (base, flag) = (self.base.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("impair".into())
            .spawn(move || give_verdicts(&base, impairment, &flag, bound_tx))
            .map_err(context("the impairing thread"))?;
        let mut link = ImpairedLink {
            base: self.base.clone(),
            veth: self.base_veth.clone(),
            stop,
            thread: Some(thread),
            diverted: false,
        };
        // The queue is bound before any packet is diverted to it.
        if bound_rx.recv_timeout(Duration::from_secs(5)).is_err() {
            return Err(link.finish().err().unwrap_or_else(|| failed("the impairing thread never bound its queue")));
        }
        link.diverted = true;
        for rule in divert_rules(&link.veth) {
            iptables(&link.base, "-I", &rule)?;
        }
        Ok(link)
    }
}

impl ImpairedLink {
    /// The link as it was; what the impairment did.
    pub fn restore(mut self) -> Result<Impaired, ToolError> {
        self.undivert()?;
        self.finish()
    }

    fn undivert(&mut self) -> Result<(), ToolError> {
        if std::mem::take(&mut self.diverted) {
            for rule in divert_rules(&self.veth) {
                iptables(&self.base, "-D", &rule)?;
            }
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<Impaired, ToolError> {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(failed("the impairing thread panicked")),
            None => Err(failed("already restored")),
        }
    }
}

impl Drop for ImpairedLink {
    fn drop(&mut self) {
        let _ = self.undivert();
        if self.thread.is_some() {
            let _ = self.finish();
        }
    }
}

/// The impairing thread: in the base's namespace, bind the queue (say so on `bound`),
/// then give each diverted packet its verdict until `stop`; the packets still held then
/// are let through at once.
fn give_verdicts(
    base: &str,
    impairment: Impairment,
    stop: &std::sync::atomic::AtomicBool,
    bound: std::sync::mpsc::Sender<()>,
) -> Result<Impaired, ToolError> {
    use rand::{Rng, SeedableRng};
    use std::os::fd::AsRawFd;
    let ns = std::fs::File::open(format!("/run/netns/{base}")).map_err(context(format!("/run/netns/{base}")))?;
    // SAFETY: a namespace file this thread opened; setns moves only this thread.
    if unsafe { libc::setns(ns.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
        return Err(failed(format!("setns {base}: {}", std::io::Error::last_os_error())));
    }
    let mut queue = nfq::Queue::open().map_err(context("NFQUEUE"))?;
    queue.bind(IMPAIR_QUEUE).map_err(context(format!("NFQUEUE bind {IMPAIR_QUEUE}")))?;
    // Metadata only: a verdict needs the packet's id, not its bytes.
    queue.set_copy_range(IMPAIR_QUEUE, 0).map_err(context("NFQUEUE copy range"))?;
    // Room for every packet held meanwhile (the kernel's 1024 would drop beyond it).
    queue.set_queue_max_len(IMPAIR_QUEUE, 16_384).map_err(context("NFQUEUE queue length"))?;
    queue.set_nonblocking(true);
    let _ = bound.send(());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(impairment.seed);
    let mut held: std::collections::VecDeque<(Instant, nfq::Message)> = std::collections::VecDeque::new();
    let mut did = Impaired::default();
    let verdict = |queue: &mut nfq::Queue, mut msg: nfq::Message, v: nfq::Verdict| {
        msg.set_verdict(v);
        queue.verdict(msg).map_err(context("NFQUEUE verdict"))
    };
    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
        loop {
            match queue.recv() {
                Ok(msg) if rng.random_bool(impairment.loss) => {
                    did.dropped += 1;
                    verdict(&mut queue, msg, nfq::Verdict::Drop)?;
                }
                Ok(msg) => held.push_back((Instant::now() + impairment.delay, msg)),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => return Err(failed(format!("NFQUEUE recv: {e}"))),
            }
        }
        let now = Instant::now();
        while held.front().is_some_and(|(due, _)| *due <= now) {
            let (_, msg) = held.pop_front().expect("front");
            did.delayed += 1;
            verdict(&mut queue, msg, nfq::Verdict::Accept)?;
        }
        // The crate's queue gives no descriptor to poll: look again in 200 µs, or when the
        // next held packet is due if sooner (a delay late by 0.2 ms at most).
        let due = held.front().map_or(Duration::MAX, |(due, _)| due.saturating_duration_since(now));
        std::thread::sleep(due.min(Duration::from_micros(200)));
    }
    // The rules are out: what is still queued or held goes on.
    while let Ok(msg) = queue.recv() {
        held.push_back((Instant::now(), msg));
    }
    for (_, msg) in held {
        did.delayed += 1;
        verdict(&mut queue, msg, nfq::Verdict::Accept)?;
    }
    Ok(did)
}
