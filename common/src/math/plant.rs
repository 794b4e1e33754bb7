//! The Duffing-Holmes robot of eq. (94), integrated with RK4 over each sample with the input held.
//!
//! `x1' = x2`,
//! `x2' = -c x1^3 - x1 - b x2 + p1 x1(t-tau) + p2 x1(t-tau)^2 + p3 x2(t-tau) + F cos(w t) + k_true v`,
//! with `c = 1/2.5^2`, `b = 0.1`, `(p1, p2, p3) = (0.025, 0.025, 0.01)`, `F = 62.5`, `w = 1.29` rad/s
//! and `tau = T Ts`. The paper writes `cos(1.29 u)`; here `t` is continuous time in seconds.
//!
//! Delayed terms come from the history of states at sample instants: inside a step, `x(t - tau)`
//! is interpolated linearly between the two stored samples that bracket it (for `T >= 1` both are
//! known). Before the start the history is constant, equal to the initial state. The controller
//! never sees this module: it is the "unknown" dynamics that the fuzzy systems learn.

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

use crate::State;

/// Physical parameters of eq. (94); [`Default`] gives the paper's values with `k_true = 1`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DuffingParams {
    /// Cubic stiffness `c` (paper: `1 / 2.5^2`).
    pub cubic: f64,
    /// Linear stiffness (paper: 1).
    pub stiffness: f64,
    /// Damping `b` (paper: 0.1).
    pub damping: f64,
    /// Coefficient of `x1(t - tau)` (paper: 0.025).
    pub delayed_position: f64,
    /// Coefficient of `x1(t - tau)^2` (paper: 0.025).
    pub delayed_position_sq: f64,
    /// Coefficient of `x2(t - tau)` (paper: 0.01).
    pub delayed_velocity: f64,
    /// Forcing amplitude `F` (paper: 62.5).
    pub forcing_amplitude: f64,
    /// Forcing angular frequency `w` in rad/s (paper: 1.29).
    pub forcing_freq_rad_s: f64,
    /// Input gain `k_true` on the velocity equation (not given by the paper; 1).
    pub k_true: f64,
    /// Physical actuator limit `|v| <= v_limit` (not in the paper): twice the largest command of
    /// the clean paper run (255), so it never acts there, but a plant fed bad or stale data by an
    /// attack saturates instead of diverging to infinity.
    pub v_limit: f64,
    /// Standard deviation of the sensor's own Gaussian noise on position and velocity (not an
    /// attack; 0 in the paper).
    #[serde(deserialize_with = "crate::pairs::pair")]
    pub sensor_noise: [f64; 2],
    /// Seed of that noise (robot `l` draws from `noise_seed + l`).
    pub noise_seed: u64,
}

impl Default for DuffingParams {
    fn default() -> Self {
        Self {
            cubic: 1.0 / 6.25,
            stiffness: 1.0,
            damping: 0.1,
            delayed_position: 0.025,
            delayed_position_sq: 0.025,
            delayed_velocity: 0.01,
            forcing_amplitude: 62.5,
            forcing_freq_rad_s: 1.29,
            k_true: 1.0,
            v_limit: 500.0,
            sensor_noise: [0.0, 0.0],
            noise_seed: 0,
        }
    }
}

impl DuffingParams {
    /// Right-hand side of eq. (94) at time `t_s`, state `x`, delayed state `xd` and input `v`.
    pub fn derivative(&self, t_s: f64, x: &State, xd: &State, v: f64) -> State {
        let accel = -self.cubic * x[0].powi(3) - self.stiffness * x[0] - self.damping * x[1]
            + self.delayed_position * xd[0]
            + self.delayed_position_sq * xd[0] * xd[0]
            + self.delayed_velocity * xd[1]
            + self.forcing_amplitude * (self.forcing_freq_rad_s * t_s).cos()
            + self.k_true * v;
        State::new(x[1], accel)
    }
}

