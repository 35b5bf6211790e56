//! Forward kinematics of the chain: eqs (1)-(7) of Tang et al. 2019 (docs/kinematics.md, "How the
//! kinematics works") and their Jacobians.
//!
//! Joint `i` (0-based here; the paper's `i + 1`) maps frame I_i to frame J_i by
//! `transl(D) · R_i · transl(D)`, with `R_i = Rz(a)·Ry(b)` for the paper's odd joints and
//! `Ry(b)·Rz(a)` for its even ones; each tube then adds `transl(H)`. All world quantities
//! below are in the base frame I_1.

use cdhrm_shared::{ArmConfig, JointLimits};
use nalgebra::{DMatrix, Matrix3, Matrix4, Vector3};

/// The arm's geometry, precomputed for fast evaluation: as drawn (the config's arm,
/// every part alike) or as built (each part off the drawing by its own deviation, see
/// [`crate::as_built`]).
#[derive(Debug, Clone)]
pub struct Chain {
    joints: usize,
    /// The drawing's D and H (what the tubes and plates are drawn with).
    d: f64,
    h: f64,
    /// Per joint i: its proximal plate to its centre (D), and its centre to the next
    /// tube's far plate (D + H); the drawing's D and D + H when built as drawn.
    centre_offset: Vec<f64>,
    next_origin: Vec<f64>,
    /// Per joint i: its centre to its distal plate (D as drawn).
    distal_offset: Vec<f64>,
    limits: Vec<JointLimits>,
    /// Per cable r: the joints it crosses (`crossings[first..=first + joint]`), its tubes'
    /// length and the joint (0-based) it ends at.
    cables: Vec<CableGeometry>,
    crossings: Vec<Crossing>,
}

#[derive(Debug, Clone, Copy)]
struct CableGeometry {
    /// Its crossing of joint 0 in `crossings`; joint i's is `first + i`.
    first: usize,
    /// The tubes it runs along, base to its end plate: (k + 1)·H as drawn.
    tubes_m: f64,
    /// Its hole in the plate it ends at, in that plate's frame.
    end_hole: Vector3<f64>,
    /// Joint k (0-based) this cable terminates at.
    joint: usize,
}

/// One cable across one joint: eq (5)'s span ‖D·x + R_i(p' + D·x) − p‖ = ‖R_i·w − u‖.
#[derive(Debug, Clone, Copy)]
struct Crossing {
    /// p − D·x: the proximal plate's hole as seen from the joint's centre.
    u: Vector3<f64>,
    /// p' + D·x: the distal plate's hole as seen from the centre, before rotation.
    w: Vector3<f64>,
    /// ‖u‖² + ‖w‖² (2(R² + D²) as drawn): the squared span is this minus 2·uᵀ·R_i·w.
    offset: f64,
    /// The span of the straight joint (2D as drawn): displacements count from it.
    straight: f64,
}

/// Position and rotation of a frame in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: Vector3<f64>,
    pub rotation: Matrix3<f64>,
}

impl Pose {
    /// The tool axis: the x axis of the end frame (the tube axis).
    pub fn axis(&self) -> Vector3<f64> {
        self.rotation.column(0).into_owned()
    }
}

/// Every frame of one configuration, kept so Jacobians need no second FK pass.
#[derive(Debug, Clone, Default)]
pub struct Frames {
    /// `rotation[i]`: base-to-frame-I_{i+1} rotation, i = 0..=N (0 is the identity).
    pub rotation: Vec<Matrix3<f64>>,
    /// `origin[i]`: origin of frame I_{i+1}; `origin[N]` is the end-effector.
    pub origin: Vec<Vector3<f64>>,
    /// `centre[i]`: centre of universal joint i.
    pub centre: Vec<Vector3<f64>>,
    /// `local[i]`: R_i of joint i alone.
    pub local: Vec<Matrix3<f64>>,
    /// `trig[i]` = (sin a, cos a, sin b, cos b) of joint i.
    pub trig: Vec<[f64; 4]>,
}

impl Frames {
    /// Every frame moved by `by` (the base carried by an insertion stage).
    pub fn translate(&mut self, by: &Vector3<f64>) {
        for p in self.origin.iter_mut().chain(self.centre.iter_mut()) {
            *p += by;
        }
    }

    pub fn end(&self) -> Pose {
        let n = self.origin.len() - 1;
        Pose { position: self.origin[n], rotation: self.rotation[n] }
    }
}

