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
        }
    }

    /// The planner's task arguments.
    pub fn task(self) -> Vec<String> {
        match self {
            Scenario::Set3 => vec!["grasp".into()],
            _ => vec!["write".into()],
        }
    }
}
