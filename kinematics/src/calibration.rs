//! Self-calibration: the arm's as-built geometry and drive parameters identified from
//! logged samples (each cable's encoder reading, the stretch the statics predict, and
//! the tip where an external tracker saw it), by nonlinear least squares on the chain's
//! own model with analytic Jacobians.
//!
//! **The model.** Cable r of joint k reads, at sample s,
//!
//! y_rs(t_s + δ) = Σ_{i≤k} (span_ri(q_is) − straight_ri) − (1 + κ_r)·(σ_rs − Σ_j c_js·w_jrs) − z_r
//!
//! with the spans of eq (5) on the as-built crossings (every hole's radius and angle,
//! every plate's offset), σ_rs the statics' stretch beyond the zero's, κ_r the cable's
//! compliance off the drawing's (EA_r = EA/(1 + κ_r)), z_r its encoder zero, and c_js the
//! pull of joint j's pretension beyond the statics', which the plant sets from its
//! sliders and no one measures (pulling a joint's three cables along its null vector
//! bends nothing); w_jrs is that pull's stretch of cable r, from the statics
//! ([`crate::StretchModel::pull_response`]). δ is the tracker's delay behind the
//! encoders (each cable's rate times it). The tracker reads FK(q_s) on the as-built tubes
//! and plate offsets. Per sample the unknowns are the 2N angles and N pulls; the globals
//! are the deviations of [`Deviations`] and δ.
//!
//! **Identifiability.** Three cables per joint are two angles and a pretension: the
//! cables alone leave no redundancy, so without a tracker nothing of the geometry is
//! identifiable (the solve says so: rank 0). With one, each sample adds three equations.
//! Which parameter combinations they pin is read off the reduced normal matrix, scaled
//! by each parameter's tolerance: a direction is identified when the data give it a
//! standard deviation under a tenth of its tolerance ([`IDENTIFIED_BELOW`]). A common
//! zero of a joint's three cables, for one, is the pretension's pull and never
//! identified.
//!
//! **The solve.** Gauss-Newton over all samples at once, the per-sample unknowns
//! eliminated by their Schur complement (each sample's block is 3N wide, so the reduced
//! system is the globals' alone). The estimate is the posterior mean under the
//! tolerances' prior, each part uniformly within ± its tolerance: a direction the data do
//! not reach stays at the drawing with its tolerance's uncertainty, one they reach is
//! theirs, and one in between is shared by their weights (truncating the unidentified
//! directions instead, the prototype's held-out "ZJU" came out 145 µm RMS against 106
//! from the same excitation). The noise of cables and tracker is re-estimated from the
//! residuals until it settles, so the covariance is the data's, not an assumption's.

use crate::as_built::Deviations;
use crate::chain::{Chain, Frames};
use cdhrm_shared::config::Tolerances;
use cdhrm_shared::ArmConfig;
use nalgebra::{DMatrix, DVector, Matrix3, SymmetricEigen, Vector3};

/// Samples a run gives a calibration at most, spread evenly over it: a 60 s run's every
/// tracker sample at 100 Hz. Each adds three equations of the tracker, and the
/// information grows with them (the prototype's excitation: 17 directions from 600
/// samples, 24 from 2 700, 31 from 10 800; held-out "ZJU" 106, 73 and 66 µm RMS); so
/// does the fit's time, linearly.
pub const SAMPLES_PER_RUN: usize = 6000;
/// The work one pass over the samples may take, in multiply-adds: each sample costs
/// about P²·(3N + 3) (its share of the reduced normal matrix, P the parameters), so the
/// parameters' N² growth makes a sample at N = 10 twenty times an N = 5 one's.
const PASS_BUDGET: f64 = 2e10;
/// Fewer samples than this and a long arm's fit has too little to say.
const FEWEST_SAMPLES: usize = 200;

/// The samples a run of an arm of `joints` gives a calibration: every one of a 60 s run
/// ([`SAMPLES_PER_RUN`]) where a pass over them stays within [`PASS_BUDGET`], fewer on
/// a longer arm (6000 at N = 5, about 2900 at 8, 1080 at 10, 230 at 14, 200 from 15 on), so that
/// a fit takes seconds to a minute.
pub fn samples_for(joints: usize) -> usize {
    let parameters = Layout::new(joints).len() as f64;
    let per_sample = parameters * parameters * (3 * joints + 3) as f64;
    ((PASS_BUDGET / per_sample) as usize).clamp(FEWEST_SAMPLES, SAMPLES_PER_RUN)
}

/// A direction is identified when its standard deviation is below this share of its
/// tolerance (in the tolerance-scaled parameters).
pub const IDENTIFIED_BELOW: f64 = 0.1;
/// The tracker delay's prior scale, s: a tick (the alignment of a CSV to the run's ticks
/// leaves a fraction of one; the log's own tracker is stamped with its tick).
const TRACKER_DELAY_SCALE_S: f64 = 1e-3;
/// The prior's precision in tolerance units: a part within ± its tolerance, uniformly,
/// has a variance of a third of the tolerance squared.
const PRIOR_PRECISION: f64 = 3.0;
/// Gauss-Newton stops after this many iterations in all, or when no scaled parameter moves
/// by more than [`STEP_TOLERANCE`].
const MAX_ITERATIONS: usize = 12;
const STEP_TOLERANCE: f64 = 1e-6;
/// The noise is re-estimated until it moves by less than this share, at most
/// [`MAX_ROUNDS`] times.
const NOISE_TOLERANCE: f64 = 0.05;
const MAX_ROUNDS: usize = 4;
/// Floors of the re-estimated noise, m: below the encoder's quantisation nothing is
/// resolved, and a floor keeps a perfect synthetic fit from dividing by zero.
const CABLE_NOISE_FLOOR_M: f64 = 0.3e-6;
const TIP_NOISE_FLOOR_M: f64 = 1e-6;

