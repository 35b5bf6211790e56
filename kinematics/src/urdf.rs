//! The arm as a URDF, for the tools robotics people load a robot into (RViz, Foxglove,
//! PlotJuggler, Rerun, any URDF parser).
//!
//! Each universal joint is two revolute joints in the paper's order: its odd joints
//! rotate about z then about the new y (`R = Rz(a)·Ry(b)`), its even joints about y then
//! z (`Ry(b)·Rz(a)`). The chain is eq (7):
//!
//! ```text
//! base_link --[D along x]--> joint k, first axis --> second axis --> tube_k (at the joint centre)
//! tube_k --[2D + H along x]--> joint k+1 ...   tube_N --[D + H along x]--> end_effector
//! ```
//!
//! Joint `joint{k}_z` turns angle `a_k` (`q[2(k-1)]`) within `alpha_*`, `joint{k}_y`
//! turns `b_k` (`q[2(k-1)+1]`) within `beta_*`. Each tube is a cylinder of
//! `[mechanics] link_diameter_m` from its joint's distal plate to the next joint's
//! proximal plate, with the link's mass (`link_mass_kg`) as a solid cylinder; the plates
//! are discs through the cable holes' circle (radius R). The joints have no effort or
//! velocity limit of their own (cables move them): `effort` is 0 and `velocity` the
//! slider's top speed over R, the fastest a single cable can turn a joint.

use crate::Chain;
use cdhrm_shared::Config;
use std::fmt::Write;

/// Thickness of an end plate's disc, m (visual only).
const PLATE_THICKNESS_M: f64 = 2e-3;

