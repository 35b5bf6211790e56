//! The process watch: a neighbour found once is followed through its pidfd, so a survey
//! of found neighbours walks no node directory and allocates nothing; a death is told
//! once, before the dead process is even reaped, and a restart is found again; a missing
//! one is walked for at most as often as the watch is told.

use cdhrm_shared::transport::{node, survey_domain, ProcessWatch};
use cdhrm_test_support::allocations;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Counts this thread's allocations (`cdhrm_test_support`).
#[global_allocator]
static ALLOCATOR: cdhrm_test_support::CountingAllocator = cdhrm_test_support::CountingAllocator;

/// Not a test: the neighbour process the tests start (this binary again), holding a node
/// named by `CDHRM_HOLD_NODE` ("domain/process") until it is killed.
#[test]
#[ignore = "run by the tests below as their neighbour process"]
fn hold_a_node() {
    let Ok(name) = std::env::var("CDHRM_HOLD_NODE") else { return };
    let (domain, process) = name.split_once('/').expect("domain/process");
    let _node = node(domain, process).expect("node");
    loop {
        std::thread::park();
    }
}

fn neighbour(domain: &str, process: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["hold_a_node", "--exact", "--ignored", "--nocapture"])
        .env("CDHRM_HOLD_NODE", format!("{domain}/{process}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// Survey until `name` is alive (the neighbour's start-up, bounded).
fn until_alive(watch: &mut ProcessWatch, name: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !watch.alive(name) {
        assert!(watch.survey().is_empty(), "a death before {name} was ever seen");
        assert!(Instant::now() < deadline, "{name} never came alive");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_found_neighbour_is_followed_without_walking_the_node_directory() {
    let domain = format!("watch-found-{}", std::process::id());
    let _servo = node(&domain, "servo").unwrap();
    let mut watch = ProcessWatch::new(&domain, &["servo"], Duration::ZERO);
    assert!(watch.survey().is_empty());
    assert!(watch.alive("servo"), "this process's own servo node not found");
    let before = allocations();
    for _ in 0..1000 {
        assert!(watch.survey().is_empty());
    }
    assert_eq!(allocations() - before, 0, "allocations in 1000 surveys of a found neighbour");
    assert!(watch.alive("servo"));
}

#[test]
fn a_death_is_told_once_before_it_is_reaped_and_a_restart_is_found() {
    let domain = format!("watch-death-{}", std::process::id());
    let mut watch = ProcessWatch::new(&domain, &["planner", "servo"], Duration::ZERO);
    let mut first = neighbour(&domain, "servo");
    until_alive(&mut watch, "servo");
    assert!(!watch.alive("planner"));

    // SIGKILL and not reaped yet: a zombie, which a pid check alone would take as alive.
    first.kill().unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let dead = loop {
        let dead = watch.survey();
        if !dead.is_empty() || Instant::now() > deadline {
            break dead;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(dead, ["servo"], "the killed servo's death");
    assert!(!watch.alive("servo"));
    for _ in 0..20 {
        assert!(watch.survey().is_empty(), "a death told twice");
    }
    first.wait().unwrap();

    let mut second = neighbour(&domain, "servo");
    until_alive(&mut watch, "servo");
    second.kill().unwrap();
    second.wait().unwrap();
    assert_eq!(watch.survey(), ["servo"], "the restarted servo's death");
    let _ = survey_domain(&domain, true);
}

#[test]
fn a_missing_neighbour_is_walked_for_at_most_as_often_as_asked() {
    let domain = format!("watch-missing-{}", std::process::id());
    let _planner = node(&domain, "planner").unwrap();
    let mut often = ProcessWatch::new(&domain, &["servo"], Duration::ZERO);
    let mut seldom = ProcessWatch::new(&domain, &["servo"], Duration::from_secs(3600));
    let walks = |watch: &mut ProcessWatch| {
        let before = allocations();
        for _ in 0..10 {
            assert!(watch.survey().is_empty());
        }
        allocations() - before
    };
    assert!(walks(&mut often) > 0, "surveys for a missing servo allocated nothing: no walk observed");
    let first = allocations();
    assert!(seldom.survey().is_empty());
    assert!(allocations() > first, "the first survey walked nothing");
    assert_eq!(walks(&mut seldom), 0, "a watch asked to walk hourly walked again at once");

    // Found by the next walk: the servo starts, and the hourly watch does not see it until
    // it may walk again; the eager one does.
    let _servo = node(&domain, "servo").unwrap();
    assert!(often.survey().is_empty() && often.alive("servo") && often.all_found());
    assert!(seldom.survey().is_empty() && !seldom.alive("servo"));
}

#[test]
fn a_neighbour_adopted_by_its_pid_is_followed_without_a_walk() {
    let domain = format!("watch-adopted-{}", std::process::id());
    // An hourly walk, made now, before the neighbour runs: it is not found by walking.
    let mut watch = ProcessWatch::new(&domain, &["servo"], Duration::from_secs(3600));
    assert!(watch.survey().is_empty() && !watch.alive("servo"));
    let mut servo = neighbour(&domain, "servo");
    let pid = servo.id() as i32;
    watch.adopt("servo", pid);
    assert!(watch.alive("servo") && watch.all_found());
    servo.kill().unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let dead = loop {
        let dead = watch.survey();
        if !dead.is_empty() || Instant::now() > deadline {
            break dead;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(dead, ["servo"], "the adopted servo's death");
    // A late word from the dead process (its last Health, say) does not bring it back.
    watch.adopt("servo", pid);
    assert!(!watch.alive("servo"));
    servo.wait().unwrap();
}