/// One classical RK4 step of `x' = f(t, x)` from `t` over `h`.
pub fn rk4_step(f: impl Fn(f64, &State) -> State, t: f64, x: &State, h: f64) -> State {
    let k1 = f(t, x);
    let k2 = f(t + 0.5 * h, &(x + k1 * (0.5 * h)));
    let k3 = f(t + 0.5 * h, &(x + k2 * (0.5 * h)));
    let k4 = f(t + h, &(x + k3 * h));
    x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

/// A robot's true dynamics: eq. (94) with its delay history, advanced one sample at a time.
#[derive(Debug, Clone)]
pub struct DuffingPlant {
    params: DuffingParams,
    ts_s: f64,
    delay_samples: usize,
    step: u64,
    state: State,
    /// States at steps `step - delay_samples ..= step` (oldest first), padded with the initial state.
    history: VecDeque<State>,
}

impl DuffingPlant {
    /// A plant at `initial` at step 0 with sample period `ts_s` and delay `tau = delay_samples * ts_s`.
    pub fn new(params: DuffingParams, ts_s: f64, delay_samples: usize, initial: State) -> Self {
        // The forcing's cos: this process's CPU-independent one.
        crate::math::numerics::ensure_linked();
        let history = std::iter::repeat_n(initial, delay_samples + 1).collect();
        Self {
            params,
            ts_s,
            delay_samples,
            step: 0,
            state: initial,
            history,
        }
    }

    /// The current true state `a_l(u)`.
    pub fn state(&self) -> State {
        self.state
    }

    /// The current step `u`.
    pub fn step_index(&self) -> u64 {
        self.step
    }

    /// Time of the current step in seconds.
    pub fn time_s(&self) -> f64 {
        self.step as f64 * self.ts_s
    }

    /// Advances one sample with the input `v` held (zero-order hold) and returns `a_l(u+1)`.
    /// The actuator saturates at `v_limit`; a non-finite `v` is applied as zero (an actuator
    /// cannot apply NaN).
    pub fn advance(&mut self, v: f64) -> State {
        let limit = self.params.v_limit;
        let v = if v.is_finite() {
            v.clamp(-limit, limit)
        } else {
            0.0
        };
        let t0 = self.time_s();
        let h = self.ts_s;
        let next = if self.delay_samples == 0 {
            let p = self.params;
            rk4_step(|t, x| p.derivative(t, x, x, v), t0, &self.state, h)
        } else {
            // x(t0 + s - tau) lies between history[0] (step u - T) and history[1] (step u - T + 1).
            let (xa, xb) = (self.history[0], self.history[1]);
            let p = self.params;
            rk4_step(
                |t, x| {
                    let frac = ((t - t0) / h).clamp(0.0, 1.0);
                    let xd = xa + (xb - xa) * frac;
                    p.derivative(t, x, &xd, v)
                },
                t0,
                &self.state,
                h,
            )
        };
        self.state = next;
        self.step += 1;
        self.history.pop_front();
        self.history.push_back(next);
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Integrates the linear oscillator x'' = -x from (1, 0) to t = 1 with `n` RK4 steps and
    /// returns the error against the exact solution (cos t, -sin t).
    fn oscillator_error(n: usize) -> f64 {
        let h = 1.0 / n as f64;
        let mut x = State::new(1.0, 0.0);
        for i in 0..n {
            x = rk4_step(|_, x| State::new(x[1], -x[0]), i as f64 * h, &x, h);
        }
        (x - State::new(1f64.cos(), -1f64.sin())).norm()
    }

    #[test]
    fn rk4_matches_linear_oscillator() {
        assert!(oscillator_error(100) < 1e-9, "{}", oscillator_error(100));
    }

    #[test]
    fn rk4_has_fourth_order_convergence() {
        // Halving h should divide the global error by 2^4 = 16.
        let orders: Vec<f64> = [10, 20, 40]
            .iter()
            .map(|&n| (oscillator_error(n) / oscillator_error(2 * n)).log2())
            .collect();
        for p in orders {
            assert!((p - 4.0).abs() < 0.1, "observed order {p}");
        }
    }

    #[test]
    fn plant_with_everything_off_is_the_oscillator() {
        // Cubic, damping, delayed terms and forcing set to zero: the plant is x'' = -x + v.
        let params = DuffingParams {
            cubic: 0.0,
            damping: 0.0,
            delayed_position: 0.0,
            delayed_position_sq: 0.0,
            delayed_velocity: 0.0,
            forcing_amplitude: 0.0,
            ..DuffingParams::default()
        };
        let mut plant = DuffingPlant::new(params, 0.01, 3, State::new(1.0, 0.0));
        for _ in 0..100 {
            plant.advance(0.0);
        }
        assert!((plant.state() - State::new(1f64.cos(), -1f64.sin())).norm() < 1e-9);
        assert_eq!(plant.step_index(), 100);
    }

    #[test]
    fn delayed_terms_read_the_history() {
        // Only the delayed-position term on: x2' = x1(t - tau). From rest at x1 = 1 with a
        // constant pre-history, over the first T steps x1(t - tau) = 1, so x2 grows by exactly
        // Ts per step while x1 stays close to 1.
        let params = DuffingParams {
            cubic: 0.0,
            stiffness: 0.0,
            damping: 0.0,
            delayed_position: 1.0,
            delayed_position_sq: 0.0,
            delayed_velocity: 0.0,
            forcing_amplitude: 0.0,
            ..DuffingParams::default()
        };
        let mut plant = DuffingPlant::new(params, 0.1, 2, State::new(1.0, 0.0));
        let a1 = plant.advance(0.0);
        assert!((a1[1] - 0.1).abs() < 1e-12);
        assert!((a1[0] - 1.005).abs() < 1e-12);
    }

    #[test]
    fn nan_input_is_applied_as_zero() {
        let mut a = DuffingPlant::new(DuffingParams::default(), 0.05, 1, State::new(0.5, 0.1));
        let mut b = a.clone();
        assert_eq!(a.advance(f64::NAN), b.advance(0.0));
    }
}