/// Eq (4): cable `r`'s hole as drawn, in every plate it crosses, in the plate's frame:
/// (0, R cos phi, −R sin phi) with eq (3)'s phi_{j,k} = k·360°/M + (j-1)·120° (the
/// paper's 1-based k, j).
pub fn nominal_hole(arm: &ArmConfig, r: usize) -> Vector3<f64> {
    let (k, j) = (r / 3, r % 3);
    let phi = (k + 1) as f64 * std::f64::consts::TAU / arm.holes as f64 + j as f64 * std::f64::consts::TAU / 3.0;
    let radius = arm.tube_radius_m;
    Vector3::new(0.0, radius * phi.cos(), -radius * phi.sin())
}

/// The paper's odd joints (1, 3, 5, ...) are 0-based even indices.
fn is_paper_odd(i: usize) -> bool {
    i.is_multiple_of(2)
}

/// The elementary rotations the written-out forms are checked against.
#[cfg(test)]
fn rot_z(s: f64, c: f64) -> Matrix3<f64> {
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}
#[cfg(test)]
fn rot_y(s: f64, c: f64) -> Matrix3<f64> {
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}
/// d/da of rot_z(a).
#[cfg(test)]
fn drot_z(s: f64, c: f64) -> Matrix3<f64> {
    Matrix3::new(-s, -c, 0.0, c, -s, 0.0, 0.0, 0.0, 0.0)
}
/// d/db of rot_y(b).
#[cfg(test)]
fn drot_y(s: f64, c: f64) -> Matrix3<f64> {
    Matrix3::new(-s, 0.0, c, 0.0, 0.0, 0.0, -c, 0.0, -s)
}

impl Chain {
    /// The chain of a configuration. The config is assumed validated
    /// ([`cdhrm_shared::Config::validated`]); N may exceed the message capacity here,
    /// the library itself has no limit.
    pub fn new(arm: &ArmConfig) -> Self {
        let n = arm.joints;
        let (r, d, h) = (arm.tube_radius_m, arm.joint_offset_m, arm.tube_length_m);
        let mut cables = Vec::with_capacity(3 * n);
        let mut crossings = Vec::with_capacity(3 * n * (n + 1) / 2);
        let dx = Vector3::new(d, 0.0, 0.0);
        for k in 0..n {
            for j in 0..3 {
                // Eq (4): the hole in every plate the cable crosses.
                let p = nominal_hole(arm, 3 * k + j);
                let first = crossings.len();
                let crossing = Crossing { u: p - dx, w: p + dx, offset: 2.0 * (r * r + d * d), straight: 2.0 * d };
                crossings.extend(std::iter::repeat_n(crossing, k + 1));
                cables.push(CableGeometry { first, tubes_m: (k + 1) as f64 * h, end_hole: p, joint: k });
            }
        }
        Self {
            joints: n,
            d,
            h,
            centre_offset: vec![d; n],
            next_origin: vec![d + h; n],
            distal_offset: vec![d; n],
            limits: (0..n).map(|k| arm.limits(k)).collect(),
            cables,
            crossings,
        }
    }

    /// The chain of `arm` as built with `deviations`: every plate's holes, every joint's
    /// plate offsets and every tube's length off the drawing by its own amount.
    pub fn as_built(arm: &ArmConfig, deviations: &crate::as_built::Deviations) -> Self {
        let n = arm.joints;
        let (d, h) = (arm.joint_offset_m, arm.tube_length_m);
        let x = Vector3::x();
        // Plate 0 is the base's; tube i has plate 2i + 1 at its start and 2i + 2 at its end.
        let hole = |plate: usize, r: usize| deviations.hole(arm, plate, r);
        let mut cables = Vec::with_capacity(3 * n);
        let mut crossings = Vec::with_capacity(3 * n * (n + 1) / 2);
        for r in 0..3 * n {
            let k = r / 3;
            let first = crossings.len();
            for i in 0..=k {
                // Joint i: from the end plate of tube i − 1 (the base's for i = 0) to the
                // start plate of tube i.
                let u = hole(2 * i, r) - x * (d + deviations.plate_offset_m[2 * i]);
                let w = hole(2 * i + 1, r) + x * (d + deviations.plate_offset_m[2 * i + 1]);
                let straight = (w - u).norm();
                crossings.push(Crossing { u, w, offset: u.norm_squared() + w.norm_squared(), straight });
            }
            let tubes_m = (0..=k).map(|i| h + deviations.tube_length_m[i]).sum();
            cables.push(CableGeometry { first, tubes_m, end_hole: hole(2 * k + 2, r), joint: k });
        }
        Self {
            joints: n,
            d,
            h,
            centre_offset: (0..n).map(|i| d + deviations.plate_offset_m[2 * i]).collect(),
            next_origin: (0..n)
                .map(|i| d + deviations.plate_offset_m[2 * i + 1] + h + deviations.tube_length_m[i])
                .collect(),
            distal_offset: (0..n).map(|i| d + deviations.plate_offset_m[2 * i + 1]).collect(),
            limits: (0..n).map(|k| arm.limits(k)).collect(),
            cables,
            crossings,
        }
    }

