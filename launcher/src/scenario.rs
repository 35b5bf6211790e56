//! The paper's experiment sets as one-word scenarios (`./launch.sh --scenario NAME`):
//! each is the run configuration with a few fields set and the task to plan.

use cdhrm_shared::config::AsBuiltConfig;
use cdhrm_shared::Config;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Scenario {
    /// Writing on the board in air, no load: the bench demo.
    Board,
    /// SET1: the same writing in the water container, no load.
    Set1,
    /// SET2: the same writing in water with 500 g at the end-effector.
    Set2,
    /// SET3: grasp an object from the container's floor and lift it out.
    Set3,
    /// All four, one after the other, and a side-by-side report.
    All,
    /// The calibration loop: an arm of seeded tolerances and a tracker, its tip error on
    /// the task, the excitation, the calibration, the task again calibrated and on an
    /// arm built as drawn, side by side.
    Calibration,
    /// Follow-the-leader into a bent pipe on an insertion stage (`[insertion]`): the
    /// stage advances, every joint centre on the tip's path through the bore.
    Pipe,
}

/// SET2's load: 500 g (paper) of steel, 64 cm³ (estimate).
pub const SET2_LOAD_KG: f64 = 0.5;
pub const SET2_LOAD_VOLUME_M3: f64 = 6.4e-5;
/// Density of air, kg/m³.
const AIR_KG_M3: f64 = 1.2;

impl Scenario {
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Board => "board",
            Scenario::Set1 => "set1",
            Scenario::Set2 => "set2",
            Scenario::Set3 => "set3",
            Scenario::All => "all",
            Scenario::Calibration => "calibration",
            Scenario::Pipe => "pipe",
        }
    }

    /// The four runnable sets, in the report's order.
    pub const SETS: [Scenario; 4] = [Scenario::Board, Scenario::Set1, Scenario::Set2, Scenario::Set3];

    /// Set this scenario's fields on `config` (everything else stays as configured).
    pub fn apply(self, config: &mut Config) {
        let water = Config::default().mechanics.fluid_density_kg_m3;
        let m = &mut config.mechanics;
        match self {
            Scenario::Board => {
                m.fluid_density_kg_m3 = AIR_KG_M3;
                m.payload_mass_kg = 0.0;
                m.payload_volume_m3 = 0.0;
            }
            Scenario::Set1 => {
                m.fluid_density_kg_m3 = water;
                m.payload_mass_kg = 0.0;
                m.payload_volume_m3 = 0.0;
            }
            Scenario::Set2 => {
                m.fluid_density_kg_m3 = water;
                m.payload_mass_kg = SET2_LOAD_KG;
                m.payload_volume_m3 = SET2_LOAD_VOLUME_M3;
            }
            Scenario::Set3 => {
                m.fluid_density_kg_m3 = water;
                m.payload_mass_kg = 0.0;
                m.payload_volume_m3 = 0.0;
                config.gripper.present = true;
                config.container.present = true;
            }
            Scenario::All => {}
            // The arm as built (seed 7 unless the config draws its own) with a tracker.
            Scenario::Calibration => {
                config.plant.as_built.get_or_insert_with(|| AsBuiltConfig { seed: 7, ..AsBuiltConfig::default() });
                config.tracker.present = true;
            }
            Scenario::Pipe => pipe(config),
        }
    }

    /// The planner's task arguments.
    pub fn task(self) -> Vec<String> {
        match self {
            Scenario::Set3 => vec!["grasp".into()],
            Scenario::Pipe => vec!["follow".into()],
            _ => vec!["write".into()],
        }
    }
}

/// The pipe scenario's geometry, for an arm of any length L: a pipe of 65 mm bore begins
/// 0.1 m ahead of the straight tip, runs on along the arm's axis to 0.3 m ahead of it,
/// bends 30° sideways on a 0.4 m radius and runs 0.2 m past the corner. The tip's path is
/// the pipe's axis (its corner rounded alike), and the stage inserts at 30 mm/s at its
/// peak. A config's own `[insertion]` path, or its own obstacle named "pipe", is kept.
fn pipe(config: &mut Config) {
    use cdhrm_shared::scene::Obstacle;
    const AHEAD_M: f64 = 0.1;
    const CORNER_M: f64 = 0.3;
    const AFTER_M: f64 = 0.2;
    const TURN_DEG: f64 = 30.0;
    const BEND_RADIUS_M: f64 = 0.4;
    const BORE_RADIUS_M: f64 = 0.065;
    let length = config.arm.straight_length();
    let insertion = &mut config.insertion;
    insertion.present = true;
    if insertion.path_m.is_empty() {
        let turn = TURN_DEG.to_radians();
        let corner = [length + CORNER_M, 0.0, 0.0];
        insertion.path_m = vec![corner, [corner[0] + AFTER_M * turn.cos(), AFTER_M * turn.sin(), 0.0]];
        insertion.bend_radius_m = BEND_RADIUS_M;
        insertion.speed_m_s = 0.03;
    }
    if config.scene.obstacle.iter().any(|o| o.name() == "pipe") {
        return;
    }
    // The bore's axis: the tip's path from where the pipe begins, its bend every 20 mm.
    let Ok(path) = cdhrm_kinematics::follow::LeaderPath::new(length, &insertion.path_m, insertion.bend_radius_m) else {
        return; // the planner names what is wrong with the path
    };
    let axis = path.bore_axis(length + AHEAD_M, 0.02);
    let pipe = Obstacle::Pipe { name: "pipe".into(), path_m: axis, bore_radius_m: BORE_RADIUS_M, wall_m: 0.005 };
    config.scene.obstacle.push(pipe);
}
