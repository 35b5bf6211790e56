//! The one time base every stage stamps its samples with.

/// Nanoseconds of `CLOCK_MONOTONIC`. Every process reads the same kernel clock, so
/// stamps taken in different processes can be subtracted to get a stage latency.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until `deadline_ns` on `CLOCK_MONOTONIC` (an absolute deadline, so a periodic
/// loop does not drift by its own work). An interrupted sleep just returns early; the
/// caller re-reads the clock.
pub fn sleep_until(deadline_ns: u64) {
    let ts =
        libc::timespec { tv_sec: (deadline_ns / 1_000_000_000) as i64, tv_nsec: (deadline_ns % 1_000_000_000) as i64 };
    // SAFETY: a valid timespec; a null remainder pointer is allowed with TIMER_ABSTIME.
    unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
}