    /// Cable `r`'s crossing of joint `i` (`i` at most the joint it ends at).
    #[inline]
    fn crossing(&self, r: usize, i: usize) -> &Crossing {
        &self.crossings[self.cables[r].first + i]
    }

    /// Cable `c`'s crossings, joint 0 first.
    #[inline]
    fn crossings_of(&self, c: &CableGeometry) -> &[Crossing] {
        &self.crossings[c.first..=c.first + c.joint]
    }

    pub fn joints(&self) -> usize {
        self.joints
    }
    pub fn angle_count(&self) -> usize {
        2 * self.joints
    }
    pub fn cable_count(&self) -> usize {
        3 * self.joints
    }
    pub fn limits(&self) -> &[JointLimits] {
        &self.limits
    }
    /// Joint centre to joint centre, 2D + H.
    pub fn link_length(&self) -> f64 {
        2.0 * self.d + self.h
    }
    /// One tube's length, H.
    pub fn tube_length(&self) -> f64 {
        self.h
    }
    /// Centre of a universal joint to either of its end plates, D.
    pub fn joint_offset(&self) -> f64 {
        self.d
    }
    /// Last joint centre to the end-effector, D + H.
    pub fn tip_length(&self) -> f64 {
        self.d + self.h
    }
    /// Reach of the straight arm, N·(2D + H).
    pub fn straight_length(&self) -> f64 {
        self.joints as f64 * self.link_length()
    }
    /// Each cable's length at the straight pose: k·(2D + H) for a cable of joint k as
    /// drawn.
    pub fn straight_cable_length(&self, cable: usize) -> f64 {
        let c = &self.cables[cable];
        self.crossings_of(c).iter().map(|x| x.straight).sum::<f64>() + c.tubes_m
    }

    /// Lower and upper bound of angle index `m` (`a_k` at 2k, `b_k` at 2k+1).
    pub fn angle_bounds(&self, m: usize) -> (f64, f64) {
        let l = &self.limits[m / 2];
        if m.is_multiple_of(2) {
            (l.alpha_min_rad, l.alpha_max_rad)
        } else {
            (l.beta_min_rad, l.beta_max_rad)
        }
    }

    /// Clamp every angle into its limits (non-finite angles become 0).
    pub fn clamp_to_limits(&self, q: &mut [f64]) {
        for (m, v) in q.iter_mut().enumerate() {
            let (lo, hi) = self.angle_bounds(m);
            *v = if v.is_finite() { v.clamp(lo, hi) } else { 0.0 };
        }
    }

    /// The first angle outside its limits: (index, value, lo, hi).
    pub fn first_limit_violation(&self, q: &[f64]) -> Option<(usize, f64, f64, f64)> {
        q.iter().enumerate().find_map(|(m, &v)| {
            let (lo, hi) = self.angle_bounds(m);
            (!(lo..=hi).contains(&v)).then_some((m, v, lo, hi))
        })
    }

    /// The distance from joint `i`'s centre to the next joint's (to the tip after the
    /// last joint): the link between them is straight.
    pub fn centre_to_next(&self, i: usize) -> f64 {
        self.next_origin[i] + self.centre_offset.get(i + 1).copied().unwrap_or(0.0)
    }

    /// From a joint's proximal plate (the base's for joint 0) to its centre.
    pub fn centre_offset(&self, i: usize) -> f64 {
        self.centre_offset[i]
    }

    /// R_i of joint `i` for angles `a`, `b`.
    pub fn local_rotation_of(i: usize, a: f64, b: f64) -> Matrix3<f64> {
        let ((sa, ca), (sb, cb)) = (a.sin_cos(), b.sin_cos());
        Self::local_rotation(i, [sa, ca, sb, cb])
    }

