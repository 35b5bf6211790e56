//! The run's `report.md`: the run's figures, the paper's Tables 3 and 4, the end-effector
//! error, the tensions, the grasp, and the plots.

use crate::{Summary, TRUTH_CHECK_TOLERANCE_M};
use cdhrm_shared::Config;
use std::fmt::Write as _;

/// The paper's Table 3 range (per joint, board writing and SET1-3), in 1e-4 cm = µm.
const PAPER_RMSE_RANGE_UM: (f64, f64) = (7.45, 54.68);

fn um(m: f64) -> f64 {
    m * 1e6
}

/// The report in markdown; `task` in words (the run's `task.json`), or else from the config.
pub(crate) fn markdown(s: &Summary, config: &Config, task: Option<&str>) -> String {
    let mut md = String::new();
    run_table(&mut md, s, config, task);
    rmse_tables(&mut md, s);
    errors_and_tensions(&mut md, s, config);
    grasp_and_plots(&mut md, s, config);
    md
}

/// The simulated arm: as drawn, or as built from its seed and tolerances (the
/// controller was told only the drawing, so the end-effector error against the truth
/// below is what the deviations cost).
fn plant(config: &Config) -> String {
    match &config.plant.as_built {
        None => "Plant: exactly as drawn in the config.".into(),
        Some(b) => {
            let t = &b.tolerances;
            format!(
                "Plant: as built, seed {} (every hole ±{} mm in radius and ±{}° in angle, every tube length and plate \
                 offset ±{} mm, every encoder zero ±{} mm, every cable's EA ±{} %).",
                b.seed, t.hole_mm, t.angle_deg, t.length_mm, t.zero_mm, t.ea_percent
            )
        }
    }
}

/// The arm the controller knew: the drawing, or `[calibration]`'s, with the largest of
/// each kind of deviation it applied.
fn controller(config: &Config) -> String {
    let Some(c) = &config.calibration else { return "Controller: on the drawing alone.".into() };
    let most = |v: &[f64]| v.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
    let table = |t: &[Vec<f64>]| t.iter().map(|row| most(row)).fold(0.0_f64, f64::max);
    let (least_ea, most_ea) =
        c.stiffness_factor.iter().fold((f64::INFINITY, 0.0_f64), |(lo, hi), f| (lo.min(*f), hi.max(*f)));
    format!(
        "Controller: calibrated ({}): encoder zeros up to {:.3} mm, cable EA {:.3} to {:.3} of the drawing's, tube \
         lengths up to {:.3} mm, plate offsets up to {:.3} mm, holes up to {:.3} mm and {:.3}° off.",
        if c.source.is_empty() { "no source given" } else { &c.source },
        most(&c.encoder_zero_mm),
        least_ea,
        most_ea,
        most(&c.tube_length_mm),
        most(&c.plate_offset_mm),
        table(&c.hole_radius_mm),
        table(&c.hole_angle_deg),
    )
}

/// What ran, on what, with which gains, and the run's counts.
fn run_table(md: &mut String, s: &Summary, config: &Config, task: Option<&str>) {
    let _ = writeln!(md, "# cdhrm run report\n");
    let _ = writeln!(
        md,
        "{}, {} joints / {} cables, {} mode, clock {} Hz, in {} ({} kg/m³), load {} kg. Hardware: {}, servo \
         gains Kp = {}, Kc = {}, Kd = {}, speed feed-forward {}.\n",
        match task {
            Some(task) => task.to_string(),
            None if config.gripper.present => "Grasping the object".to_string(),
            None => format!("Board writing of \"{}\"", config.board.text),
        },
        s.joints,
        s.cables,
        s.mode,
        config.clock.rate_hz,
        if config.mechanics.fluid_density_kg_m3 > 100.0 { "water" } else { "air" },
        config.mechanics.fluid_density_kg_m3,
        config.mechanics.payload_mass_kg,
        s.hardware,
        config.servo.kp,
        config.servo.kc,
        config.servo.kd,
        config.servo.velocity_feedforward
    );
    let _ = writeln!(md, "{}\n", plant(config));
    let _ = writeln!(md, "{}\n", controller(config));
    if let Some(stop) = &s.safe_stop {
        let _ = writeln!(
            md,
            "**The run ended in a safe stop** at t = {:.3} s (tick {}), by {}: {}.\n",
            stop.tick as f64 * config.clock.period_s(),
            stop.tick,
            stop.process,
            stop.detail
        );
    }
    let _ = writeln!(md, "| run | value |\n|---|---|");
    let _ = writeln!(md, "| ticks run | {} ({} in the task) |", s.ticks_run, s.task_ticks);
    let _ = writeln!(
        md,
        "| task: simulated / wall time | {:.2} s / {:.2} s (real-time factor {:.1}) |",
        s.simulated_time_s, s.wall_time_s, s.real_time_factor
    );
    let _ = writeln!(md, "| missed ticks | {} |", s.missed_ticks);
    if s.log_lost_ticks > 0 {
        let _ = writeln!(md, "| ticks the log lacks samples of (the recorder fell behind) | {} |", s.log_lost_ticks);
    }
    let _ = writeln!(md, "| watchdog trips | {} |", s.watchdog_trips);
    let _ = writeln!(md, "| servo hold ticks during the task | {} |", s.hold_ticks_in_task);
    let _ = writeln!(md, "| malformed samples seen (dropped) | {} |", s.malformed_records);
    if let Some(l) = &s.link {
        let _ = writeln!(
            md,
            "| across the link: task setpoints' round trip, bridge to bridge (p50 / p99 / max) | {:.2} / {:.2} / {:.2} ms ({} round trips) |",
            l.round_trip_p50_ms, l.round_trip_p99_ms, l.round_trip_max_ms, l.round_trips
        );
        let _ = writeln!(
            md,
            "| across the link: outages, down time, longest silence; samples sent / received / refused | {}, {:.3} s, {:.0} ms; {} / {} / {} |",
            l.outages, l.down_s, l.longest_silence_ms, l.sent, l.received, l.refused
        );
    }
    let _ = writeln!(
        md,
        "| log frames | {}{}{} |\n",
        s.log_frames,
        s.log_torn_tail.as_ref().map_or(String::new(), |t| format!(" (torn tail: {t})")),
        if s.log_skipped_parts.is_empty() {
            String::new()
        } else {
            format!(" ({} unreadable parts skipped: {})", s.log_skipped_parts.len(), s.log_skipped_parts.join("; "))
        }
    );
}

