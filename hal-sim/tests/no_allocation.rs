//! The simulated DAQ's side of a tick (faults due, sampling the encoders, applying the
//! servo's command and stepping the drives) allocates nothing: that is the part a real
//! DAQ's driver would run on the control path. The arm's truth solve (`Daq::simulate`,
//! the simulator's physics after the sample is out) still allocates; it is counted and
//! printed here, not asserted.
use cdhrm_hal_sim::daq::Daq;
use cdhrm_shared::{ActuatorCommand, Config};
use cdhrm_test_support::allocations;

/// Counts this thread's allocations (`cdhrm_test_support`).
#[global_allocator]
static ALLOCATOR: cdhrm_test_support::CountingAllocator = cdhrm_test_support::CountingAllocator;

#[test]
fn a_tick_allocates_nothing() {
    let config = Config::default();
    let cables = config.arm.cables();
    let mut daq = Daq::new(&config, &[]).unwrap();
    let mut cmd = ActuatorCommand { cable_count: cables as u32, ..ActuatorCommand::zeroed() };
    cmd.speed_m_s[..cables].fill(0.002);
    cmd.enable[..cables].fill(1);
    let mut per_phase = [0u64; 4];
    for tick in 0..400u64 {
        let t0 = allocations();
        let _ = daq.inject_due(tick);
        let t1 = allocations();
        let _ = daq.sample(tick, tick * 1_000_000);
        let t2 = allocations();
        let _ = daq.simulate(tick, tick * 1_000_000);
        let t3 = allocations();
        cmd.tick = tick;
        let _ = daq.apply(Some((cmd, tick * 1_000_000 + 100_000)), tick * 1_000_000, false, false);
        let t4 = allocations();
        if tick >= 200 {
            for (n, d) in per_phase.iter_mut().zip([t1 - t0, t2 - t1, t3 - t2, t4 - t3]) {
                *n += d;
            }
        }
    }
    let [inject_due, sample, simulate, apply] = per_phase;
    println!("allocations a tick in the arm's truth solve: {:.0}", simulate as f64 / 200.0);
    assert_eq!([inject_due, sample, apply], [0; 3], "allocations in 200 ticks: inject_due, sample, apply");
}