    /// The angles of joint `i` that point its distal link along `v` (a direction in the
    /// proximal frame, x forward): R_i·x = v, on the branch with both angles within ±90°.
    /// Rz(a)·Ry(b)·x = (ca·cb, sa·cb, −sb); Ry(b)·Rz(a)·x = (cb·ca, sa, −sb·ca).
    pub fn angles_pointing(i: usize, v: &Vector3<f64>) -> (f64, f64) {
        if is_paper_odd(i) {
            (v.y.atan2(v.x), (-v.z).atan2(v.x.hypot(v.y)))
        } else {
            (v.y.atan2(v.x.hypot(v.z)), (-v.z).atan2(v.x))
        }
    }

    /// R_i of joint `i` (0-based) from its sines and cosines.
    fn local_rotation(i: usize, [sa, ca, sb, cb]: [f64; 4]) -> Matrix3<f64> {
        // The products Rz(a)·Ry(b) and Ry(b)·Rz(a) written out (every FK evaluates them,
        // the truth model several times a tick): the same values as the matrix product.
        if is_paper_odd(i) {
            Matrix3::new(ca * cb, -sa, ca * sb, sa * cb, ca, sa * sb, -sb, 0.0, cb)
        } else {
            Matrix3::new(cb * ca, -cb * sa, sb, sa, ca, 0.0, -sb * ca, sb * sa, cb)
        }
    }

    /// d R_i / d a and d R_i / d b.
    fn local_rotation_derivatives(i: usize, [sa, ca, sb, cb]: [f64; 4]) -> (Matrix3<f64>, Matrix3<f64>) {
        // Written out as `local_rotation` is: (dRz·Ry, Rz·dRy) and (Ry·dRz, dRy·Rz).
        if is_paper_odd(i) {
            (
                Matrix3::new(-sa * cb, -ca, -sa * sb, ca * cb, -sa, ca * sb, 0.0, 0.0, 0.0),
                Matrix3::new(-ca * sb, 0.0, ca * cb, -sa * sb, 0.0, sa * cb, -cb, 0.0, -sb),
            )
        } else {
            (
                Matrix3::new(-cb * sa, -cb * ca, 0.0, ca, -sa, 0.0, sb * sa, sb * ca, 0.0),
                Matrix3::new(-sb * ca, sb * sa, cb, 0.0, 0.0, 0.0, -cb * ca, cb * sa, -sb),
            )
        }
    }

    /// Eqs (1)/(2): the homogeneous transform I_i -> J_i of joint `i` (0-based).
    pub fn joint_transform(&self, i: usize, a: f64, b: f64) -> Matrix4<f64> {
        let (sa, ca) = a.sin_cos();
        let (sb, cb) = b.sin_cos();
        let r = Self::local_rotation(i, [sa, ca, sb, cb]);
        let p = Vector3::new(self.centre_offset[i], 0.0, 0.0) + r * Vector3::new(self.distal_offset[i], 0.0, 0.0);
        let mut t = Matrix4::identity();
        t.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        t.fixed_view_mut::<3, 1>(0, 3).copy_from(&p);
        t
    }

    /// Eq (7): every frame for angles `q` (length 2N), into `frames` (reused, no
    /// allocation once sized).
    pub fn frames_into(&self, q: &[f64], frames: &mut Frames) {
        assert_eq!(q.len(), self.angle_count(), "angle vector length");
        let n = self.joints;
        frames.rotation.resize(n + 1, Matrix3::identity());
        frames.origin.resize(n + 1, Vector3::zeros());
        frames.centre.resize(n, Vector3::zeros());
        frames.local.resize(n, Matrix3::identity());
        frames.trig.resize(n, [0.0; 4]);
        frames.rotation[0] = Matrix3::identity();
        frames.origin[0] = Vector3::zeros();
        for i in 0..n {
            let (sa, ca) = q[2 * i].sin_cos();
            let (sb, cb) = q[2 * i + 1].sin_cos();
            let trig = [sa, ca, sb, cb];
            let local = Self::local_rotation(i, trig);
            let prev = frames.rotation[i];
            let centre = frames.origin[i] + prev.column(0) * self.centre_offset[i];
            let rot = prev * local;
            frames.origin[i + 1] = centre + rot.column(0) * self.next_origin[i];
            frames.centre[i] = centre;
            frames.rotation[i + 1] = rot;
            frames.local[i] = local;
            frames.trig[i] = trig;
        }
    }

    /// All frames, allocated.
    pub fn frames(&self, q: &[f64]) -> Frames {
        let mut f = Frames::default();
        self.frames_into(q, &mut f);
        f
    }