/// One logged instant: every cable's encoder reading, the stretch the statics predict at
/// that pose (beyond the zero's), and the tracker's tip if it saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub cables: Vec<f64>,
    pub stretch: Vec<f64>,
    /// Per joint k, how a pull on it (its unknown pretension) stretches every cable,
    /// joint k's own three averaging 1 ([`crate::StretchModel::pull_response`]).
    pub pull_response: Vec<Vec<f64>>,
    pub tip: Option<Vector3<f64>>,
    /// Each cable's rate at the instant, m/s (empty: unknown): the fit finds the
    /// tracker's clock offset from it, a tracker read at t + δ having seen the cables of
    /// t + δ.
    pub cable_rate: Vec<f64>,
}

/// Each joint's pull on its own three cables alike and on no other: the pull response
/// where the statics cannot say (a joint's pretension on symmetric holes, to first
/// order).
pub fn pulls_alike(joints: usize) -> Vec<Vec<f64>> {
    (0..joints).map(|k| (0..3 * joints).map(|r| if r / 3 == k { 1.0 } else { 0.0 }).collect()).collect()
}

/// One global parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parameter {
    /// Cable r's encoder zero, m.
    Zero(usize),
    /// Cable r's compliance off the drawing's, κ (EA_r = EA / (1 + κ)).
    Compliance(usize),
    /// Tube i's length off H, m.
    Tube(usize),
    /// Plate p's offset off D, m.
    Plate(usize),
    /// A hole's radius off R, m, and its angle off phi, rad.
    HoleRadius {
        plate: usize,
        cable: usize,
    },
    HoleAngle {
        plate: usize,
        cable: usize,
    },
    /// The tracker's clock behind the encoders', s: not a part of the arm, but a
    /// tracker's own (a real one's CSV is aligned to a fraction of a tick; this is the
    /// fraction).
    TrackerDelay,
}

impl std::fmt::Display for Parameter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Zero(r) => write!(f, "zero of cable {r}"),
            Self::Compliance(r) => write!(f, "compliance of cable {r}"),
            Self::Tube(i) => write!(f, "length of tube {i}"),
            Self::Plate(p) => write!(f, "offset of plate {p}"),
            Self::HoleRadius { plate, cable } => write!(f, "radius of cable {cable}'s hole in plate {plate}"),
            Self::HoleAngle { plate, cable } => write!(f, "angle of cable {cable}'s hole in plate {plate}"),
            Self::TrackerDelay => write!(f, "the tracker's delay"),
        }
    }
}

/// Where each parameter sits in the parameter vector: zeros, compliances, tubes, plates
/// (the 2N a length depends on: the tip's plate is not one), then per cable the
/// radius and angle of its hole in every plate it crosses (plates 0..=2k + 1 for a
/// cable of joint k; the one it ends at takes no part in its length).
#[derive(Debug, Clone)]
pub struct Layout {
    joints: usize,
    parameters: Vec<Parameter>,
    hole_start: Vec<usize>,
}

impl Layout {
    pub fn new(joints: usize) -> Self {
        let cables = 3 * joints;
        let mut parameters: Vec<Parameter> = (0..cables).map(Parameter::Zero).collect();
        parameters.extend((0..cables).map(Parameter::Compliance));
        parameters.extend((0..joints).map(Parameter::Tube));
        parameters.extend((0..2 * joints).map(Parameter::Plate));
        let mut hole_start = Vec::with_capacity(cables);
        for cable in 0..cables {
            hole_start.push(parameters.len());
            for plate in 0..2 * (cable / 3) + 2 {
                parameters.push(Parameter::HoleRadius { plate, cable });
                parameters.push(Parameter::HoleAngle { plate, cable });
            }
        }
        parameters.push(Parameter::TrackerDelay);
        Self { joints, parameters, hole_start }
    }

