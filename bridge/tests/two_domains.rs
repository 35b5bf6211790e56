//! Two bridges, each in its own iceoryx2 domain, joined over Zenoh on loopback: the only
//! path between the two domains is the link. Samples cross unchanged and only the way
//! the split says; the peer's processes and the link itself are seen alive and dead
//! through Zenoh's liveliness; a peer of another config is refused.

use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{node, Inbox, Outbox};
use cdhrm_shared::{Config, Health, LinkStatus, Payload, ProcessKind, SensorFeedback, TaskSetpoint, MAX_CABLES};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const DEADLINE: Duration = Duration::from_secs(20);

/// One test at a time (each starts and kills bridges: their links' timing is the point).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A bridge process, SIGKILLed if a failed assertion leaves it running.
struct Running(Option<Child>);

impl Running {
    fn take(mut self) -> Child {
        self.0.take().unwrap()
    }

    /// SIGKILL it now and reap it.
    fn kill(&mut self) {
        let mut child = self.0.take().unwrap();
        child.kill().unwrap();
        child.wait().unwrap();
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Not a test: a process holding a node named by `CDHRM_HOLD_NODE` ("domain/process")
/// until killed (this binary again), standing for one of a host's processes.
#[test]
#[ignore = "run by the tests here as a host's process"]
fn hold_a_node() {
    let Ok(name) = std::env::var("CDHRM_HOLD_NODE") else { return };
    let (domain, process) = name.split_once('/').expect("domain/process");
    let _node = node(domain, process).expect("node");
    loop {
        std::thread::park();
    }
}

fn process_with_node(domain: &str, process: &str) -> Running {
    let child = Command::new(std::env::current_exe().unwrap())
        .args(["hold_a_node", "--exact", "--ignored", "--nocapture"])
        .env("CDHRM_HOLD_NODE", format!("{domain}/{process}"))
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    Running(Some(child))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A bridge of `host` in `domain`, listening or connecting on `port`.
fn bridge(domain: &str, host: &str, endpoint: (&str, u16), config: Option<&std::path::Path>) -> Child {
    let mut command = Command::new(env!("CARGO_BIN_EXE_cdhrm-bridge"));
    command.args(["--domain", domain, "--host", host, endpoint.0, &format!("tcp/127.0.0.1:{}", endpoint.1)]);
    command.args(["--link", domain]);
    if let Some(config) = config {
        command.arg("--config").arg(config);
    }
    command.stderr(Stdio::piped()).spawn().unwrap()
}

/// Stop `child` as the launcher does (SIGTERM) and wait for it.
fn stop(child: Child) -> std::process::Output {
    // SAFETY: a plain kill(2) of our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    wait_exit(child, "stop on SIGTERM")
}

/// Wait for `child` to exit by itself (SIGKILLed after the deadline, and failed).
fn wait_exit(mut child: Child, what: &str) -> std::process::Output {
    let deadline = Instant::now() + DEADLINE;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() >= deadline {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!("the bridge did not {what} within {DEADLINE:?}: {}", String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}

/// Wait (polling its inbox) until the newest LinkStatus satisfies `ok`; that status.
fn await_link(inbox: &Inbox<LinkStatus>, what: &str, ok: impl Fn(&LinkStatus) -> bool) -> LinkStatus {
    let (deadline, mut last) = (Instant::now() + DEADLINE, None);
    loop {
        while let Some(status) = inbox.try_recv().unwrap() {
            if ok(&status) {
                return status;
            }
            last = Some(status);
        }
        assert!(Instant::now() < deadline, "no link status with {what} within {DEADLINE:?}; the last: {last:?}");
        inbox.wait(Duration::from_millis(5)).unwrap();
    }
}

/// Receive until `count` samples came or the deadline passed.
fn receive<T: Payload + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(inbox: &Inbox<T>, count: usize) -> Vec<T> {
    receive_for(inbox, count, DEADLINE)
}

/// Receive until `count` samples came or `wait` passed.
fn receive_for<T: Payload + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    inbox: &Inbox<T>,
    count: usize,
    wait: Duration,
) -> Vec<T> {
    let (mut got, deadline) = (Vec::new(), Instant::now() + wait);
    while got.len() < count && Instant::now() < deadline {
        match inbox.try_recv().unwrap() {
            Some(s) => got.push(s),
            None => {
                inbox.wait(Duration::from_millis(5)).unwrap();
            }
        }
    }
    got
}

#[test]
fn samples_cross_unchanged_the_way_the_split_says_and_lives_cross_as_tokens() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (operator_domain, base_domain) = (format!("bro{}", std::process::id()), format!("brb{}", std::process::id()));
    let port = free_port();
    // The same link name on both sides: the base's.
    let link = base_domain.clone();
    let mut op = Command::new(env!("CARGO_BIN_EXE_cdhrm-bridge"));
    op.args(["--domain", &operator_domain, "--host", "operator", "--link", &link]);
    op.args(["--listen", &format!("tcp/127.0.0.1:{port}")]);
    let operator = Running(Some(op.stderr(Stdio::piped()).spawn().unwrap()));
    let base = Running(Some(bridge(&base_domain, "base", ("--connect", port), None)));

    let operator_node = node(&operator_domain, "test").unwrap();
    let base_node = node(&base_domain, "test").unwrap();
    let operator_link = Inbox::<LinkStatus>::polled(&operator_node, &operator_domain, Topic::Link).unwrap();
    let base_link = Inbox::<LinkStatus>::polled(&base_node, &base_domain, Topic::Link).unwrap();
    await_link(&operator_link, "link up", |s| s.link_up == 1);
    await_link(&base_link, "link up", |s| s.link_up == 1);

    // The task toward the arm: every setpoint, as sent.
    let task_out = Outbox::<TaskSetpoint>::new(&operator_node, &operator_domain, Topic::TaskSetpoint).unwrap();
    let task_in = Inbox::<TaskSetpoint>::new(&base_node, &base_domain, Topic::TaskSetpoint).unwrap();
    let sent: Vec<TaskSetpoint> = (0..200)
        .map(|k| TaskSetpoint { tick: 1000 + k, position: [0.9, 0.001 * k as f64, -0.02], ..TaskSetpoint::zeroed() })
        .collect();
    for s in &sent {
        task_out.send(s).unwrap();
    }
    assert_eq!(receive(&task_in, sent.len()), sent, "the task's stream on the base");

    // The arm's feedback toward the operator, its active part as sent.
    let feedback_out = Outbox::<SensorFeedback>::new(&base_node, &base_domain, Topic::SensorFeedback).unwrap();
    let feedback_in = Inbox::<SensorFeedback>::polled(&operator_node, &operator_domain, Topic::SensorFeedback).unwrap();
    let mut feedback = SensorFeedback { tick: 7, cable_count: 24, ..SensorFeedback::zeroed() };
    feedback.displacement = [0.0125; MAX_CABLES];
    for tick in 0..50 {
        feedback.tick = tick;
        feedback_out.send(&feedback).unwrap();
    }
    let got = receive(&feedback_in, 50);
    assert_eq!(got.len(), 50);
    assert!(got.iter().enumerate().all(|(k, f)| *f == SensorFeedback { tick: k as u64, ..feedback.active_copy() }));

    // Health: each host sends only its own processes' (no sample comes back around).
    let health_out = Outbox::<Health>::new(&operator_node, &operator_domain, Topic::Health).unwrap();
    let health_in = Inbox::<Health>::polled(&base_node, &base_domain, Topic::Health).unwrap();
    for (tick, kind) in
        [(1, ProcessKind::Servo), (2, ProcessKind::Planner), (3, ProcessKind::HalSim), (4, ProcessKind::Recorder)]
    {
        health_out.send(&Health { tick, kind: kind as u8, ..Health::zeroed() }).unwrap();
    }
    let got: Vec<u64> = receive(&health_in, 2).iter().map(|h| h.tick).collect();
    assert_eq!(got, vec![2, 4], "the planner's and the recorder's Health only");

    // The base's servo (a process with its node), seen alive and dead through its token.
    let started = Instant::now();
    let mut servo = process_with_node(&base_domain, "servo");
    await_link(&operator_link, "the servo alive", |s| s.remote_alive(ProcessKind::Servo));
    let seen_alive = started.elapsed();
    let died = Instant::now();
    servo.kill();
    let status = await_link(&operator_link, "the servo dead", |s| !s.remote_alive(ProcessKind::Servo));
    assert_eq!(status.link_up, 1, "the servo died; the link is up");
    eprintln!("remote servo seen alive in {seen_alive:?} from its start, dead in {:?}", died.elapsed());

    // The base's bridge SIGKILLed: the link is down on the operator's side, soon.
    let mut base = base.take();
    base.kill().unwrap();
    let killed = Instant::now();
    let _ = base.wait();
    let status = await_link(&operator_link, "the link down", |s| s.link_up == 0);
    let detected = killed.elapsed();
    eprintln!("the base's bridge SIGKILLed: link down on the operator's side in {detected:?}");
    assert!(status.received >= 50 && status.refused == 0, "{status:?}");
    assert!(detected < Duration::from_secs(2), "link down seen after {detected:?} (lease 1 s)");

    let out = stop(operator.take());
    assert!(out.status.success(), "operator bridge: {:?}\n{}", out.status, String::from_utf8_lossy(&out.stderr));
}

#[test]
fn a_peer_of_another_config_is_refused_before_any_sample_crosses() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = format!("brc{}", std::process::id());
    let mut config = Config::default();
    config.clock.rate_hz = 500.0;
    let path = std::env::temp_dir().join(format!("{domain}.toml"));
    std::fs::write(&path, config.to_toml_string()).unwrap();
    let port = free_port();
    let operator = bridge(&format!("{domain}o"), "operator", ("--listen", port), None);
    let mut base = Command::new(env!("CARGO_BIN_EXE_cdhrm-bridge"));
    base.args(["--domain", &format!("{domain}b"), "--host", "base", "--link", &format!("{domain}o")]);
    base.args(["--connect", &format!("tcp/127.0.0.1:{port}")]).arg("--config").arg(&path);
    let base = base.stderr(Stdio::piped()).spawn().unwrap();
    for (side, child) in [("operator", operator), ("base", base)] {
        let out = wait_exit(child, "refuse its peer");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{side}: {stderr}");
        assert!(stderr.contains("another config") && stderr.contains("same config file"), "{side}: {stderr}");
    }
    let _ = std::fs::remove_file(path);
}

/// A CA and, signed by it, a certificate and key for each of `names` (valid for
/// localhost), as PEM files in `dir`: (ca, [(cert, key)]).
fn certificates(
    dir: &std::path::Path,
    tag: &str,
    names: &[&str],
) -> (std::path::PathBuf, Vec<(std::path::PathBuf, std::path::PathBuf)>) {
    use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair, KeyUsagePurpose};
    let ca_key = KeyPair::generate().unwrap();
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.distinguished_name.push(DnType::CommonName, format!("cdhrm test CA {tag}"));
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::DigitalSignature];
    let ca_cert = ca_params.self_signed(&ca_key).unwrap();
    let ca_path = dir.join(format!("{tag}-ca.pem"));
    std::fs::write(&ca_path, ca_cert.pem()).unwrap();
    let issuer = Issuer::new(ca_params, ca_key);
    let leaves = names
        .iter()
        .map(|name| {
            let key = KeyPair::generate().unwrap();
            let mut params = CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
            params.distinguished_name.push(DnType::CommonName, format!("cdhrm {name}"));
            let cert = params.signed_by(&key, &issuer).unwrap();
            let (cert_path, key_path) = (dir.join(format!("{tag}-{name}.pem")), dir.join(format!("{tag}-{name}.key")));
            std::fs::write(&cert_path, cert.pem()).unwrap();
            std::fs::write(&key_path, key.serialize_pem()).unwrap();
            (cert_path, key_path)
        })
        .collect();
    (ca_path, leaves)
}

