//! `cdhrm-bench ethercat`: the EtherCAT master's frame round trips and its cycle at the
//! clock's rate, against a bare raw-socket ping-pong on the same veth pair in the same
//! run. The emulated drives of each arm (one per cable) answer both; the ping-pong is
//! one broadcast read of one register, sent and awaited by a raw socket with no master
//! in between: the wire and the drives' own answer, the floor under the master's round
//! trip. The master (`cdhrm-hal bench`) exchanges the whole process image each period
//! (one LRW, the DC time's FRMW, the drives' AL status reads: one frame for up to 37
//! drives, two above, one after the other); its frame round trip is each frame's, from
//! its send to its reply, its cycle the whole exchange with the master's own work, and
//! its phase how long after the drives' SYNC0 its frame passed them (the cycle follows
//! the drives' clock, aiming at half a period).
//! Everything is placed as a real-time run places it: the drives as the launcher does
//! (`cdhrm_launcher::hal::drives_realtime`), the master and the ping-pong as the
//! control pair (SCHED_FIFO on the control core).

use crate::bench::{histogram_of, percentiles, Percentiles, RT_CPU, RT_PRIORITY};
use crate::error::{context, failed, ToolError};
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
    /// Each of the master's frames, from its send to its reply.
    pub frame_round_trip_ns: Percentiles,
    /// The master's frame round trip p99 over the bare one's (the target: <= 1.5).
    pub p99_ratio: f64,
    pub frames_per_cycle: f64,
    /// The master's whole exchange of a cycle (its frames and its own work).
    pub cycle_ns: Percentiles,
    /// The cycle's p99 over the bare round trip's.
    pub cycle_p99_ratio: f64,
    /// How long after the drives' SYNC0 the frames passed them (aim: half a period).
    pub after_sync0_ns: Percentiles,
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
fn bare_ping_pong(interface: &str, seconds: f64, rate_hz: f64) -> Result<Vec<u64>, ToolError> {
    let socket = RawSocket::open(interface)?;
    let frame = bare_frame();
    let mut buf = vec![0u8; 1518];
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut out = Vec::new();
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut next = Instant::now();
    while Instant::now() < end {
        let sent = Instant::now();
        socket.send(&frame).map_err(context("ping"))?;
        loop {
            match socket.recv(&mut buf, Duration::from_millis(100)).map_err(context("pong"))? {
                // The answer: our frame, passed by the drives (the source's local bit set).
                Some(n) if n >= 20 && buf[6] & 0x02 != 0 && buf[17] == 0x42 => break,
                Some(_) => continue,
                None => return Err(failed("no answer to a ping within 100 ms")),
            }
        }
        out.push(sent.elapsed().as_nanos() as u64);
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    Ok(out)
}

/// One arm of `joints` (the prototype otherwise) at `rate_hz`.
pub fn measure(
    bin_dir: &Path,
    work: &Path,
    joints: usize,
    rate_hz: f64,
    seconds: f64,
) -> Result<EthercatCase, ToolError> {
    std::fs::create_dir_all(work).map_err(context(work.display()))?;
    let config = work.join(format!("n{joints}.toml"));
    std::fs::write(&config, format!("[arm]\njoints = {joints}\n\n[clock]\nrate_hz = {rate_hz}\n"))
        .map_err(context(config.display()))?;
    let wire = EthercatWire::create("bench")?;
    let log = work.join(format!("n{joints}-drives.log"));
    let domain = format!("ecat-bench-{}", std::process::id());
    let mut args = vec!["--config".to_string(), config.display().to_string(), "--domain".to_string(), domain];
    args.extend(cdhrm_launcher::hal::drives_realtime(RT_PRIORITY));
    let mut drives = crate::netns::spawn_drives(&wire, bin_dir, &args, &log)?;
    let result = (|| {
        let interface = wire.master_if.clone();
        let bare = std::thread::spawn(move || {
            cdhrm_runtime::apply_realtime("bench-ping", Some(RT_PRIORITY), Some(RT_CPU));
            bare_ping_pong(&interface, seconds, rate_hz)
        })
        .join()
        .map_err(|_| failed("the ping-pong thread panicked"))??;
        let out = Command::new(bin_dir.join("cdhrm-hal"))
            .args(["--interface", &wire.master_if, "--config", config.to_str().unwrap_or_default()])
            .args(["bench", "--seconds", &seconds.to_string()])
            .args(crate::bench::rt_args())
            .output()
            .map_err(context("cdhrm-hal bench"))?;
        if !out.status.success() {
            return Err(failed(format!("cdhrm-hal bench: {}", String::from_utf8_lossy(&out.stderr))));
        }
        let m: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(context("cdhrm-hal bench"))?;
        let list = |k: &str| -> Vec<u64> {
            m[k].as_array().map(|a| a.iter().filter_map(|v| v.as_u64()).collect()).unwrap_or_default()
        };
        let (cycles, frames) = (list("round_trips_ns"), list("frame_round_trips_ns"));
        let frames_per_cycle = frames.len() as f64 / cycles.len().max(1) as f64;
        let bare = percentiles(&histogram_of(bare));
        let (cycle, frame) = (percentiles(&histogram_of(cycles)), percentiles(&histogram_of(frames)));
        let u = |k: &str| m[k].as_u64().unwrap_or(0);
        Ok(EthercatCase {
            joints,
            drives: u("drives") as usize,
            rate_hz,
            p99_ratio: frame.p99 as f64 / bare.p99.max(1) as f64,
            cycle_p99_ratio: cycle.p99 as f64 / bare.p99.max(1) as f64,
            bare_round_trip_ns: bare,
            frame_round_trip_ns: frame,
            frames_per_cycle,
            cycle_ns: cycle,
            after_sync0_ns: percentiles(&histogram_of(list("after_sync0_ns"))),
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
        "| N | drives | rate | bare ping-pong p50 / p99 | master frame p50 / p99 | p99 ratio (≤ 1.5) | frames a cycle | master cycle p50 / p99 | cycle / bare p99 | after SYNC0 p50 / p99 | missed cycles | wkc errors |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for c in cases {
        md.push_str(&format!(
            "| {} | {} | {} Hz | {:.0} / {:.0} µs | {:.0} / {:.0} µs | {:.2} | {:.1} | {:.0} / {:.0} µs | {:.2} | {:.0} / {:.0} µs | {} of {} | {} |\n",
            c.joints,
            c.drives,
            c.rate_hz,
            us(c.bare_round_trip_ns.p50),
            us(c.bare_round_trip_ns.p99),
            us(c.frame_round_trip_ns.p50),
            us(c.frame_round_trip_ns.p99),
            c.p99_ratio,
            c.frames_per_cycle,
            us(c.cycle_ns.p50),
            us(c.cycle_ns.p99),
            c.cycle_p99_ratio,
            us(c.after_sync0_ns.p50),
            us(c.after_sync0_ns.p99),
            c.missed_cycles,
            c.cycles,
            c.wkc_errors
        ));
    }
    md
}