    pub fn len(&self) -> usize {
        self.parameters.len()
    }
    pub fn is_empty(&self) -> bool {
        self.parameters.is_empty()
    }
    pub fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }
    fn zero(&self, r: usize) -> usize {
        r
    }
    fn compliance(&self, r: usize) -> usize {
        3 * self.joints + r
    }
    fn tube(&self, i: usize) -> usize {
        6 * self.joints + i
    }
    fn plate(&self, p: usize) -> usize {
        7 * self.joints + p
    }
    fn delay(&self) -> usize {
        self.parameters.len() - 1
    }
    /// Cable r's hole radius in `plate`; its angle is the next index.
    fn hole(&self, plate: usize, r: usize) -> usize {
        self.hole_start[r] + 2 * plate
    }

    /// Each parameter's tolerance (its scale in the solve; 0: known exactly).
    pub fn scales(&self, t: &Tolerances) -> Vec<f64> {
        self.parameters
            .iter()
            .map(|p| match p {
                Parameter::Zero(_) => t.zero_mm * 1e-3,
                Parameter::Compliance(_) => t.ea_percent * 1e-2,
                Parameter::Tube(_) | Parameter::Plate(_) => t.length_mm * 1e-3,
                Parameter::HoleRadius { .. } => t.hole_mm * 1e-3,
                Parameter::HoleAngle { .. } => t.angle_deg.to_radians(),
                Parameter::TrackerDelay => TRACKER_DELAY_SCALE_S,
            })
            .collect()
    }

    /// The deviations a parameter vector stands for.
    pub fn deviations(&self, arm: &ArmConfig, theta: &[f64]) -> Deviations {
        let mut d = Deviations::none(arm);
        for (p, v) in self.parameters.iter().zip(theta) {
            match *p {
                Parameter::Zero(r) => d.encoder_zero_m[r] = *v,
                Parameter::Compliance(r) => d.stiffness_factor[r] = 1.0 / (1.0 + v),
                Parameter::Tube(i) => d.tube_length_m[i] = *v,
                Parameter::Plate(p) => d.plate_offset_m[p] = *v,
                Parameter::HoleRadius { plate, cable } => d.hole_radius_m[plate][cable] = *v,
                Parameter::HoleAngle { plate, cable } => d.hole_angle_rad[plate][cable] = *v,
                Parameter::TrackerDelay => {}
            }
        }
        d
    }

    /// The parameter vector of some deviations (the ones it has no place for, the tip
    /// plate's offset and the holes no length depends on, are left out).
    pub fn vector(&self, d: &Deviations) -> Vec<f64> {
        self.parameters
            .iter()
            .map(|p| match *p {
                Parameter::Zero(r) => d.encoder_zero_m[r],
                Parameter::Compliance(r) => 1.0 / d.stiffness_factor[r] - 1.0,
                Parameter::Tube(i) => d.tube_length_m[i],
                Parameter::Plate(p) => d.plate_offset_m[p],
                Parameter::HoleRadius { plate, cable } => d.hole_radius_m[plate][cable],
                Parameter::HoleAngle { plate, cable } => d.hole_angle_rad[plate][cable],
                Parameter::TrackerDelay => 0.0,
            })
            .collect()
    }
}

/// Why a calibration could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("no samples to calibrate from")]
    NoSamples,
    #[error("sample {sample}: {field} has {got} values, the arm needs {want}")]
    WrongLength { sample: usize, field: &'static str, got: usize, want: usize },
    #[error("sample {sample}: {field} is not finite")]
    NotFinite { sample: usize, field: &'static str },
}

/// RMS residuals of the cables and of the tracker, m.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Residuals {
    pub cable_rms_m: f64,
    pub tip_rms_m: f64,
}

/// What a calibration found.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub layout: Layout,
    /// The estimate (parameter vector) and the deviations it stands for.
    pub theta: Vec<f64>,
    pub deviations: Deviations,
    /// Each parameter's posterior standard deviation (its tolerance's, tol/√3, where the
    /// data say nothing of it).
    pub sigma: Vec<f64>,
    /// How much the data narrowed each parameter: 1 − its posterior variance over its
    /// prior's (1: the data alone, 0: the tolerance alone).
    pub observed: Vec<f64>,
    /// Identified directions of how many parameters, and their condition number.
    pub rank: usize,
    pub condition: f64,
    /// The fit's residuals at the drawing (the per-sample unknowns fitted) and after.
    pub before: Residuals,
    pub after: Residuals,
    pub iterations: usize,
    /// Times the noise was estimated (and the fit redone with it).
    pub rounds: usize,
    pub samples: usize,
    pub tracked: usize,
    /// The noise the fit found: cables' and tracker's, m.
    pub cable_noise_m: f64,
    pub tip_noise_m: f64,
    projection: Projection,
}

impl Calibration {
    /// The tracker's delay behind the encoders the fit found, and its σ, s.
    pub fn tracker_delay_s(&self) -> (f64, f64) {
        let j = self.layout.delay();
        (self.theta[j], self.sigma[j])
    }

    /// The identified directions: each one's standard deviation in tolerance units and
    /// its unit vector over the tolerance-scaled parameters.
    pub fn identified_directions(&self) -> Vec<(f64, Vec<f64>)> {
        let p = &self.projection;
        (0..p.basis.ncols())
            .map(|k| {
                let v = p.basis.column(k);
                ((v.transpose() * &p.covariance * v)[0].sqrt(), v.iter().copied().collect())
            })
            .collect()
    }

    /// Each identified direction's error against `truth` in its own posterior standard
    /// deviations, tolerance-scaled.
    pub fn direction_errors(&self, truth: &[f64]) -> Vec<f64> {
        let p = &self.projection;
        let error = DVector::from_iterator(
            truth.len(),
            self.theta.iter().zip(truth).zip(&p.scales).map(|((e, t), s)| scaled(*e, *s) - scaled(*t, *s)),
        );
        self.identified_directions()
            .iter()
            .map(|(sigma, v)| DVector::from_column_slice(v).dot(&error).abs() / sigma)
            .collect()
    }
}

/// The identified subspace, in tolerance-scaled coordinates.
#[derive(Debug, Clone)]
struct Projection {
    scales: Vec<f64>,
    /// The identified directions (columns) and the posterior covariance, scaled.
    basis: DMatrix<f64>,
    covariance: DMatrix<f64>,
}

fn scaled(theta: f64, scale: f64) -> f64 {
    if scale > 0.0 {
        theta / scale
    } else {
        0.0
    }
}

/// One sample's unknowns: its angles (2N) and its joints' pulls (N), m.
#[derive(Debug, Clone)]
struct Local {
    q: Vec<f64>,
    pull: Vec<f64>,
}

impl Local {
    fn apply(&mut self, dx: &DVector<f64>) {
        let angles = self.q.len();
        self.q.iter_mut().enumerate().for_each(|(m, v)| *v += dx[m]);
        self.pull.iter_mut().enumerate().for_each(|(k, v)| *v += dx[angles + k]);
    }
}