/// The URDF of the arm `config` describes.
pub fn urdf(config: &Config) -> String {
    let chain = Chain::new(&config.arm);
    let (d, h) = (chain.joint_offset(), chain.tube_length());
    let mech = &config.mechanics;
    let plate_radius = config.arm.tube_radius_m * 1.15;
    let tube_radius = mech.link_diameter_m / 2.0;
    let velocity = config.hardware.cable_rate_limit_m_s() / config.arm.tube_radius_m;
    let mut x = String::new();
    let _ = writeln!(x, r#"<?xml version="1.0"?>"#);
    let _ = writeln!(
        x,
        "<!-- cdhrm: a cable-driven hyper-redundant manipulator of {} universal joints (R = {} m, D = {d} m, H = {h} m). \
         Written by `cdhrm-kinematics urdf` from the run's config; eq (7) of Tang et al. 2019. -->",
        chain.joints(),
        config.arm.tube_radius_m
    );
    let _ = writeln!(x, r#"<robot name="cdhrm_{}_joints">"#, chain.joints());
    let _ = writeln!(x, r#"  <material name="tube"><color rgba="0.75 0.75 0.78 1"/></material>"#);
    let _ = writeln!(x, r#"  <material name="plate"><color rgba="0.2 0.35 0.6 1"/></material>"#);
    let _ = writeln!(x, r#"  <link name="base_link">"#);
    plate(&mut x, 0.0, plate_radius);
    let _ = writeln!(x, "  </link>");
    let mut parent = "base_link".to_string();
    let mut offset = d;
    for (i, limits) in chain.limits().iter().enumerate() {
        let k = i + 1;
        // The paper's odd joints (k = 1, 3, ...): about z first; even ones about y first.
        let z = ("z", "0 0 1", limits.alpha_min_rad, limits.alpha_max_rad);
        let y = ("y", "0 1 0", limits.beta_min_rad, limits.beta_max_rad);
        let (first, second) = if k % 2 == 1 { (z, y) } else { (y, z) };
        let cross = format!("joint{k}_cross");
        let tube = format!("tube{k}");
        for ((axis_name, axis, lower, upper), from, to, xyz) in
            [(first, parent.as_str(), cross.as_str(), offset), (second, cross.as_str(), tube.as_str(), 0.0)]
        {
            let _ = writeln!(x, r#"  <joint name="joint{k}_{axis_name}" type="revolute">"#);
            let _ = writeln!(x, r#"    <parent link="{from}"/>"#);
            let _ = writeln!(x, r#"    <child link="{to}"/>"#);
            let _ = writeln!(x, r#"    <origin xyz="{xyz} 0 0" rpy="0 0 0"/>"#);
            let _ = writeln!(x, r#"    <axis xyz="{axis}"/>"#);
            let _ = writeln!(x, r#"    <limit lower="{lower}" upper="{upper}" effort="0" velocity="{velocity}"/>"#);
            let _ = writeln!(x, "  </joint>");
        }
        let _ = writeln!(x, r#"  <link name="{cross}"/>"#);
        let _ = writeln!(x, r#"  <link name="{tube}">"#);
        inertial(&mut x, mech.link_mass_kg, tube_radius, d, h);
        for part in ["visual", "collision"] {
            let _ = writeln!(x, "    <{part}>");
            let _ =
                writeln!(x, r#"      <origin xyz="{} 0 0" rpy="0 {} 0"/>"#, d + h / 2.0, std::f64::consts::FRAC_PI_2);
            let _ = writeln!(x, r#"      <geometry><cylinder radius="{tube_radius}" length="{h}"/></geometry>"#);
            if part == "visual" {
                let _ = writeln!(x, r#"      <material name="tube"/>"#);
            }
            let _ = writeln!(x, "    </{part}>");
        }
        plate(&mut x, d, plate_radius);
        plate(&mut x, d + h, plate_radius);
        let _ = writeln!(x, "  </link>");
        parent = tube;
        offset = 2.0 * d + h;
    }
    let _ = writeln!(x, r#"  <joint name="end_effector_mount" type="fixed">"#);
    let _ = writeln!(x, r#"    <parent link="{parent}"/>"#);
    let _ = writeln!(x, r#"    <child link="end_effector"/>"#);
    let _ = writeln!(x, r#"    <origin xyz="{} 0 0" rpy="0 0 0"/>"#, chain.tip_length());
    let _ = writeln!(x, "  </joint>");
    let _ = writeln!(x, r#"  <link name="end_effector">"#);
    if mech.payload_mass_kg > 0.0 {
        let _ = writeln!(x, "    <inertial>");
        let _ = writeln!(x, r#"      <origin xyz="0 0 0" rpy="0 0 0"/>"#);
        let _ = writeln!(x, r#"      <mass value="{}"/>"#, mech.payload_mass_kg);
        let _ = writeln!(x, r#"      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/>"#);
        let _ = writeln!(x, "    </inertial>");
    }
    let _ = writeln!(x, "  </link>");
    let _ = writeln!(x, "</robot>");
    x
}

/// A tube's mass as a solid cylinder of radius `r` along x, from `d` to `d + h`.
fn inertial(x: &mut String, mass: f64, r: f64, d: f64, h: f64) {
    let axial = mass * r * r / 2.0;
    let transverse = mass * (3.0 * r * r + h * h) / 12.0;
    let _ = writeln!(x, "    <inertial>");
    let _ = writeln!(x, r#"      <origin xyz="{} 0 0" rpy="0 0 0"/>"#, d + h / 2.0);
    let _ = writeln!(x, r#"      <mass value="{mass}"/>"#);
    let _ =
        writeln!(x, r#"      <inertia ixx="{axial}" ixy="0" ixz="0" iyy="{transverse}" iyz="0" izz="{transverse}"/>"#);
    let _ = writeln!(x, "    </inertial>");
}

/// An end plate: a thin disc across the tube axis at `at` along x.
fn plate(x: &mut String, at: f64, radius: f64) {
    let _ = writeln!(x, "    <visual>");
    let _ = writeln!(x, r#"      <origin xyz="{at} 0 0" rpy="0 {} 0"/>"#, std::f64::consts::FRAC_PI_2);
    let _ = writeln!(x, r#"      <geometry><cylinder radius="{radius}" length="{PLATE_THICKNESS_M}"/></geometry>"#);
    let _ = writeln!(x, r#"      <material name="plate"/>"#);
    let _ = writeln!(x, "    </visual>");
}
