//! The paper's underwater experiment sets as lockstep scenarios of the real processes:
//! each asserts its outcome (tracking within bounds, no slack cable, the grasp), and the
//! physics checks refuse what the arm could not do before anything starts.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch, summary};

/// The worst cable RMSE a scenario may have: about 3x the most these runs measure
/// (lockstep "Z": SET1 4.39, SET2 4.46, SET3 2.29 µm), well inside the paper's worst,
/// 54.68 µm.
const WORST_RMSE_M: f64 = 13.5e-6;
const MIN_TENSION_N: f64 = 40.0;
/// How far below the planned minimum a cable may run: hal-sim solves each joint's
/// pretension from its sliders, and the servo's µm cable errors move it by ~0.08 N per
/// µm (EA/(L + run)), so the least tension is the plan's give or take a fraction of a
/// newton; never slack.
const PRETENSION_WANDER_N: f64 = 2.0;

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

/// Run a scenario in lockstep writing `text` (short, to keep the test quick).
fn run(dir: &std::path::Path, scenario: &str, text: &str) -> serde_json::Value {
    let out = launch(dir, scenario, &["--lockstep", "--scenario", scenario, "--text", text]);
    assert!(out.status.success(), "{scenario}: {}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&dir.join(scenario));
    for (r, t) in floats(&s["tension_min_n"]).iter().enumerate() {
        assert!(*t >= MIN_TENSION_N - PRETENSION_WANDER_N, "{scenario}: cable {} went down to {t} N", r + 1);
    }
    assert_eq!(s["slack_cable_ticks"], 0, "{scenario}: a cable went slack");
    assert_eq!(s["truth_check_failures"], 0, "{scenario}: hal-sim's truth disagrees with its cables");
    assert!(s["max_cable_rmse_m"].as_f64().unwrap() < WORST_RMSE_M, "{scenario}: {}", s["max_cable_rmse_m"]);
    s
}

#[test]
fn set2_load_barely_changes_the_cable_tracking_of_set1() {
    let dir = scratch("sets12");
    let set1 = run(&dir, "set1", "Z");
    let set2 = run(&dir, "set2", "Z");
    let (r1, r2) = (set1["max_cable_rmse_m"].as_f64().unwrap(), set2["max_cable_rmse_m"].as_f64().unwrap());
    assert!(r2 <= 1.5 * r1, "SET2 worst cable {r2} m vs SET1 {r1} m");
    assert_eq!(set2["load_kg"], 0.5);
    // The load shows in the tensions: SET2's tightest cable carries more.
    let most = |s: &serde_json::Value| floats(&s["tension_max_n"]).into_iter().fold(0.0, f64::max);
    assert!(most(&set2) > most(&set1) + 5.0, "{} vs {}", most(&set2), most(&set1));
}

#[test]
fn set3_grasps_the_object_and_lifts_it_out_of_the_container() {
    let dir = scratch("set3");
    let s = run(&dir, "set3", "-");
    assert_eq!(s["object_grasped_at_end"], true, "{s}");
    assert_eq!(s["object_lifted_out"], true, "{s}");
    // The pose the cables say, the object's load counted from when the jaws take it (as
    // the plant does): 2.9 µm RMS off the truth; counted from the newest task's gripper
    // command, which runs the planner's lead ahead, 44.5 µm.
    let estimate = s["estimate_vs_truth_rms_m"].as_f64().unwrap();
    assert!(estimate < 10e-6, "the estimate is {:.1} µm RMS off the truth", estimate * 1e6);
}

/// `--scenario pipe`: the stage inserts the arm 0.49 m into a bent pipe of 65 mm bore by
/// follow-the-leader, every true joint centre on the true tip's path (Shentu et al.'s
/// shape deviation: mean at most 0.5 %, max at most 2 % of the arm's length), the body
/// inside the bore (nearer its wall than the 26.2 mm between a centred body and the
/// wall) and never closer than the planner's clearance, no contact.
#[test]
fn the_pipe_is_threaded_by_follow_the_leader() {
    let dir = scratch("pipe");
    let out = launch(&dir, "pipe", &["--lockstep", "--scenario", "pipe"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&dir.join("pipe"));
    let f = &s["follow"];
    let (mean, max) =
        (f["shape_deviation_mean_percent"].as_f64().unwrap(), f["shape_deviation_max_percent"].as_f64().unwrap());
    assert!(mean <= 0.5 && max <= 2.0, "shape deviation mean {mean} %, max {max} %");
    assert!(f["stage_travel_m"].as_f64().unwrap() > 0.45, "{f}");
    let clearance = s["obstacle_clearance"]["metres"].as_f64().unwrap();
    assert!((0.01..0.0262).contains(&clearance), "least clearance {clearance} m: {s}");
    assert_eq!(s["obstacle_clearance"]["obstacle"], "pipe");
    assert!(s["safe_stop"].is_null(), "{s}");
    assert!(s["max_cable_rmse_m"].as_f64().unwrap() < WORST_RMSE_M, "{}", s["max_cable_rmse_m"]);
}

/// The stage's drive faulting half-way into the pipe is a servo fault like a cable's:
/// the arm safe-stopped, named "drive fault on the insertion stage", every drive held
/// and the body left where it was in the bore, touching nothing. With the servo
/// watching the cables' drives alone (as it did), the cables went on bending the body
/// for a stage that had stopped, and link 5 touched the bore 4 s later (tick 18 992).
#[test]
fn the_stages_drive_faulting_in_the_pipe_safe_stops_the_arm_naming_the_stage() {
    let dir = scratch("stage-fault");
    let out = launch(&dir, "fault", &["--lockstep", "--scenario", "pipe", "--hw-fault", "drive-fault:stage@15000"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::Faults), "{err}");
    let s = summary(&dir.join("fault"));
    let stop = &s["safe_stop"];
    assert_eq!(
        (stop["process"].as_str(), stop["detail"].as_str()),
        (Some("servo"), Some("drive fault on the insertion stage")),
        "{s}"
    );
    let tick = stop["tick"].as_u64().unwrap();
    assert!((15_000..15_020).contains(&tick), "stopped at tick {tick}");
    let clearance = s["obstacle_clearance"]["metres"].as_f64().unwrap();
    assert!(clearance > 0.01, "the body came within {clearance} m of the bore: {s}");
    // And a stage the arm does not have, or a stage's cable, is refused before anything starts.
    for (fault, why) in [("drive-fault:stage@100", "no insertion stage"), ("cable-break:stage@100", "no cable")] {
        let extra: &[&str] = if why == "no cable" { &["--scenario", "pipe"] } else { &["--text", "Z"] };
        let mut args = vec!["--lockstep", "--hw-fault", fault];
        args.extend_from_slice(extra);
        let out = launch(&dir, "refused", &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::BadConfig), "{fault}: {err}");
        assert!(err.contains(why), "{fault}: {err}");
    }
}

/// An obstacle (`[[scene.obstacle]]`) where the task takes the arm is refused before
/// anything starts, naming the point, the body's part and the obstacle; one the base
/// stands in is a bad config naming the field.
#[test]
fn a_task_through_an_obstacle_is_refused_before_anything_starts() {
    let dir = scratch("obstacles");
    let post = "[[scene.obstacle]]\nkind = \"capsule\"\nname = \"post\"\n\
                from_m = [0.65, 0.0, -0.2]\nto_m = [0.65, 0.0, 0.2]\nradius_m = 0.01\n";
    let base =
        "[[scene.obstacle]]\nkind = \"box\"\nname = \"crate\"\nmin_m = [-0.1, -0.1, -0.1]\nmax_m = [0.1, 0.1, 0.1]\n";
    for (tag, toml, exit, needles) in [
        ("post", post, Exit::Refused, vec!["point 0", "link 5 would run", "obstacle 'post'", "scene.clearance_m"]),
        ("base", base, Exit::BadConfig, vec!["scene.obstacle[0].kind", "box 'crate'", "reaches the arm's base"]),
    ] {
        let config = dir.join(format!("{tag}.toml"));
        std::fs::write(&config, toml).unwrap();
        let out = launch(&dir, tag, &["--lockstep", "--text", "Z", "--config", config.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code().and_then(Exit::from_code), Some(exit), "{tag}: {err}");
        assert!(needles.iter().all(|n| err.contains(n)), "{tag}: {needles:?} in {err}");
        assert!(!dir.join(tag).join("log.bin").exists(), "{tag}: a process was started");
    }
}

#[test]
fn what_the_arm_cannot_hold_or_reach_is_refused_before_anything_starts() {
    let dir = scratch("refusals");
    for (tag, toml, needle) in [
        // 40 kg at the tip: more tension than a cable may carry.
        ("heavy", "[mechanics]\npayload_mass_kg = 40.0\n", "above mechanics.max_tension_n"),
        // A weaker drive cannot pull the loaded cables in.
        (
            "weak",
            "[hardware]\ndrive_current_limit_a = 0.5\n[mechanics]\npayload_mass_kg = 0.5\n",
            "above hardware.drive_current_limit_a",
        ),
    ] {
        let config = dir.join(format!("{tag}.toml"));
        std::fs::write(&config, toml).unwrap();
        // (No --scenario: a scenario's own fields, the payload among them, win over --config.)
        let out = launch(&dir, tag, &["--lockstep", "--text", "Z", "--config", config.to_str().unwrap()]);
        assert_eq!(
            out.status.code().and_then(Exit::from_code),
            Some(Exit::Refused),
            "{tag}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle) && err.contains("cable "), "{tag}: {err}");
        assert!(!dir.join(tag).join("log.bin").exists(), "{tag}: a process was started");
    }
    // An object beside the side wall: the arm would have to touch it to get there.
    let config = dir.join("wall.toml");
    std::fs::write(&config, "[gripper]\nobject_position_m = [0.32, 0.185, -0.41]\n").unwrap();
    let out = launch(&dir, "wall", &["--lockstep", "--scenario", "set3", "--config", config.to_str().unwrap()]);
    assert_eq!(
        out.status.code().and_then(Exit::from_code),
        Some(Exit::Refused),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("would touch a side wall"), "{err}");
}