/// One sample's weighted equations: residuals r, their Jacobians in the sample's own
/// unknowns (A) and in the globals (B, when asked for); cable rows first, then the tip's.
struct Equations {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    r: DVector<f64>,
    cables: usize,
}

/// The model at one parameter vector.
#[derive(Clone)]
struct Model<'a> {
    arm: &'a ArmConfig,
    layout: &'a Layout,
    theta: Vec<f64>,
    chain: Chain,
    /// Every (plate, cable)'s hole at theta, in its plate's frame.
    holes: Vec<Vec<Vector3<f64>>>,
    frames: Frames,
    /// Weights: one over each group's noise.
    cable_weight: f64,
    tip_weight: f64,
}

impl<'a> Model<'a> {
    fn new(arm: &'a ArmConfig, layout: &'a Layout, theta: Vec<f64>, noise: (f64, f64)) -> Self {
        let d = layout.deviations(arm, &theta);
        let holes = (0..2 * arm.joints + 1).map(|p| (0..arm.cables()).map(|r| d.hole(arm, p, r)).collect()).collect();
        Self {
            arm,
            layout,
            chain: Chain::as_built(arm, &d),
            theta,
            holes,
            frames: Frames::default(),
            cable_weight: 1.0 / noise.0,
            tip_weight: 1.0 / noise.1,
        }
    }

    fn equations(&mut self, s: &Sample, x: &Local, globals: bool) -> Equations {
        let (n, cables, l) = (self.arm.joints, self.arm.cables(), self.layout);
        let rows = cables + if s.tip.is_some() { 3 } else { 0 };
        let mut a = DMatrix::zeros(rows, 3 * n);
        let mut b = DMatrix::zeros(if globals { rows } else { 0 }, l.len());
        let mut r = DVector::zeros(rows);
        self.chain.frames_into(&x.q, &mut self.frames);
        let rotations: Vec<[Matrix3<f64>; 3]> =
            (0..n).map(|i| Chain::joint_rotations(i, x.q[2 * i], x.q[2 * i + 1])).collect();
        for row in 0..cables {
            let k = row / 3;
            let mut predicted = 0.0;
            for (i, rotation) in rotations.iter().enumerate().take(k + 1) {
                let (value, g) = self.chain.span_term(row, i, rotation);
                predicted += value;
                a[(row, 2 * i)] = g[0];
                a[(row, 2 * i + 1)] = g[1];
                if globals {
                    self.crossing_derivatives(&mut b, row, i, &rotation[0]);
                }
            }
            let (zero, compliance) = (self.theta[l.zero(row)], self.theta[l.compliance(row)]);
            // The pulls are pretensions' stretch: the cable's compliance scales it too.
            let pull: f64 = (0..n).map(|j| x.pull[j] * s.pull_response[j][row]).sum();
            predicted += (1.0 + compliance) * (pull - s.stretch[row]) - zero;
            for j in 0..n {
                a[(row, 2 * n + j)] = (1.0 + compliance) * s.pull_response[j][row];
            }
            // The cables at the tracker's instant: the sample's, moved by its delay.
            let rate = s.cable_rate.get(row).copied().unwrap_or(0.0);
            if globals {
                b[(row, l.zero(row))] = -1.0;
                b[(row, l.compliance(row))] = pull - s.stretch[row];
                b[(row, l.delay())] = -rate;
            }
            r[row] = s.cables[row] + rate * self.theta[l.delay()] - predicted;
        }
        if let Some(tip) = s.tip {
            self.tip_equations(&mut a, &mut b, &mut r, cables, tip, globals);
        }
        for row in 0..rows {
            let w = if row < cables { self.cable_weight } else { self.tip_weight };
            a.row_mut(row).scale_mut(w);
            if globals {
                b.row_mut(row).scale_mut(w);
            }
            r[row] *= w;
        }
        Equations { a, b, r, cables }
    }

    /// d(span − straight)/d(globals) of cable `row` across joint `i` into `b`: the span
    /// ‖R·w − u‖ and the straight span ‖w − u‖, with u = hole(2i) − (D + δD_2i)·x and
    /// w = hole(2i + 1) + (D + δD_2i+1)·x.
    fn crossing_derivatives(&self, b: &mut DMatrix<f64>, row: usize, i: usize, local: &Matrix3<f64>) {
        let l = self.layout;
        let (u, w, span, straight) = self.chain.crossing_vectors(row, i, local);
        let along = |v: Vector3<f64>, by: f64| if by > 0.0 { v / by } else { Vector3::zeros() };
        let du = along(u - local * w, span) - along(u - w, straight);
        let dw = along(w - local.transpose() * u, span) - along(w - u, straight);
        b[(row, l.plate(2 * i))] -= du.x;
        b[(row, l.plate(2 * i + 1))] += dw.x;
        for (plate, d) in [(2 * i, du), (2 * i + 1, dw)] {
            let h = self.holes[plate][row];
            let radial = h / h.norm();
            let tangential = Vector3::new(0.0, h.z, -h.y);
            b[(row, l.hole(plate, row))] += d.dot(&radial);
            b[(row, l.hole(plate, row) + 1)] += d.dot(&tangential);
        }
    }

