//! The live view: a real-time run with `--view`, and a WebSocket client here that speaks
//! the Foxglove protocol (`cdhrm_viewer::client`, subprotocol foxglove.sdk.v1): it gets
//! the server info and the channel advertisements (the MCAP's channels and schemas),
//! subscribes, and decodes frame transforms whose true end-effector is where the run's
//! log has the true tip at the same tick; and the static scene, sent again for it
//! although it connected after the scene first went out.

use cdhrm_runlog::log::{self, Record};
use cdhrm_runlog::mcap::{FRAME_TRANSFORMS, LOG, SCENE_UPDATE, TOPICS};
use cdhrm_system_tests::{bin_dir, scratch};
use cdhrm_viewer::client::{FoxgloveClient, Next};
use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::Duration;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The prototype, then another arm (N = 10, 30 cables, its board placed from its reach;
/// the viewer takes the run's config, so its frames are this arm's). One after the
/// other: two real-time runs at once on two cores would test the machine.
#[test]
fn a_live_run_serves_foxglove_clients_what_the_arm_does() {
    watch_a_live_run("view", &[]);
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/examples/ten-joints.toml");
    watch_a_live_run("view-n10", &["--config", config]);
}

fn watch_a_live_run(tag: &str, extra: &[&str]) {
    let dir = scratch(tag);
    let port = free_port();
    let stderr = std::fs::File::create(dir.join("launch.log")).unwrap();
    let mut launcher = Command::new(bin_dir().join("cdhrm-launch"))
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", dir.to_str().unwrap(), "--run-id", "v"])
        .args(["--domain", &format!("test-{tag}-{}", std::process::id())])
        .args(["--text", "Z", "--view", "--view-port", &port.to_string()])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .unwrap();

    let url = format!("ws://127.0.0.1:{port}");
    let mut client = FoxgloveClient::connect(&url, Duration::from_secs(60)).expect("the viewer serves");
    assert!(client.server_name.starts_with("cdhrm"), "server {:?}", client.server_name);
    let schema_of: BTreeMap<String, String> =
        client.channels.iter().map(|c| (c.topic.clone(), c.schema_name.clone())).collect();
    for &(kind, topic) in TOPICS.iter() {
        assert_eq!(schema_of.get(topic).map(String::as_str), Some(format!("cdhrm.{kind}").as_str()), "{topic}");
    }
    assert_eq!(schema_of["/tf"], FRAME_TRANSFORMS);
    assert_eq!(schema_of["/scene"], SCENE_UPDATE);
    assert_eq!(schema_of["/log"], LOG);
    assert!(client.channels.iter().all(|c| c.encoding == "json"));
    assert_eq!(client.subscribe(|t| t == "/tf" || t == "/scene").unwrap(), 2);

    // Until the run ends (the launcher stops the viewer, which closes the connection).
    let (mut true_tip, mut tubes_in_scene) = (BTreeMap::new(), 0);
    loop {
        match client.receive().unwrap() {
            Next::Message(m) if m.topic == "/tf" => {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                for t in v["transforms"].as_array().unwrap() {
                    if t["child_frame_id"] == "true/end_effector" {
                        let p = &t["translation"];
                        true_tip.insert(m.log_time_ns / 1_000_000, ["x", "y", "z"].map(|c| p[c].as_f64().unwrap()));
                    }
                }
            }
            Next::Message(m) => {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                let entities = v["entities"].as_array().unwrap();
                tubes_in_scene += entities.iter().filter(|e| e["id"] == "true/tube1").count();
            }
            Next::Idle => {}
            Next::Closed => break,
        }
        if launcher.try_wait().unwrap().is_some() {
            break;
        }
    }
    let status = launcher.wait().unwrap();
    assert!(status.success(), "launcher: {status}; see {}", dir.join("launch.log").display());
    assert!(tubes_in_scene >= 1, "the static scene was not sent to a client that came after it");

    // The frames follow the arm: the true tip of the log at the same ticks.
    let run = dir.join("v");
    let logged = log::read(&run.join("log.bin")).unwrap();
    let mut compared = 0;
    for r in &logged.records {
        if let Record::Truth { tick, position, .. } = r {
            if let Some(tip) = true_tip.get(tick) {
                let d = (0..3).map(|i| (tip[i] - position[i]).abs()).fold(0.0, f64::max);
                assert!(d < 1e-9, "tick {tick}: live frame {tip:?}, logged truth {position:?}");
                compared += 1;
            }
        }
    }
    let tf_every = cdhrm_runlog::mcap::tf_every_ticks(&logged.header.config().unwrap());
    let task_ticks = logged.records.iter().filter(|r| matches!(r, Record::Truth { .. })).count() as u64;
    assert!(
        compared as u64 >= task_ticks / tf_every / 2,
        "{compared} live frames compared, of {} the run's {task_ticks} ticks had",
        task_ticks / tf_every
    );
    // The tip moved while the client watched (it is not one frame over and over).
    let xs: Vec<f64> = true_tip.values().map(|p| p[1]).collect();
    let spread = xs.iter().cloned().fold(f64::MIN, f64::max) - xs.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread > 0.01, "the live tip moved {spread} m in y");
    assert!(std::fs::read_to_string(run.join("viewer.log")).unwrap().contains("viewer stopped"));
}