    /// Eq (7): the end-effector pose T_0^N.
    pub fn forward(&self, q: &[f64]) -> Pose {
        self.frames(q).end()
    }

    /// Eq (5): span of cable `c` across joint `i` with rotation `local`:
    /// ‖T_i·p − p‖ = ‖D·x + R_i(p + D·x) − p‖ = ‖R_i·w − u‖, and since ‖R_i·w‖ = ‖w‖ and
    /// ‖u‖ = ‖w‖ = √(R² + D²), its square is 2(R² + D²) − 2·uᵀ·R_i·w.
    #[inline]
    fn span(x: &Crossing, local: &Matrix3<f64>) -> f64 {
        (x.offset - 2.0 * x.u.dot(&(local * x.w))).max(0.0).sqrt()
    }

    /// Eq (6): every cable's length from the joints' rotations in `frames`.
    pub fn cable_lengths_from(&self, frames: &Frames, out: &mut [f64]) {
        assert_eq!(out.len(), self.cable_count(), "cable vector length");
        for (len, c) in out.iter_mut().zip(&self.cables) {
            let spans: f64 = frames.local.iter().zip(self.crossings_of(c)).map(|(local, x)| Self::span(x, local)).sum();
            *len = spans + c.tubes_m;
        }
    }

    /// The path of cable `r` in the base frame, hole by hole: from the base plate's hole,
    /// across every joint it crosses (the hole before the joint, the first being the base
    /// plate's, and the hole after it), up the tube to the plate it ends at. Its length
    /// is eq (6)'s.
    pub fn cable_path(&self, frames: &Frames, r: usize) -> Vec<Vector3<f64>> {
        let mut points = Vec::with_capacity(2 * self.cables[r].joint + 3);
        self.cable_path_into(frames, r, &mut points);
        points
    }

    /// [`Chain::cable_path`] appended to `points` (a reused buffer allocates nothing).
    pub fn cable_path_into(&self, frames: &Frames, r: usize, points: &mut Vec<Vector3<f64>>) {
        let c = &self.cables[r];
        for (i, x) in self.crossings_of(c).iter().enumerate() {
            points.push(frames.centre[i] + frames.rotation[i] * x.u);
            points.push(frames.centre[i] + frames.rotation[i + 1] * x.w);
        }
        // The hole itself in the plate a tube's length on.
        points.push(frames.origin[c.joint + 1] + frames.rotation[c.joint + 1] * c.end_hole);
    }

