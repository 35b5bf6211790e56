//! Start-up rules: a domain left behind by a crash of everything is cleaned and starts
//! normally; a domain with a live run is refused.

use cdhrm_runtime::RunArgs;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{node, survey_domain, Inbox};
use cdhrm_shared::Exit;
use cdhrm_shared::{Health, ProcessState};
use cdhrm_system_tests::{bin_dir, scratch, summary};
use std::process::Command;
use std::time::Duration;

#[test]
fn second_launch_in_a_live_domain_is_refused() {
    let dir = scratch("busy");
    let domain = format!("test-busy-{}", std::process::id());
    // A live node of another run in the domain (this test process holds it).
    let _other = node(&domain, "hal-sim").unwrap();
    let out = Command::new(bin_dir().join("cdhrm-launch"))
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", dir.to_str().unwrap(), "--run-id", "second"])
        .args(["--domain", &domain, "--lockstep"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code().and_then(Exit::from_code),
        Some(Exit::DomainBusy),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("domain {domain} is in use")) && err.contains(&format!("{domain}/hal-sim")), "{err}");
    assert!(!dir.join("second").join("log.bin").exists(), "nothing may start");
}

#[test]
fn start_up_after_everything_was_sigkilled_cleans_up_and_runs() {
    let dir = scratch("crash");
    let domain = format!("test-crash-{}", std::process::id());
    let run = RunArgs { domain: domain.clone(), config: None, lockstep: true, wakeup: Default::default() };
    // A real hal-sim in the domain: wait (blocking, on its Health) until it is up, then
    // SIGKILL it, so its node and shared memory are left behind as after a crash.
    let watcher = node(&domain, "test-watcher").unwrap();
    let health = Inbox::<Health>::new(&watcher, &domain, Topic::Health).unwrap();
    let mut victim = Command::new(bin_dir().join("cdhrm-hal-sim"))
        .args(["--domain", &run.domain, "--lockstep"])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let ready = loop {
        if let Some(h) = health.try_recv().unwrap() {
            if h.pid == victim.id() && h.state == ProcessState::Ready as u8 {
                break true;
            }
            continue;
        }
        if victim.try_wait().unwrap().is_some() {
            break false;
        }
        health.wait(Duration::from_secs(10)).unwrap();
    };
    assert!(ready, "hal-sim did not come up");
    drop(health);
    drop(watcher);
    victim.kill().unwrap(); // SIGKILL
    victim.wait().unwrap(); // reaped: now iceoryx2 sees its node as dead
    let before = survey_domain(&domain, false).unwrap();
    assert!(before.alive.is_empty(), "{before:?}");
    assert_eq!(before.dead, vec![format!("{domain}/hal-sim")], "the crash left a dead node behind");

    let out = Command::new(bin_dir().join("cdhrm-launch"))
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", dir.to_str().unwrap(), "--run-id", "after"])
        .args(["--domain", &domain, "--lockstep", "--text", "-"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // The launcher removes the dead node's resources (and says so) unless another
    // process's iceoryx2 got to them first, which it also does for dead nodes it meets;
    // either way the domain is clean afterwards and the run was normal.
    let after = survey_domain(&domain, false).unwrap();
    assert!(after.dead.is_empty() && after.alive.is_empty(), "{after:?}\n{err}");
    assert_eq!(summary(&dir.join("after"))["watchdog_trips"], 0);
}

#[test]
fn bad_options_are_refused_before_anything_starts() {
    let dir = scratch("bad-options");
    let missing = dir.join("missing.csv").display().to_string();
    let cases = [
        (["--hw-fault", "motor-stal:3@10"], "--hw-fault = 'motor-stal:3@10'", "'motor-stal'"),
        (["--hw-fault", "motor-stall:99@10"], "--hw-fault = 'motor-stall:99@10'", "cable 99 is beyond"),
        (["--inject", "kill:servoo@10"], "--inject = 'kill:servoo@10'", "no process 'servoo'"),
        (["--waypoints", missing.as_str()], "--waypoints", "no such file"),
    ];
    for (option, names, why) in cases {
        let out = cdhrm_system_tests::launch(&dir, "bad", &["--lockstep", option[0], option[1]]);
        assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::BadConfig), "{option:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(names) && err.contains(why), "{option:?}: {err}");
        assert!(!dir.join("bad").join("log.bin").exists(), "{option:?}: nothing may start");
    }
}