/// The paper's Table 3 (RMSE per cable and joint) and Table 4 (speed, acceleration,
/// tracking error) for this run.
fn rmse_tables(md: &mut String, s: &Summary) {
    let _ = writeln!(md, "## Table 3: RMSE of cable displacement\n");
    let _ = writeln!(md, "In µm; 1 µm = 1e-4 cm, so the same numbers are the paper's unit (1e-4 cm).\n");
    let _ = writeln!(md, "| joint | cable 1 | cable 2 | cable 3 | joint (RMS of its cables) |\n|---|---|---|---|---|");
    for k in 0..s.joints {
        let c = &s.per_cable_rmse_m[3 * k..3 * k + 3];
        let _ = writeln!(
            md,
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} |",
            k + 1,
            um(c[0]),
            um(c[1]),
            um(c[2]),
            um(s.per_joint_rmse_m[k])
        );
    }
    let _ = writeln!(
        md,
        "\nLargest cable RMSE {:.2} µm. The paper reports {:.2} to {:.2} (1e-4 cm) per joint on the real prototype.\n",
        um(s.max_cable_rmse_m),
        PAPER_RMSE_RANGE_UM.0,
        PAPER_RMSE_RANGE_UM.1
    );
    let _ = writeln!(md, "## Table 4\n\n| | load | peak EE speed | peak EE acceleration | tracking error (% of cable length) |\n|---|---|---|---|---|");
    let _ = writeln!(
        md,
        "| this run | {:.1} kg | {:.3} m/s | {:.2} m/s² | {:.4} % |",
        s.load_kg, s.peak_ee_speed_m_s, s.peak_ee_accel_m_s2, s.tracking_error_percent_of_cable_length
    );
    let _ = writeln!(md, "| paper (largest of its sets) | 0.5 kg | 0.086 m/s | 0.43 m/s² | 0.011 % |\n");
}

