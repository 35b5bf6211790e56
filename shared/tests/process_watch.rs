//! The process watch: a neighbour found once is followed through its pidfd, so a survey
//! of found neighbours walks no node directory and allocates nothing; a death is told
//! once, before the dead process is even reaped, and a restart is found again.

use cdhrm_shared::transport::{node, survey_domain, ProcessWatch};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Counts this thread's allocations (the test harness's own threads do not count).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|n| n.get())
}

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
    let mut watch = ProcessWatch::new(&domain, &["servo"]);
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
    let mut watch = ProcessWatch::new(&domain, &["planner", "servo"]);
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