    /// Cable lengths for angles `q`.
    pub fn cable_lengths(&self, q: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.cable_count()];
        self.cable_lengths_from(&self.frames(q), &mut out);
        out
    }

    /// Cable displacements from the straight pose, L(q) − L(0), from `frames`.
    pub fn cable_displacements_from(&self, frames: &Frames, out: &mut [f64]) {
        assert_eq!(out.len(), self.cable_count(), "cable vector length");
        for (disp, c) in out.iter_mut().zip(&self.cables) {
            // Summing (span − 2D) rather than subtracting k(2D + H) at the end keeps the
            // small displacement free of the large lengths' rounding.
            *disp =
                frames.local.iter().zip(self.crossings_of(c)).map(|(local, x)| Self::span(x, local) - x.straight).sum();
        }
    }

    /// [`Chain::cable_lengths_from`] and [`Chain::cable_displacements_from`] at once,
    /// each span computed once (the simulator's truth model needs both every evaluation).
    pub fn cable_lengths_and_displacements_from(
        &self,
        frames: &Frames,
        lengths: &mut [f64],
        displacements: &mut [f64],
    ) {
        assert_eq!(lengths.len(), self.cable_count(), "cable vector length");
        assert_eq!(displacements.len(), self.cable_count(), "cable vector length");
        for ((len, disp), c) in lengths.iter_mut().zip(displacements.iter_mut()).zip(&self.cables) {
            let (mut spans, mut displacement) = (0.0, 0.0);
            for (local, x) in frames.local.iter().zip(self.crossings_of(c)) {
                let span = Self::span(x, local);
                spans += span;
                displacement += span - x.straight;
            }
            *len = spans + c.tubes_m;
            *disp = displacement;
        }
    }

    /// Cable displacements for angles `q`.
    pub fn cable_displacements(&self, q: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.cable_count()];
        self.cable_displacements_from(&self.frames(q), &mut out);
        out
    }

    /// World axis and centre of rotation of angle `m` in `frames`.
    #[inline]
    pub fn angle_axis(&self, frames: &Frames, m: usize) -> Vector3<f64> {
        let i = m / 2;
        let [sa, ca, sb, cb] = frames.trig[i];
        let prev = &frames.rotation[i];
        let local_axis = match (is_paper_odd(i), m.is_multiple_of(2)) {
            // Rz(a)·Ry(b): a turns about z of I_i, b about Rz(a)·y.
            (true, true) => Vector3::z(),
            (true, false) => Vector3::new(-sa, ca, 0.0),
            // Ry(b)·Rz(a): b turns about y of I_i, a about Ry(b)·z.
            (false, true) => Vector3::new(sb, 0.0, cb),
            (false, false) => Vector3::y(),
        };
        prev * local_axis
    }

    /// Analytic Jacobians of the end-effector position (3 x 2N) and of its tool axis
    /// (3 x 2N) with respect to the angles, column by column into `position` and `axis`.
    pub fn end_jacobians_from(&self, frames: &Frames, position: &mut [Vector3<f64>], axis: &mut [Vector3<f64>]) {
        let end = frames.end();
        let t = end.axis();
        for m in 0..self.angle_count() {
            let omega = self.angle_axis(frames, m);
            position[m] = omega.cross(&(end.position - frames.centre[m / 2]));
            axis[m] = omega.cross(&t);
        }
    }

    /// The end-effector position Jacobian as a matrix (3 x 2N).
    pub fn position_jacobian(&self, q: &[f64]) -> DMatrix<f64> {
        self.end_jacobians(q).0
    }

    /// Position and tool-axis Jacobians as matrices (each 3 x 2N).
    pub fn end_jacobians(&self, q: &[f64]) -> (DMatrix<f64>, DMatrix<f64>) {
        let frames = self.frames(q);
        let n = self.angle_count();
        let mut p = vec![Vector3::zeros(); n];
        let mut t = vec![Vector3::zeros(); n];
        self.end_jacobians_from(&frames, &mut p, &mut t);
        (DMatrix::from_fn(3, n, |r, c| p[c][r]), DMatrix::from_fn(3, n, |r, c| t[c][r]))
    }

    /// Cable-length Jacobian (3N x 2N), row-major into `out`. Block lower triangular:
    /// cable of joint k depends on joints 0..=k only.
    pub fn cable_jacobian_from(&self, frames: &Frames, out: &mut [f64]) {
        self.jacobian_pass(frames, out, None);
    }

    /// [`Chain::cable_jacobian_from`] and [`Chain::cable_lengths_and_displacements_from`]
    /// in one pass: the Jacobian takes every span anyway, and taking them twice was a
    /// sixth of the simulator's arm solve at N = 16. The same sums in the same order: the
    /// same values to the last bit.
    pub fn cable_jacobian_and_lengths_from(
        &self,
        frames: &Frames,
        jacobian: &mut [f64],
        lengths: &mut [f64],
        displacements: &mut [f64],
    ) {
        assert_eq!(lengths.len(), self.cable_count(), "cable vector length");
        assert_eq!(displacements.len(), self.cable_count(), "cable vector length");
        lengths.fill(0.0);
        displacements.fill(0.0);
        self.jacobian_pass(frames, jacobian, Some((&mut *lengths, &mut *displacements)));
        for (len, c) in lengths.iter_mut().zip(&self.cables) {
            *len += c.tubes_m;
        }
    }

    /// The Jacobian into `out`; with `spans`, each cable's sum of spans and of
    /// (span − 2D) over the joints it crosses, joint by joint from the base.
    fn jacobian_pass(&self, frames: &Frames, out: &mut [f64], mut spans: Option<(&mut [f64], &mut [f64])>) {
        let n = self.angle_count();
        assert_eq!(out.len(), self.cable_count() * n, "cable Jacobian size");
        out.fill(0.0);
        for i in 0..self.joints {
            // Joint i's rotation derivatives once; every cable of joint i or beyond crosses it.
            let (da, db) = Self::local_rotation_derivatives(i, frames.trig[i]);
            let rotations = [frames.local[i], da, db];
            for r in 3 * i..self.cable_count() {
                let x = self.crossing(r, i);
                let (span, [ga, gb]) = Self::span_and_gradient(x, &rotations);
                out[r * n + 2 * i] = ga;
                out[r * n + 2 * i + 1] = gb;
                if let Some((lengths, displacements)) = spans.as_mut() {
                    lengths[r] += span;
                    displacements[r] += span - x.straight;
                }
            }
        }
    }

    /// Cable-length Jacobian as a matrix (3N x 2N).
    pub fn cable_jacobian(&self, q: &[f64]) -> DMatrix<f64> {
        let n = self.angle_count();
        let mut rows = vec![0.0; self.cable_count() * n];
        self.cable_jacobian_from(&self.frames(q), &mut rows);
        DMatrix::from_row_slice(self.cable_count(), n, &rows)
    }

    /// R_i of joint `i` and its derivatives in a and b, for angles (a, b).
    pub(crate) fn joint_rotations(i: usize, a: f64, b: f64) -> [Matrix3<f64>; 3] {
        let (sa, ca) = a.sin_cos();
        let (sb, cb) = b.sin_cos();
        let trig = [sa, ca, sb, cb];
        let (da, db) = Self::local_rotation_derivatives(i, trig);
        [Self::local_rotation(i, trig), da, db]
    }

    /// Displacement of cable `cable` contributed by joint `joint` with rotation `local`
    /// (span − 2D). The estimator peels joints off with this.
    pub(crate) fn span_displacement(&self, cable: usize, joint: usize, local: &Matrix3<f64>) -> f64 {
        let x = self.crossing(cable, joint);
        Self::span(x, local) - x.straight
    }

    /// span − 2D of `cable` across joint `joint` with rotations `[R, dR/da, dR/db]`, and
    /// its gradient in (a, b).
    pub(crate) fn span_term(&self, cable: usize, joint: usize, rotations: &[Matrix3<f64>; 3]) -> (f64, [f64; 2]) {
        let x = self.crossing(cable, joint);
        let (span, g) = Self::span_and_gradient(x, rotations);
        (span - x.straight, g)
    }

    /// The span of crossing `x` with the joint's rotations `[R, dR/da, dR/db]`, and its
    /// gradient in (a, b).
    fn span_and_gradient(x: &Crossing, [local, da, db]: &[Matrix3<f64>; 3]) -> (f64, [f64; 2]) {
        let span = Self::span(x, local);
        let g = if span > 0.0 { [-x.u.dot(&(da * x.w)) / span, -x.u.dot(&(db * x.w)) / span] } else { [0.0; 2] };
        (span, g)
    }

    /// Cable `cable`'s crossing of joint `joint`: (u, w, its span at `local`, its
    /// straight span). The calibration differentiates the span in u and w.
    pub(crate) fn crossing_vectors(
        &self,
        cable: usize,
        joint: usize,
        local: &Matrix3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>, f64, f64) {
        let x = self.crossing(cable, joint);
        (x.u, x.w, Self::span(x, local), x.straight)
    }

    /// The joint cable `cable` ends at (0-based).
    pub fn cable_joint(&self, cable: usize) -> usize {
        self.cables[cable].joint
    }

    /// First-order sensitivity of span − 2D to (a, b) of the joint a cable ends at:
    /// d ≈ −R·cos(phi)·a − R·sin(phi)·b, from the hole's (y, z) = (R cos phi, −R sin phi).
    pub(crate) fn small_angle_gradient(&self, cable: usize) -> [f64; 2] {
        let u = self.crossing(cable, self.cables[cable].joint).u;
        [-u.y, u.z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prototype() -> Chain {
        Chain::new(&ArmConfig::default())
    }

    #[test]
    fn one_pass_gives_the_jacobian_lengths_and_displacements_of_the_separate_ones() {
        let chain = Chain::new(&ArmConfig::default().with_joints(7));
        let q: Vec<f64> = (0..chain.angle_count()).map(|m| 0.2 * ((m as f64) * 0.9).cos()).collect();
        let frames = chain.frames(&q);
        let (cables, angles) = (chain.cable_count(), chain.angle_count());
        let (mut jacobian, mut lengths, mut displacements) =
            (vec![0.0; cables * angles], vec![0.0; cables], vec![0.0; cables]);
        chain.cable_jacobian_from(&frames, &mut jacobian);
        chain.cable_lengths_and_displacements_from(&frames, &mut lengths, &mut displacements);
        let (mut j1, mut l1, mut d1) = (vec![1.0; cables * angles], vec![1.0; cables], vec![1.0; cables]);
        chain.cable_jacobian_and_lengths_from(&frames, &mut j1, &mut l1, &mut d1);
        assert_eq!((j1, l1, d1), (jacobian, lengths, displacements), "to the last bit");
    }

    #[test]
    fn a_cable_path_is_as_long_as_eq_6_says() {
        let arm = ArmConfig { joints: 7, holes: 21, ..ArmConfig::default() };
        for chain in [prototype(), Chain::new(&arm)] {
            let q: Vec<f64> = (0..chain.angle_count()).map(|m| 0.3 * ((m as f64) * 1.7).sin()).collect();
            let frames = chain.frames(&q);
            let lengths = chain.cable_lengths(&q);
            for (r, length) in lengths.iter().enumerate() {
                let path = chain.cable_path(&frames, r);
                let along: f64 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
                assert!((along - length).abs() < 1e-12, "cable {r}: {along} vs {length}");
            }
        }
    }

    #[test]
    fn written_out_local_rotations_and_derivatives_equal_the_products() {
        for (a, b) in [(0.0_f64, 0.0_f64), (0.3, -0.2), (-0.31, 0.29), (1.2, -2.5)] {
            let trig = [a.sin(), a.cos(), b.sin(), b.cos()];
            let (sa, ca, sb, cb) = (trig[0], trig[1], trig[2], trig[3]);
            assert_eq!(Chain::local_rotation(0, trig), rot_z(sa, ca) * rot_y(sb, cb));
            assert_eq!(Chain::local_rotation(1, trig), rot_y(sb, cb) * rot_z(sa, ca));
            let (da, db) = Chain::local_rotation_derivatives(0, trig);
            assert_eq!((da, db), (drot_z(sa, ca) * rot_y(sb, cb), rot_z(sa, ca) * drot_y(sb, cb)));
            let (da, db) = Chain::local_rotation_derivatives(1, trig);
            assert_eq!((da, db), (rot_y(sb, cb) * drot_z(sa, ca), drot_y(sb, cb) * rot_z(sa, ca)));
        }
    }

    #[test]
    fn joint_transform_matches_the_restated_matrices() {
        let c = prototype();
        let (a, b, d) = (0.3_f64, -0.2_f64, 0.012);
        let (sa, ca, sb, cb) = (a.sin(), a.cos(), b.sin(), b.cos());
        let odd = c.joint_transform(0, a, b);
        let expect_odd = Matrix4::new(
            ca * cb,
            -sa,
            ca * sb,
            d + d * ca * cb,
            sa * cb,
            ca,
            sa * sb,
            d * sa * cb,
            -sb,
            0.0,
            cb,
            -d * sb,
            0.0,
            0.0,
            0.0,
            1.0,
        );
        assert!((odd - expect_odd).abs().max() < 1e-15);
        let even = c.joint_transform(1, a, b);
        let expect_even = Matrix4::new(
            cb * ca,
            -cb * sa,
            sb,
            d + d * cb * ca,
            sa,
            ca,
            0.0,
            d * sa,
            -sb * ca,
            sb * sa,
            cb,
            -d * sb * ca,
            0.0,
            0.0,
            0.0,
            1.0,
        );
        assert!((even - expect_even).abs().max() < 1e-15);
    }

    #[test]
    fn frames_agree_with_the_product_of_homogeneous_transforms() {
        let c = prototype();
        let q = [0.1, -0.2, 0.3, 0.05, -0.25, 0.15, 0.2, -0.1, 0.0, 0.4];
        let mut t = Matrix4::identity();
        let mut h = Matrix4::identity();
        h[(0, 3)] = 0.106;
        for i in 0..5 {
            t = t * c.joint_transform(i, q[2 * i], q[2 * i + 1]) * h;
        }
        let pose = c.forward(&q);
        assert!((pose.position - t.fixed_view::<3, 1>(0, 3)).norm() < 1e-15);
        assert!((pose.rotation - t.fixed_view::<3, 3>(0, 0)).abs().max() < 1e-15);
    }

    #[test]
    fn span_shortcut_equals_the_norm_of_eq5() {
        let c = prototype();
        let (a, b) = (0.35, -0.28);
        for i in 0..2 {
            let t = c.joint_transform(i, a, b);
            for (r, cable) in c.cables.iter().enumerate().skip(3 * i) {
                let p = cable.end_hole;
                let tp = t.fixed_view::<3, 3>(0, 0) * p + t.fixed_view::<3, 1>(0, 3);
                let direct = (tp - p).norm();
                let (term, _) = c.span_term(r, i, &Chain::joint_rotations(i, a, b));
                assert!((term + 0.024 - direct).abs() < 1e-15, "cable {r} joint {i}");
            }
        }
    }
}