/// The end-effector error against truth and estimate, the simulator's own check, and the
/// cables' tensions and the motors' current.
fn errors_and_tensions(md: &mut String, s: &Summary, config: &Config) {
    let _ = writeln!(md, "## End-effector error\n\n| | RMS | max |\n|---|---|---|");
    let _ = writeln!(
        md,
        "| simulator truth vs desired | {:.1} µm | {:.1} µm |",
        um(s.ee_error_truth_rms_m),
        um(s.ee_error_truth_max_m)
    );
    let _ = writeln!(
        md,
        "| cable-based estimate vs desired | {:.1} µm | {:.1} µm |",
        um(s.ee_error_estimate_rms_m),
        um(s.ee_error_estimate_max_m)
    );
    let _ = writeln!(md, "| estimate vs truth (the encoders' 1 µm counts, the drag of the motion as desired rather than as made) | {:.1} µm | |\n", um(s.estimate_vs_truth_rms_m));
    if s.tracker_measurements > 0 {
        let _ = writeln!(
            md,
            "External tracker: {} measurements, {} lost; the tip it measured is {:.1} µm RMS off the desired path, and its own error against the truth is {:.1} µm RMS (3D).\n",
            s.tracker_measurements,
            s.tracker_dropouts,
            um(s.ee_error_tracker_rms_m),
            um(s.tracker_vs_truth_rms_m)
        );
    }
    let _ = writeln!(
        md,
        "Simulator truth, checked apart from the estimator: FK of the true angles reproduces every taut cable's arm-side displacement within {:e} m on {} of {} ticks (worst {:.1e} m); {} ticks had a slack cable.\n",
        TRUTH_CHECK_TOLERANCE_M,
        s.truth_check_ticks - s.truth_check_failures,
        s.truth_check_ticks,
        s.truth_check_worst_m,
        s.slack_cable_ticks
    );
    let _ = writeln!(
        md,
        "## Cable tensions (statics: weight less buoyancy, minimum pretension {} N)\n",
        config.mechanics.min_tension_n
    );
    let _ =
        writeln!(md, "Least – largest over the task, N.\n\n| joint | cable 1 | cable 2 | cable 3 |\n|---|---|---|---|");
    for k in 0..s.joints {
        let cell = |r: usize| format!("{:.1} – {:.1}", s.tension_min_n[r], s.tension_max_n[r]);
        let _ = writeln!(md, "| {} | {} | {} | {} |", k + 1, cell(3 * k), cell(3 * k + 1), cell(3 * k + 2));
    }
    let _ = writeln!(
        md,
        "\nPeak motor current {:.2} A (drive limit {} A).\n",
        s.peak_motor_current_a, config.hardware.drive_current_limit_a
    );
}

/// Where the object ended (a grasping run), the true body's least clearance to the
/// obstacles, and the plots.
fn grasp_and_plots(md: &mut String, s: &Summary, config: &Config) {
    if let Some(f) = &s.follow {
        let _ = writeln!(
            md,
            "## Follow-the-leader\n\nEach true joint centre's distance to the path the true tip swept (the straight \
             arm's axis before it), as a share of the arm's length ({length:.3} m): mean {mean:.3} %, max {max:.3} % \
             ({max_mm:.2} mm, joint {joint} at t = {t:.3} s). The insertion stage travelled {travel:.3} m, {rmse:.1} µm \
             RMS from the servo's reference.\n",
            length = f.arm_length_m,
            mean = f.shape_deviation_mean_percent,
            max = f.shape_deviation_max_percent,
            max_mm = f.shape_deviation_max_m * 1e3,
            joint = f.worst_joint,
            t = f.worst_tick as f64 * config.clock.period_s(),
            travel = f.stage_travel_m,
            rmse = f.stage_rmse_m * 1e6,
        );
    }
    if let Some(c) = &s.obstacle_clearance {
        let how = match c.metres < 0.0 {
            true => format!("**touched**: {:.1} mm into it", -c.metres * 1e3),
            false => format!("{:.1} mm (the planner keeps {} mm)", c.metres * 1e3, config.scene.clearance_m * 1e3),
        };
        let _ = writeln!(
            md,
            "## Obstacles\n\nThe true body's least clearance: {part} to obstacle '{obstacle}'{unknown} at t = {t:.3} s, \
             {how}.\n",
            part = c.part,
            obstacle = c.obstacle,
            unknown = if c.known_to_planner { "" } else { " (the plant's, unknown to the planner)" },
            t = c.tick as f64 * config.clock.period_s(),
        );
    }
    if let (Some(p), Some(held), Some(out)) = (s.object_final_position_m, s.object_grasped_at_end, s.object_lifted_out)
    {
        let _ = writeln!(
            md,
            "## Grasp\n\nObject at the end: [{:.3}, {:.3}, {:.3}] m, {}; {} (rim at z = {} m).\n",
            p[0],
            p[1],
            p[2],
            if held { "held by the gripper" } else { "not held" },
            if out { "lifted out of the container" } else { "not out of the container" },
            config.container.max_m[2]
        );
    }
    let _ = writeln!(md, "## Plots\n");
    for (file, title) in [
        ("path.svg", "Desired vs practical writing path on the board (Figure 7)"),
        ("joint_angles.svg", "Desired joint angles (Figure 8a)"),
        ("cable_displacement.svg", "Desired vs practical cable displacement (Figures 8b, 9a)"),
        ("tracking_error.svg", "Tracking error per cable (Figure 9b)"),
        ("velocity.svg", "End-effector velocity (Figure 9d)"),
    ] {
        let _ = writeln!(md, "### {title}\n\n![{title}]({file})\n");
    }
    let _ = writeln!(md, "Every channel per tick: `channels.csv`; the figures above machine-readable: `summary.json`.");
}