    /// The tracker's three rows: FK of the sample's angles, its angle Jacobian, and its
    /// derivatives in every tube's length and plate's offset.
    fn tip_equations(
        &self,
        a: &mut DMatrix<f64>,
        b: &mut DMatrix<f64>,
        r: &mut DVector<f64>,
        first: usize,
        tip: Vector3<f64>,
        globals: bool,
    ) {
        let (f, l, n) = (&self.frames, self.layout, self.arm.joints);
        let angles = 2 * n;
        let (mut position, mut axis) = (vec![Vector3::zeros(); angles], vec![Vector3::zeros(); angles]);
        self.chain.end_jacobians_from(f, &mut position, &mut axis);
        let end = f.end().position;
        for axis_row in 0..3 {
            let row = first + axis_row;
            r[row] = tip[axis_row] - end[axis_row];
            for (m, column) in position.iter().enumerate() {
                a[(row, m)] = column[axis_row];
            }
            if globals {
                for i in 0..n {
                    let (before, after) = (f.rotation[i].column(0), f.rotation[i + 1].column(0));
                    b[(row, l.plate(2 * i))] = before[axis_row];
                    b[(row, l.plate(2 * i + 1))] = after[axis_row];
                    b[(row, l.tube(i))] = after[axis_row];
                }
            }
        }
    }

    /// The sample's own unknowns fitted with the globals held (Gauss-Newton).
    fn fit_local(&mut self, s: &Sample, x: &mut Local) {
        for _ in 0..8 {
            let e = self.equations(s, x, false);
            let Some(chol) = (e.a.transpose() * &e.a).cholesky() else { return };
            let dx = chol.solve(&(e.a.transpose() * &e.r));
            x.apply(&dx);
            if dx.amax() < 1e-12 {
                return;
            }
        }
    }

    /// Unweighted RMS residuals over the samples.
    fn residuals(&mut self, samples: &[Sample], locals: &[Local]) -> Residuals {
        let (mut cable, mut tip, mut cables, mut tips) = (0.0, 0.0, 0usize, 0usize);
        for (s, x) in samples.iter().zip(locals) {
            let e = self.equations(s, x, false);
            for (row, v) in e.r.iter().enumerate() {
                if row < e.cables {
                    cable += (v / self.cable_weight).powi(2);
                    cables += 1;
                } else {
                    tip += (v / self.tip_weight).powi(2);
                    tips += 1;
                }
            }
        }
        let rms = |sum: f64, count: usize| if count > 0 { (sum / count as f64).sqrt() } else { 0.0 };
        Residuals { cable_rms_m: rms(cable, cables), tip_rms_m: rms(tip, tips) }
    }
}

/// The reduced normal equations of one Gauss-Newton step: S·δθ = g over the globals,
/// the samples' unknowns eliminated; and each group's squared residual and redundancy
/// (for its noise).
struct Reduced {
    s: DMatrix<f64>,
    g: DVector<f64>,
    noise: (f64, f64),
}

fn reduce(model: &mut Model, samples: &[Sample], locals: &[Local]) -> Reduced {
    let noise = [1.0 / model.cable_weight, 1.0 / model.tip_weight];
    let parts = in_chunks(model, samples, locals, |m, samples, locals| reduce_part(m, samples, locals, noise));
    let p = model.layout.len();
    let mut total = Part { s: DMatrix::zeros(p, p), g: DVector::zeros(p), squares: [0.0; 2], redundancy: [0.0; 2] };
    for part in parts {
        total.s += part.s;
        total.g += part.g;
        (0..2).for_each(|k| {
            total.squares[k] += part.squares[k];
            total.redundancy[k] += part.redundancy[k];
        });
    }
    let estimate = |group: usize, floor: f64| {
        if total.redundancy[group] > 0.5 {
            (total.squares[group] / total.redundancy[group]).sqrt().max(floor)
        } else {
            noise[group]
        }
    };
    let noise = (estimate(0, CABLE_NOISE_FLOOR_M), estimate(1, TIP_NOISE_FLOOR_M));
    Reduced { s: total.s, g: total.g, noise }
}

/// One chunk's share of [`reduce`]: S, g and per group Σ (residual · its noise)² and
/// Σ (1 − the row's local leverage).
struct Part {
    s: DMatrix<f64>,
    g: DVector<f64>,
    squares: [f64; 2],
    redundancy: [f64; 2],
}

fn reduce_part(model: &mut Model, samples: &[Sample], locals: &[Local], noise: [f64; 2]) -> Part {
    let p = model.layout.len();
    let mut part = Part { s: DMatrix::zeros(p, p), g: DVector::zeros(p), squares: [0.0; 2], redundancy: [0.0; 2] };
    for (sample, x) in samples.iter().zip(locals) {
        let e = model.equations(sample, x, true);
        let Some(chol) = (e.a.transpose() * &e.a).cholesky() else { continue };
        // Projecting out the sample's unknowns: B − A·H⁻¹·AᵀB, r − A·H⁻¹·Aᵀr.
        let hat = chol.solve(&e.a.transpose());
        let b = &e.b - &e.a * (&hat * &e.b);
        let r = &e.r - &e.a * (&hat * &e.r);
        part.s.gemm_tr(1.0, &b, &b, 1.0);
        part.g.gemv_tr(1.0, &b, &r, 1.0);
        for row in 0..e.r.len() {
            let group = usize::from(row >= e.cables);
            let leverage = e.a.row(row).dot(&hat.column(row).transpose());
            part.squares[group] += (r[row] * noise[group]).powi(2);
            part.redundancy[group] += 1.0 - leverage;
        }
    }
    part
}

/// The samples are split into this many chunks, each on a thread of its own, the
/// chunks' sums added in order: the same result on any number of cores.
const CHUNKS: usize = 4;

