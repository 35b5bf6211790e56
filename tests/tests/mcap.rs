//! Every run writes `runs/<id>/run.mcap` beside its log: read back here with the `mcap`
//! crate (as Foxglove or the `mcap` CLI would): every channel present with the schemas
//! named in `cdhrm_runlog::mcap`, one message per shown sample on the per-topic
//! channels (every TOPIC_EVERY_TICKS-th tick), 3D at TF_HZ, the true end-effector frame where hal-sim
//! says the tip is, the config as metadata and attachment; a truncated copy read up to
//! its last complete chunk; and a report made from the MCAP alone.

use cdhrm_runlog::log::{self, Record};
use cdhrm_runlog::mcap::{
    self as run_mcap, CABLES_EVERY_TICKS, FRAME_TRANSFORMS, LOG, SCENE_UPDATE, TOPICS, TOPIC_EVERY_TICKS,
};
use cdhrm_system_tests::{bin_dir, launch, scratch, summary};
use std::collections::BTreeMap;

fn kind_of(r: &Record) -> &'static str {
    run_mcap::split(r).0
}

#[test]
fn a_lockstep_run_writes_an_mcap_the_readers_open() {
    let dir = scratch("mcap");
    let config = dir.join("config.toml");
    // With the external tracker, so that every topic has samples to show.
    std::fs::write(&config, "[planner]\nsettle_s = 0.1\n[tracker]\npresent = true\n").unwrap();
    let out = launch(&dir, "m", &["--lockstep", "--config", config.to_str().unwrap(), "--text", "Z", "--json"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "launch failed: {stderr}");
    let run = dir.join("m");

    // `--json`: one line on stdout with the run, its exit and the report's headline;
    // and no colour codes where no terminal reads (the launcher's pipe, the logs).
    let line: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON summary on stdout");
    assert_eq!(line["exit_code"], 0);
    assert_eq!(line["exit"], "done");
    assert_eq!(line["run_dir"], run.display().to_string());
    assert_eq!(line["report"]["max_cable_rmse_m"], summary(&run)["max_cable_rmse_m"]);
    assert!(!stderr.contains('\u{1b}'), "colour codes in a pipe");
    for log in ["recorder.log", "servo.log", "hal-sim.log", "kinematics.log", "planner.log"] {
        let text = std::fs::read_to_string(run.join(log)).unwrap();
        assert!(!text.contains('\u{1b}'), "colour codes in {log}");
    }
    let bytes = std::fs::read(run.join("run.mcap")).expect("run.mcap written");
    let logged = log::read(&run.join("log.bin")).unwrap();

    // Channels, schemas and counts.
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut schemas: BTreeMap<String, String> = BTreeMap::new();
    let mut true_tip: BTreeMap<u64, [f64; 3]> = BTreeMap::new();
    let mut fields_of: BTreeMap<String, std::collections::BTreeSet<String>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let m = m.expect("every message of a complete file reads");
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        let schema = m.channel.schema.as_ref().map_or(String::new(), |s| s.name.clone());
        schemas.insert(m.channel.topic.clone(), schema);
        if let Ok(serde_json::Value::Object(o)) = serde_json::from_slice::<serde_json::Value>(&m.data) {
            fields_of.entry(m.channel.topic.clone()).or_insert_with(|| o.keys().cloned().collect());
        }
        if m.channel.topic == "/tf" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            for t in v["transforms"].as_array().unwrap() {
                if t["child_frame_id"] == "true/end_effector" {
                    let tick = (t["timestamp"]["sec"].as_u64().unwrap() * 1_000_000_000
                        + t["timestamp"]["nsec"].as_u64().unwrap())
                        / 1_000_000;
                    let p = &t["translation"];
                    true_tip.insert(tick, ["x", "y", "z"].map(|c| p[c].as_f64().unwrap()));
                }
            }
        }
    }
    let mut per_kind: BTreeMap<&str, u64> = BTreeMap::new();
    let mut shown_per_kind: BTreeMap<&str, u64> = BTreeMap::new();
    for r in &logged.records {
        *per_kind.entry(kind_of(r)).or_default() += 1;
        *shown_per_kind.entry(kind_of(r)).or_default() += u64::from(run_mcap::shown(r));
    }
    for &(kind, topic) in TOPICS.iter() {
        let n = shown_per_kind.get(kind).copied().unwrap_or(0);
        assert!(n > 0, "the log has no {kind} records");
        if !matches!(kind, "Pose" | "Health" | "Tip") {
            let all = per_kind[kind];
            // (The lockstep clock says a tick again when nobody answered it in time.)
            let expected = all as f64 / TOPIC_EVERY_TICKS as f64;
            assert!((n as f64 - expected).abs() <= 0.01 * expected + 3.0, "{kind}: {n} of {all} shown");
        }
        assert_eq!(counts.get(topic).copied(), Some(n), "{topic}: one message per shown {kind} sample");
        assert_eq!(schemas[topic], format!("cdhrm.{kind}"));
    }
    assert_eq!(schemas["/tf"], FRAME_TRANSFORMS);
    assert_eq!(schemas["/scene"], SCENE_UPDATE);
    assert_eq!(schemas["/log"], LOG);
    // The scene once, then the true cables with every true /tf of a CABLES_EVERY_TICKS-th tick.
    let cable_updates = true_tip.keys().filter(|t| *t % CABLES_EVERY_TICKS == 0).count() as u64;
    assert!(cable_updates > 0, "no cables drawn");
    assert_eq!(counts["/scene"], 1 + cable_updates);
    assert!(counts["/log"] >= 5, "every process's start is logged: {}", counts["/log"]);
    let truth_ticks = per_kind["Truth"];
    let tf_every = run_mcap::tf_every_ticks(&cdhrm_shared::Config::default());
    let expected = truth_ticks / tf_every;
    assert!(
        true_tip.len() as u64 >= expected - 1 && true_tip.len() as u64 <= expected + 1,
        "true frames every {tf_every} ticks: {} for {truth_ticks} ticks",
        true_tip.len()
    );

    // The Foxglove layout in docs/ plots fields these channels have.
    let layout: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/foxglove/cdhrm-layout.json")).unwrap(),
    )
    .unwrap();
    for (id, panel) in layout["configById"].as_object().unwrap() {
        for path in panel["paths"].as_array().into_iter().flatten() {
            let value = path["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').unwrap();
            let field = field.split('[').next().unwrap();
            assert!(fields_of.get(topic).is_some_and(|f| f.contains(field)), "{id} plots {value}: no such field");
        }
        for topic in panel["topics"]
            .as_object()
            .into_iter()
            .flatten()
            .map(|(t, _)| t)
            .chain(panel["topicToRender"].as_str().map(String::from).as_ref())
        {
            assert!(counts.contains_key(topic.as_str()), "{id} shows {topic}: no such channel");
        }
    }

    // The true end-effector frame is eq 7 of hal-sim's angles: where hal-sim says the tip is.
    let mut compared = 0;
    for r in &logged.records {
        if let Record::Truth { tick, position, .. } = r {
            if let Some(tip) = true_tip.get(tick) {
                let d = (0..3).map(|i| (tip[i] - position[i]).abs()).fold(0.0, f64::max);
                assert!(d < 1e-9, "tick {tick}: frame {tip:?} vs truth {position:?}");
                compared += 1;
            }
        }
    }
    assert!(compared as u64 >= expected - 1, "only {compared} frames compared");

    // The config, as metadata and attachment, indexed in the summary.
    let s = mcap::Summary::read(&bytes).unwrap().expect("a clean stop writes the summary");
    // Written unchunked during the run, indexed by the launcher after it: viewers seek.
    assert!(s.chunk_indexes.len() > 1, "{} chunks indexed", s.chunk_indexes.len());
    assert!(s.attachment_indexes.iter().any(|a| a.name == "config.toml"));
    assert!(s.metadata_indexes.iter().any(|m| m.name == "config"));

    // Read back as a run log: the same records as log.bin, decimated.
    let shown: Vec<Record> = logged.records.iter().filter(|r| run_mcap::shown(r)).cloned().collect();
    let back = run_mcap::read(&run.join("run.mcap")).unwrap();
    assert!(back.torn.is_none(), "{:?}", back.torn);
    assert_eq!(back.records, shown);
    assert_eq!(back.header.config_toml, logged.header.config_toml);

    // A truncated copy (a SIGKILLed recorder's file, a copy cut short) reads up to its
    // last complete chunk: a prefix of the records, and says where it stopped.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let partial = run_mcap::read(&cut).unwrap();
    assert!(partial.torn.is_some(), "a cut file is reported torn");
    let n = partial.records.len();
    assert!(n > shown.len() / 3, "only {n} of {} records before the cut", shown.len());
    assert_eq!(partial.records[..], shown[..n]);

    // The report from the MCAP alone: the same run, its figures from a tenth of the
    // samples (the cable RMSEs within 10 % of the log's).
    let alone = dir.join("mcap-only");
    std::fs::create_dir_all(&alone).unwrap();
    std::fs::copy(run.join("run.mcap"), alone.join("run.mcap")).unwrap();
    let report = std::process::Command::new(bin_dir().join("cdhrm-report")).arg(&alone).output().unwrap();
    assert!(report.status.success(), "report from the MCAP: {}", String::from_utf8_lossy(&report.stderr));
    let rmse = |dir: &std::path::Path| -> Vec<f64> {
        summary(dir)["per_cable_rmse_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
    };
    let (from_mcap, from_log) = (rmse(&alone), rmse(&run));
    assert_eq!(from_mcap.len(), from_log.len());
    for (c, (m, l)) in from_mcap.iter().zip(&from_log).enumerate() {
        assert!((m - l).abs() <= 0.1 * l, "cable {}: RMSE {m:e} from the MCAP, {l:e} from the log", c + 1);
    }
}
