//! `cdhrm-bench ethercat`: the EtherCAT master's frame round trips and its cycle at the
//! clock's rate, against a bare raw-socket ping-pong on the same veth pair in the same
//! run. The emulated drives of each arm (one per cable) answer both; the ping-pong is
//! one broadcast read of one register, sent and awaited by a raw socket with no master
//! in between: the wire and the drives' own answer, the floor under the master's round
//! trip. The master (`cdhrm-hal bench`) exchanges the whole process image each period
//! (one LRW, the DC time's FRMW, the drives' AL status reads).

use crate::bench::{histogram_of, percentiles, Percentiles};
use cdhrm_hal::ethercat::socket::{RawSocket, ETHERTYPE};
use cdhrm_launcher::hal::EthercatWire;
use serde::Serialize;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Serialize)]
pub struct EthercatCase {
    pub joints: usize,
    pub drives: usize,
    pub rate_hz: f64,
    pub bare_round_trip_ns: Percentiles,
    pub master_round_trip_ns: Percentiles,
    /// The master's p99 round trip over the bare one's.
    pub p99_ratio: f64,
    pub cycles: u64,
    pub missed_cycles: u64,
    pub wkc_errors: u64,
    pub foreign_frames: u64,
}

/// A BRD of the ESC type register (0x0000, 1 byte): the smallest frame every drive answers.
fn bare_frame() -> Vec<u8> {
    let mut f = vec![0xFF; 6];
    f.extend_from_slice(&[0x10, 0x10, 0x10, 0x10, 0x10, 0x10]);
    f.extend_from_slice(&ETHERTYPE.to_be_bytes());
    let datagram_len = 10 + 1 + 2;
    f.extend_from_slice(&((datagram_len as u16) | 0x1000).to_le_bytes());
    f.extend_from_slice(&[7, 0x42, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]);
    f.resize(60, 0);
    f
}

/// `seconds` of ping-pongs, one per period of `rate_hz`; each round trip, ns.
fn bare_ping_pong(interface: &str, seconds: f64, rate_hz: f64) -> Result<Vec<u64>, String> {
    let socket = RawSocket::open(interface).map_err(|e| e.to_string())?;
    let frame = bare_frame();
    let mut buf = vec![0u8; 1518];
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut out = Vec::new();
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut next = Instant::now();
    while Instant::now() < end {
        let sent = Instant::now();
        socket.send(&frame).map_err(|e| format!("ping: {e}"))?;
        loop {
            match socket.recv(&mut buf, Duration::from_millis(100)).map_err(|e| format!("pong: {e}"))? {
                // The answer: our frame, passed by the drives (the source's local bit set).
                Some(n) if n >= 20 && buf[6] & 0x02 != 0 && buf[17] == 0x42 => break,
                Some(_) => continue,
                None => return Err("no answer to a ping within 100 ms".into()),
            }
        }
        out.push(sent.elapsed().as_nanos() as u64);
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    Ok(out)
}

/// One arm of `joints` (the prototype otherwise) at `rate_hz`.
pub fn measure(bin_dir: &Path, work: &Path, joints: usize, rate_hz: f64, seconds: f64) -> Result<EthercatCase, String> {
    std::fs::create_dir_all(work).map_err(|e| format!("{}: {e}", work.display()))?;
    let config = work.join(format!("n{joints}.toml"));
    std::fs::write(&config, format!("[arm]\njoints = {joints}\n\n[clock]\nrate_hz = {rate_hz}\n"))
        .map_err(|e| format!("{}: {e}", config.display()))?;
    let wire = EthercatWire::create("bench")?;
    let log = work.join(format!("n{joints}-drives.log"));
    let domain = format!("ecat-bench-{}", std::process::id());
    let args = ["--config".to_string(), config.display().to_string(), "--domain".to_string(), domain];
    let mut drives = crate::netns::spawn_drives(&wire, bin_dir, &args, &log)?;
    let result = (|| {
        let bare = bare_ping_pong(&wire.master_if, seconds, rate_hz)?;
        let out = Command::new(bin_dir.join("cdhrm-hal"))
            .args(["--interface", &wire.master_if, "--config", config.to_str().unwrap_or_default()])
            .args(["bench", "--seconds", &seconds.to_string()])
            .output()
            .map_err(|e| format!("cdhrm-hal bench: {e}"))?;
        if !out.status.success() {
            return Err(format!("cdhrm-hal bench: {}", String::from_utf8_lossy(&out.stderr)));
        }
        let m: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(|e| format!("cdhrm-hal bench: {e}"))?;
        let round_trips: Vec<u64> =
            m["round_trips_ns"].as_array().map(|a| a.iter().filter_map(|v| v.as_u64()).collect()).unwrap_or_default();
        let (bare, master) = (percentiles(&histogram_of(bare)), percentiles(&histogram_of(round_trips)));
        let u = |k: &str| m[k].as_u64().unwrap_or(0);
        Ok(EthercatCase {
            joints,
            drives: u("drives") as usize,
            rate_hz,
            p99_ratio: master.p99 as f64 / bare.p99.max(1) as f64,
            bare_round_trip_ns: bare,
            master_round_trip_ns: master,
            cycles: u("cycles"),
            missed_cycles: u("missed"),
            wkc_errors: u("wkc_errors"),
            foreign_frames: u("foreign_frames"),
        })
    })();
    // SIGTERM, so that the drives log what answering cost them before they stop.
    // SAFETY: our own child, not yet reaped.
    unsafe { libc::kill(drives.child().id() as i32, libc::SIGTERM) };
    let _ = drives.child().wait();
    result
}

/// The cases as a markdown table.
pub fn markdown(cases: &[EthercatCase]) -> String {
    let us = |ns: u64| ns as f64 / 1e3;
    let mut md = String::from(
        "| N | drives | rate | bare ping-pong p50 / p99 | master exchange p50 / p99 | p99 ratio | missed cycles | wkc errors |\n|---|---|---|---|---|---|---|---|\n",
    );
    for c in cases {
        md.push_str(&format!(
            "| {} | {} | {} Hz | {:.0} / {:.0} µs | {:.0} / {:.0} µs | {:.2} | {} of {} | {} |\n",
            c.joints,
            c.drives,
            c.rate_hz,
            us(c.bare_round_trip_ns.p50),
            us(c.bare_round_trip_ns.p99),
            us(c.master_round_trip_ns.p50),
            us(c.master_round_trip_ns.p99),
            c.p99_ratio,
            c.missed_cycles,
            c.cycles,
            c.wkc_errors
        ));
    }
    md
}