/// `work` on each chunk of the samples (and their unknowns), each with its own copy of
/// the model, on threads of their own; the chunks' results in order.
fn in_chunks<T: Send>(
    model: &Model,
    samples: &[Sample],
    locals: &[Local],
    work: impl Fn(&mut Model, &[Sample], &[Local]) -> T + Sync,
) -> Vec<T> {
    let size = samples.len().div_ceil(CHUNKS).max(1);
    std::thread::scope(|scope| {
        let handles: Vec<_> = samples
            .chunks(size)
            .zip(locals.chunks(size))
            .map(|(s, x)| {
                let mut m = model.clone();
                let work = &work;
                scope.spawn(move || work(&mut m, s, x))
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("a calibration chunk panicked")).collect()
    })
}

/// `work` on each sample's unknowns, chunk by chunk on threads of their own.
fn each_local(
    model: &Model,
    samples: &[Sample],
    locals: &mut [Local],
    work: impl Fn(&mut Model, &Sample, &mut Local) + Sync,
) {
    let size = samples.len().div_ceil(CHUNKS).max(1);
    std::thread::scope(|scope| {
        for (s, x) in samples.chunks(size).zip(locals.chunks_mut(size)) {
            let mut m = model.clone();
            let work = &work;
            scope.spawn(move || s.iter().zip(x.iter_mut()).for_each(|(s, x)| work(&mut m, s, x)));
        }
    });
}

/// The identified directions of a reduced system, in tolerance units.
struct Subspace {
    basis: DMatrix<f64>,
    values: Vec<f64>,
}

fn subspace(s: &DMatrix<f64>, scales: &[f64]) -> Subspace {
    let t = DVector::from_column_slice(scales);
    let scaled = DMatrix::from_fn(s.nrows(), s.ncols(), |i, j| s[(i, j)] * t[i] * t[j]);
    let eigen = SymmetricEigen::new(scaled);
    let threshold = 1.0 / (IDENTIFIED_BELOW * IDENTIFIED_BELOW);
    let kept: Vec<usize> = (0..eigen.eigenvalues.len()).filter(|&k| eigen.eigenvalues[k] > threshold).collect();
    let basis = DMatrix::from_fn(s.nrows(), kept.len(), |i, c| eigen.eigenvectors[(i, kept[c])]);
    Subspace { values: kept.iter().map(|&k| eigen.eigenvalues[k]).collect(), basis }
}

fn validate(arm: &ArmConfig, samples: &[Sample]) -> Result<(), CalibrationError> {
    if samples.is_empty() {
        return Err(CalibrationError::NoSamples);
    }
    let want = arm.cables();
    for (sample, s) in samples.iter().enumerate() {
        if s.pull_response.len() != arm.joints {
            return Err(CalibrationError::WrongLength {
                sample,
                field: "pull_response",
                got: s.pull_response.len(),
                want: arm.joints,
            });
        }
        if !s.cable_rate.is_empty() && s.cable_rate.len() != want {
            return Err(CalibrationError::WrongLength { sample, field: "cable_rate", got: s.cable_rate.len(), want });
        }
        if s.cable_rate.iter().any(|v| !v.is_finite()) {
            return Err(CalibrationError::NotFinite { sample, field: "cable_rate" });
        }
        let pulls = s.pull_response.iter().map(|p| ("pull_response", p));
        for (field, values) in [("cables", &s.cables), ("stretch", &s.stretch)].into_iter().chain(pulls) {
            if values.len() != want {
                return Err(CalibrationError::WrongLength { sample, field, got: values.len(), want });
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(CalibrationError::NotFinite { sample, field });
            }
        }
        if s.tip.is_some_and(|t| !t.iter().all(|v| v.is_finite())) {
            return Err(CalibrationError::NotFinite { sample, field: "tip" });
        }
    }
    Ok(())
}

/// How many directions samples like these would identify, with the noise as given (not
/// re-estimated): for planning an excitation from the poses it will take, on the
/// drawing, before anything moves.
pub fn identifiable_directions(
    arm: &ArmConfig,
    tolerances: &Tolerances,
    samples: &[Sample],
    noise: (f64, f64),
) -> Result<usize, CalibrationError> {
    validate(arm, samples)?;
    let layout = Layout::new(arm.joints);
    let noise = (noise.0.max(CABLE_NOISE_FLOOR_M), noise.1.max(TIP_NOISE_FLOOR_M));
    let mut model = Model::new(arm, &layout, vec![0.0; layout.len()], noise);
    let mut estimator = crate::CableEstimator::new();
    let locals: Vec<Local> = samples
        .iter()
        .map(|s| {
            let mut x = Local { q: estimator.estimate(&model.chain, &s.cables).angles, pull: vec![0.0; arm.joints] };
            model.fit_local(s, &mut x);
            x
        })
        .collect();
    let reduced = reduce(&mut model, samples, &locals);
    Ok(subspace(&reduced.s, &layout.scales(tolerances)).values.len())
}

/// Identify `arm`'s deviations from `samples`, each parameter scaled by its tolerance.
/// `noise` is the first guess of the cables' and the tracker's (their quantisation, its
/// data sheet), m; the fit re-estimates both.
pub fn calibrate(
    arm: &ArmConfig,
    tolerances: &Tolerances,
    samples: &[Sample],
    noise: (f64, f64),
) -> Result<Calibration, CalibrationError> {
    validate(arm, samples)?;
    let layout = Layout::new(arm.joints);
    let scales = layout.scales(tolerances);
    let mut noise = (noise.0.max(CABLE_NOISE_FLOOR_M), noise.1.max(TIP_NOISE_FLOOR_M));
    let mut model = Model::new(arm, &layout, vec![0.0; layout.len()], noise);
    // Start: the controller's own estimate of each sample (the drawing, the stretch).
    let mut estimator = crate::CableEstimator::new();
    let mut locals: Vec<Local> = samples
        .iter()
        .map(|s| {
            let arm_side: Vec<f64> = s.cables.iter().zip(&s.stretch).map(|(y, st)| y + st).collect();
            Local { q: estimator.estimate(&model.chain, &arm_side).angles, pull: vec![0.0; arm.joints] }
        })
        .collect();
    each_local(&model, samples, &mut locals, |m, s, x| m.fit_local(s, x));
    let before = model.residuals(samples, &locals);
    let (mut iterations, mut rounds) = (0, 0);
    let (reduced, sub) = loop {
        // Gauss-Newton to convergence at these weights.
        let (reduced, sub) = loop {
            let reduced = reduce(&mut model, samples, &locals);
            let sub = subspace(&reduced.s, &scales);
            if iterations == MAX_ITERATIONS {
                break (reduced, sub);
            }
            iterations += 1;
            let (theta, moved) = step(&mut model, samples, &mut locals, &reduced, &scales);
            model = Model::new(arm, &layout, theta, noise);
            each_local(&model, samples, &mut locals, |m, s, x| m.fit_local(s, x));
            if moved < STEP_TOLERANCE {
                let reduced = reduce(&mut model, samples, &locals);
                let sub = subspace(&reduced.s, &scales);
                break (reduced, sub);
            }
        };
        // Then the noise the residuals say, and again if it moved: re-estimated every
        // step instead, a residual still large made the noise large, which dropped
        // directions, which made the residual large again.
        rounds += 1;
        let moved = (reduced.noise.0 / noise.0 - 1.0).abs().max((reduced.noise.1 / noise.1 - 1.0).abs());
        if moved < NOISE_TOLERANCE || rounds == MAX_ROUNDS {
            break (reduced, sub);
        }
        noise = reduced.noise;
        model.cable_weight = 1.0 / noise.0;
        model.tip_weight = 1.0 / noise.1;
    };
    let after = model.residuals(samples, &locals);
    let theta = model.theta.clone();
    let covariance = posterior(&reduced, &scales);
    let (sigma, observed): (Vec<f64>, Vec<f64>) = (0..scales.len())
        .map(|j| (scales[j] * covariance[(j, j)].sqrt(), 1.0 - covariance[(j, j)] * PRIOR_PRECISION))
        .unzip();
    let condition = match (sub.values.iter().copied().reduce(f64::max), sub.values.iter().copied().reduce(f64::min)) {
        (Some(hi), Some(lo)) => (hi / lo).sqrt(),
        _ => 0.0,
    };
    Ok(Calibration {
        deviations: layout.deviations(arm, &theta),
        theta,
        sigma,
        observed,
        rank: sub.values.len(),
        condition,
        before,
        after,
        iterations,
        rounds,
        samples: samples.len(),
        tracked: samples.iter().filter(|s| s.tip.is_some()).count(),
        cable_noise_m: reduced.noise.0,
        tip_noise_m: reduced.noise.1,
        projection: Projection { scales, basis: sub.basis, covariance },
        layout,
    })
}

/// The posterior covariance of the tolerance-scaled parameters: (S + P·I)⁻¹, P the
/// prior's precision.
fn posterior(reduced: &Reduced, scales: &[f64]) -> DMatrix<f64> {
    let p = scales.len();
    let mut m = DMatrix::from_fn(p, p, |i, j| reduced.s[(i, j)] * scales[i] * scales[j]);
    for j in 0..p {
        m[(j, j)] += PRIOR_PRECISION;
    }
    // S is positive semi-definite, so S + P·I is positive definite.
    m.cholesky().map_or_else(|| DMatrix::identity(p, p) / PRIOR_PRECISION, |c| c.inverse())
}

/// One Gauss-Newton step on the data and the prior, in tolerance units:
/// δξ = (S + P·I)⁻¹(g − P·ξ); each sample's unknowns moved with it. The new θ, and the
/// largest scaled move.
fn step(
    model: &mut Model,
    samples: &[Sample],
    locals: &mut [Local],
    reduced: &Reduced,
    scales: &[f64],
) -> (Vec<f64>, f64) {
    let p = scales.len();
    let xi = DVector::from_iterator(p, model.theta.iter().zip(scales).map(|(t, s)| scaled(*t, *s)));
    let g = DVector::from_iterator(p, reduced.g.iter().zip(scales).map(|(g, t)| g * t)) - &xi * PRIOR_PRECISION;
    let moved = posterior(reduced, scales) * g;
    let delta: Vec<f64> = (0..p).map(|j| moved[j] * scales[j]).collect();
    update_locals(model, samples, locals, &delta);
    (model.theta.iter().zip(&delta).map(|(t, d)| t + d).collect(), moved.amax())
}

/// Each sample's unknowns moved with the globals' step: δx = H⁻¹·Aᵀ(r − B·δθ).
fn update_locals(model: &mut Model, samples: &[Sample], locals: &mut [Local], delta: &[f64]) {
    let delta = DVector::from_column_slice(delta);
    each_local(model, samples, locals, |m, s, x| {
        let e = m.equations(s, x, true);
        if let Some(chol) = (e.a.transpose() * &e.a).cholesky() {
            x.apply(&chol.solve(&(e.a.transpose() * (&e.r - &e.b * &delta))));
        }
    });
}

/// The tip as the cables alone place it (what the controller believes: each sample's
/// cables, their zeros and stretch taken out, through the estimator on `deviations`' arm,
/// or the drawing's), per sample.
pub fn cables_tips(arm: &ArmConfig, deviations: Option<&Deviations>, samples: &[Sample]) -> Vec<Vector3<f64>> {
    let chain = crate::as_built::chain_of(arm, deviations);
    let mut estimator = crate::CableEstimator::new();
    samples
        .iter()
        .map(|s| {
            let sliders: Vec<f64> = (0..s.cables.len())
                .map(|r| {
                    let (zero, factor) =
                        deviations.map_or((0.0, 1.0), |d| (d.encoder_zero_m[r], d.stiffness_factor[r]));
                    s.cables[r] + zero + s.stretch[r] / factor
                })
                .collect();
            estimator.estimate(&chain, &sliders).pose.position
        })
        .collect()
}

/// RMS distance between the cables' tips on `deviations`' arm and the tracker's, m.
pub fn cables_tip_error(arm: &ArmConfig, deviations: Option<&Deviations>, samples: &[Sample]) -> f64 {
    let tips = cables_tips(arm, deviations, samples);
    let d: Vec<f64> = tips.iter().zip(samples).filter_map(|(t, s)| s.tip.map(|m| (t - m).norm_squared())).collect();
    if d.is_empty() {
        0.0
    } else {
        (d.iter().sum::<f64>() / d.len() as f64).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Samples of `arm` as built with `truth`: random poses within ±`reach` rad, each
    /// cable read to 1 µm with its joint's pull, a made-up stretch, and the tip to 20 µm
    /// (uniform noise of the same spread, so the test needs no normal sampler).
    fn synthetic(arm: &ArmConfig, truth: &Deviations, count: usize, reach: f64, tracked: bool) -> Vec<Sample> {
        let chain = Chain::as_built(arm, truth);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        (0..count)
            .map(|_| {
                let q: Vec<f64> = (0..chain.angle_count()).map(|_| rng.random_range(-reach..=reach)).collect();
                let d = chain.cable_displacements(&q);
                let pulls: Vec<f64> = (0..arm.joints).map(|_| rng.random_range(-50e-6..=50e-6)).collect();
                let stretch: Vec<f64> = d.iter().map(|v| 0.2 * v.abs() + 40e-6).collect();
                let cables = (0..arm.cables())
                    .map(|r| {
                        let read =
                            d[r] - (stretch[r] - pulls[r / 3]) / truth.stiffness_factor[r] - truth.encoder_zero_m[r];
                        (read / 1e-6).floor() * 1e-6
                    })
                    .collect();
                let spread = 20e-6 * 3f64.sqrt();
                let tip = chain.forward(&q).position + Vector3::from_fn(|_, _| rng.random_range(-spread..=spread));
                Sample {
                    cables,
                    stretch,
                    pull_response: pulls_alike(arm.joints),
                    tip: tracked.then_some(tip),
                    cable_rate: Vec::new(),
                }
            })
            .collect()
    }

    #[test]
    fn with_a_tracker_every_parameter_and_identified_direction_is_within_three_sigma_of_the_truth() {
        let arm = ArmConfig::default();
        let t = Tolerances::default();
        let truth = Deviations::draw(&arm, &t, 7);
        let samples = synthetic(&arm, &truth, 400, 0.3, true);
        let c = calibrate(&arm, &t, &samples, (0.3e-6, 20e-6)).unwrap();
        let truth_theta = c.layout.vector(&truth);
        let mut worst: f64 = 0.0;
        for (j, p) in c.layout.parameters().iter().enumerate() {
            let z = (c.theta[j] - truth_theta[j]).abs() / c.sigma[j];
            assert!(z < 3.0, "{p}: {} vs {} ± {}", c.theta[j], truth_theta[j], c.sigma[j]);
            worst = worst.max(z);
        }
        let directions = c.direction_errors(&truth_theta);
        assert!(directions.iter().all(|z| *z < 3.0), "identified directions off the truth by {directions:?} sigma");
        let (before, after) =
            (cables_tip_error(&arm, None, &samples), cables_tip_error(&arm, Some(&c.deviations), &samples));
        eprintln!(
            "rank {} of {}, cond {:.0}, iterations {} in {} rounds, noise {:.2e}/{:.2e}, worst {worst:.2}σ, tip {before:.2e} -> {after:.2e}",
            c.rank,
            c.layout.len(),
            c.condition,
            c.iterations,
            c.rounds,
            c.cable_noise_m,
            c.tip_noise_m
        );
        assert!(c.rank > 3 * arm.joints, "rank {}", c.rank);
        assert!(after < 0.3 * before, "tip {before} -> {after}");
    }

    #[test]
    fn from_cables_alone_nothing_of_the_geometry_is_identifiable() {
        let arm = ArmConfig::default();
        let t = Tolerances::default();
        let truth = Deviations::draw(&arm, &t, 7);
        let c = calibrate(&arm, &t, &synthetic(&arm, &truth, 100, 0.3, false), (0.3e-6, 20e-6)).unwrap();
        assert_eq!(c.rank, 0, "three cables per joint are its two angles and its pretension");
        assert!(c.theta.iter().all(|v| v.abs() < 1e-9), "the drawing kept");
        assert!(c.observed.iter().all(|o| o.abs() < 1e-6), "the tolerances alone");
    }
}