/// A bridge over mutual TLS: `--listen` or `--connect` on `endpoint`, with this CA and
/// this side's certificate and key.
fn tls_bridge(
    domain: &str,
    host: &str,
    link: &str,
    endpoint: (&str, &str),
    files: (&std::path::Path, &std::path::Path, &std::path::Path),
) -> Running {
    let mut command = Command::new(env!("CARGO_BIN_EXE_cdhrm-bridge"));
    command.args(["--domain", domain, "--host", host, "--link", link, endpoint.0, endpoint.1]);
    command.arg("--tls-ca").arg(files.0).arg("--tls-cert").arg(files.1).arg("--tls-key").arg(files.2);
    Running(Some(command.stderr(Stdio::piped()).spawn().unwrap()))
}

#[test]
fn the_link_runs_over_mutual_tls() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let id = std::process::id();
    let dir = std::env::temp_dir().join(format!("cdhrm-tls-{id}"));
    std::fs::create_dir_all(&dir).unwrap();
    let (ca, leaves) = certificates(&dir, "ours", &["operator", "base"]);
    let (operator_domain, base_domain, link) = (format!("tlo{id}"), format!("tlb{id}"), format!("tls{id}"));
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let operator =
        tls_bridge(&operator_domain, "operator", &link, ("--listen", &endpoint), (&ca, &leaves[0].0, &leaves[0].1));
    let base = tls_bridge(&base_domain, "base", &link, ("--connect", &endpoint), (&ca, &leaves[1].0, &leaves[1].1));
    let (operator_node, base_node) = (node(&operator_domain, "test").unwrap(), node(&base_domain, "test").unwrap());
    let operator_link = Inbox::<LinkStatus>::polled(&operator_node, &operator_domain, Topic::Link).unwrap();
    let base_link = Inbox::<LinkStatus>::polled(&base_node, &base_domain, Topic::Link).unwrap();
    await_link(&operator_link, "link up over TLS", |s| s.link_up == 1);
    await_link(&base_link, "link up over TLS", |s| s.link_up == 1);
    let task_out = Outbox::<TaskSetpoint>::new(&operator_node, &operator_domain, Topic::TaskSetpoint).unwrap();
    let task_in = Inbox::<TaskSetpoint>::new(&base_node, &base_domain, Topic::TaskSetpoint).unwrap();
    let sent: Vec<TaskSetpoint> = (0..50)
        .map(|k| TaskSetpoint { tick: k, position: [0.8, 0.0, 0.001 * k as f64], ..TaskSetpoint::zeroed() })
        .collect();
    // A TLS link here has been seen to drop once soon after it came up (both of its
    // ends saw the connection close; Zenoh reconnects at once), losing what was sent
    // then: the stream is sent again on the new link, at most twice, and the drop said.
    let mut drops = 0;
    loop {
        // At the stream's own pace, one a tick (1 kHz), not in one burst: the base echoes
        // each setpoint's send time as it delivers it, express and droppable (a lost echo
        // is a lost figure, never a held-back sample), and 50 echoes at once overflowed
        // Zenoh's real-time queue (2 batches, 1 ms before a drop) over TLS here: 23-27 of
        // 50 came back in 3 runs of 10 (and the round trips' check below failed).
        for s in &sent {
            task_out.send(s).unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        let got = receive_for(&task_in, sent.len(), Duration::from_secs(3));
        if got == sent {
            break;
        }
        let dropped = std::iter::from_fn(|| base_link.try_recv().unwrap()).any(|s| s.link_up == 0);
        let what = format!("{} of {} received, the link dropped meanwhile: {dropped}", got.len(), sent.len());
        if !(dropped && drops < 2) {
            let logs = [("base", base), ("operator", operator)].map(|(side, bridge)| {
                format!("{side} bridge:\n{}", String::from_utf8_lossy(&stop(bridge.take()).stderr))
            });
            panic!("the task's stream over TLS: {what}\n{}", logs.join("\n"));
        }
        drops += 1;
        eprintln!("the task's stream over TLS: {what}; sent again");
        await_link(&base_link, "the link up again", |s| s.link_up == 1);
        while task_in.try_recv().unwrap().is_some() {}
    }
    // The setpoints' send times came back: the round trip, on the operator's clock (an
    // echo may be dropped, never held back: the first few can go before the operator's
    // echo subscription is known on the base's side).
    let status = await_link(&operator_link, "the setpoints' round trips", |s| s.round_trips >= 40);
    assert!(status.round_trip_p50_ns > 0 && status.round_trip_p99_ns >= status.round_trip_p50_ns, "{status:?}");
    eprintln!(
        "over TLS on loopback: round trip p50 {} µs, p99 {} µs",
        status.round_trip_p50_ns / 1000,
        status.round_trip_p99_ns / 1000
    );
    for (side, bridge) in [("base", base), ("operator", operator)] {
        let out = stop(bridge.take());
        assert!(out.status.success(), "{side} bridge: {:?}\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    }
    let _ = std::fs::remove_dir_all(&dir);
}
