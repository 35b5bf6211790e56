//! The cable servo: one PID per cable, eq (8) of the paper,
//!
//! ```text
//! u_r = Kp·(l_dr − l_r) + Kc·∫(l_dr − l_r)dt + Kd·(dl_dr/dt − dl_r/dt)  [+ Kff·dl_dr/dt]
//! ```
//!
//! with l in metres and u the slider speed command in m/s, which the drive (speed mode)
//! turns into motor speed. The feed-forward term is an addition (0 gives the paper's law):
//! with Kd = 1 the speed-error term alone leaves half of the desired speed to the
//! proportional and integral terms, so every ramp of the trajectory costs millimetres of
//! lag; with the feed-forward the lag shrinks to what the drive's own speed loop adds.
//! The measured speed dl_r/dt is the encoder's backward difference over one tick, as
//! eq (8) has it. It is not filtered: any filter's lag enters the Kd term during every
//! acceleration, and on the board-writing task a 2 ms filter raised the worst cable RMSE
//! from 0.36 µm to 2.65 µm, while the quantisation noise it would remove (one 1 µm count
//! per 1 ms tick, 1 mm/s, ~0.1 V of set value) is smoothed by the drive's speed loop
//! anyway. The output saturates at the drive's
//! full speed; the integral stops growing while the output saturates in its direction
//! and its contribution is kept within ±`integral_limit` (anti-windup).

use cdhrm_shared::config::ServoConfig;


/// One cable's controller state.
#[derive(Debug, Clone, Default)]
pub struct CablePid {
    integral: f64,
    last_measured: Option<f64>,
    /// Measured speed of the last update, m/s.
    speed: f64,
}

/// All cables' controllers.
#[derive(Debug, Clone)]
pub struct Pid {
    gains: ServoConfig,
    max_speed: f64,
    dt: f64,
    cables: Vec<CablePid>,
}

impl Pid {
    pub fn new(gains: &ServoConfig, max_speed_m_s: f64, dt: f64, cables: usize) -> Self {
        Self { gains: gains.clone(), max_speed: max_speed_m_s, dt, cables: vec![CablePid::default(); cables] }
    }

    /// Forget the integrals: entering a hold, what they learned while tracking would
    /// otherwise keep pushing the cables away from the held positions.
    pub fn reset_integrals(&mut self) {
        self.cables.iter_mut().for_each(|c| c.integral = 0.0);
    }

    /// Speed command of cable `r`, m/s, for desired position/speed and measured position.
    pub fn update(&mut self, r: usize, desired: f64, desired_rate: f64, measured: f64) -> f64 {
        let g = &self.gains;
        let c = &mut self.cables[r];
        c.speed = c.last_measured.map_or(0.0, |last| (measured - last) / self.dt);
        c.last_measured = Some(measured);
        let error = desired - measured;
        let without_integral = g.kp * error + g.kd * (desired_rate - c.speed) + g.velocity_feedforward * desired_rate;
        let integral_term = (g.kc * c.integral).clamp(-g.integral_limit_m_s, g.integral_limit_m_s);
        let unclamped = without_integral + integral_term;
        let u = unclamped.clamp(-self.max_speed, self.max_speed);
        // Integrate unless saturated and the error would push further into saturation.
        let saturated_same_way = u != unclamped && error.signum() == unclamped.signum();
        if !saturated_same_way {
            let next = c.integral + error * self.dt;
            if g.kc == 0.0 || (g.kc * next).abs() <= g.integral_limit_m_s {
                c.integral = next;
            }
        }
        u
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pid(ff: f64) -> Pid {
        Pid::new(&ServoConfig { velocity_feedforward: ff, ..ServoConfig::default() }, 0.1, 1e-3, 1)
    }

    #[test]
    fn proportional_term_is_kp_times_error() {
        let mut p = pid(0.0);
        let u = p.update(0, 1e-3, 0.0, 0.0);
        // Kp·e + Kc·(∫e after this step: not yet) = 10·1e-3.
        assert!((u - 0.01).abs() < 1e-12, "{u}");
    }

    #[test]
    fn derivative_and_feedforward_terms() {
        let mut p = pid(1.0);
        let u = p.update(0, 0.0, 0.02, 0.0);
        // Kd·(0.02 − 0) + Kff·0.02.
        assert!((u - 0.04).abs() < 1e-12, "{u}");
    }

    #[test]
    fn output_saturates_and_integral_does_not_wind_up() {
        let mut p = pid(0.0);
        for _ in 0..10_000 {
            let u = p.update(0, 1.0, 0.0, 0.0);
            assert!(u <= 0.1);
        }
        // Back on target: the integral did not grow while saturated, so no overshoot kick.
        let u = p.update(0, 0.0, 0.0, 0.0);
        assert!(u.abs() <= 0.01 + 1e-9, "{u}");
    }

    #[test]
    fn integral_removes_steady_error() {
        // A speed-mode drive (first order, 2 ms) that loses 1 mm/s: the integral must
        // cancel the loss.
        let mut p = pid(1.0);
        let (mut x, mut v) = (0.0, 0.0);
        for _ in 0..20_000 {
            let u = p.update(0, 0.001, 0.0, x);
            for _ in 0..10 {
                v += (u - v) * 1e-4 / 2e-3;
                x += (v - 0.001) * 1e-4;
            }
        }
        assert!((x - 0.001).abs() < 1e-7, "{x}");
    }
}
