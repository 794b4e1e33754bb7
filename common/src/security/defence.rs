//! Defences of the controller side against false data (section 5's "security constraints"),
//! pure and per value stream: one [`Guard`] screens the robot's own measurement, one more each
//! in-neighbour's samples. [`wmsr`] is the resilient neighbour filter.
//!
//! A guard keeps the state it last let through (`last`, the estimate) and tests each new value
//! `y` against it:
//! - plausibility: finite, `|y_i| <= state_bound_i` (what the robot can physically reach) and
//!   `|y_i - last_i| <= rate_bound_i` (what it can physically change in one sample);
//! - consistency with the one-step prediction: the position must follow the velocities,
//!   `|y_1 - last_1 - Ts/2 (last_2 + y_2)| <= kinematic_tol` (trapezoidal kinematics: model-free,
//!   so it cannot confirm itself the way a test against the learned model can; the clean paper
//!   run stays below 0.0008), and the velocity must be near its prediction `v_hat`,
//!   `|y_2 - v_hat| <= velocity_tol` (for the own measurement `v_hat` is the fuzzy model's
//!   prediction plus its last error, for a neighbour the last velocity).
//!
//! A value that passes the physics (plausibility and kinematics) is used even when its velocity
//! is off the prediction: that alarm is raised, but an actuator attack or a model error looks
//! the same as a velocity lie there, and hiding a real disturbance from the controller is worse.
//! What replaces a value that fails the physics, in this order:
//! 1. velocity consistent, position not (a position lie: bias, ramp): the position is
//!    reconstructed from the velocity, `[last_1 + Ts/2 (last_2 + y_2), y_2]`, for at most
//!    `reconstruct_max` consecutive steps. The kinematic gate widens by 10% of
//!    `kinematic_tol` per reconstructed step, for the drift of the integration;
//! 2. otherwise, and for missing values, the prediction `[last_1 + Ts/2 (last_2 + v_hat), v_hat]`,
//!    for at most `predict_max` consecutive steps;
//! 3. past those budgets, the guard re-synchronises: it takes the next value that is within the
//!    physical bounds, whatever the other tests say, and starts again from it.
//!
//! Step 3 is the way back: an estimate that drifted cannot lock out true values for good (what a
//! simple innovation test did: after one false alarm its estimate drifted away and every true
//! value after it failed the test). Its price is stated plainly: an offset that
//! outlasts the budgets is let in at re-synchronisation, because one stream alone cannot tell a
//! constant offset from the truth once the jump that revealed it is in the past.

use serde::{Deserialize, Serialize};

use crate::State;

/// Thresholds of a [`Guard`] (from the scenario's `[security]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GuardParams {
    /// Sample period (s).
    pub ts_s: f64,
    /// Run the plausibility tests.
    pub plausibility: bool,
    /// Largest physically possible `|position|`, `|velocity|`.
    pub state_bound: [f64; 2],
    /// Largest physically possible change per sample.
    pub rate_bound: [f64; 2],
    /// Run the consistency tests.
    pub consistency: bool,
    /// Tolerance of the kinematic test.
    pub kinematic_tol: f64,
    /// Tolerance of the velocity test.
    pub velocity_tol: f64,
    /// Most consecutive steps a prediction replaces a missing or rejected value (0: hold the last).
    pub predict_max: u32,
    /// Most consecutive steps a position is reconstructed from a consistent velocity.
    pub reconstruct_max: u32,
}

/// Where the value a guard let through came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The value itself.
    Accepted,
    /// The one-step prediction (value missing or rejected).
    Predicted,
    /// The last value (no prediction allowed, or none possible).
    Held,
    /// The position reconstructed from the value's velocity.
    Reconstructed,
    /// The value, taken at re-synchronisation although a test failed.
    Resynced,
}

/// What a guard decided for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Screened {
    /// The value to use.
    pub state: State,
    /// Where it came from.
    pub source: Source,
    /// The value failed a plausibility test (an alarm).
    pub implausible: bool,
    /// The value failed a consistency test (an alarm).
    pub inconsistent: bool,
}

/// One value stream's screen.
#[derive(Debug, Clone, Default)]
pub struct Guard {
    /// The estimate: the value last let through.
    last: Option<State>,
    /// Used until a first value is let through.
    start: State,
    /// The raw value of the previous step, if it had one (the stream test needs two in a row).
    prev_raw: Option<State>,
    /// Which consistency test the next value faces.
    trust: Trust,
    /// Consecutive steps not taken as they came (predicted, reconstructed or held).
    since: u32,
    /// Whether the stream's failures look like noise rather than a lie.
    noise: NoiseWatch,
}

/// What a guard makes of its stream, which decides the consistency test of the next value.
///
/// | from | event | to |
/// |---|---|---|
/// | any | a value is taken (accepted, noisy, re-synchronised) | `Trusted` |
/// | any | a value fails a test and is not taken | `Suspected` |
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
enum Trust {
    /// Two consecutive raw values must obey kinematics.
    #[default]
    Trusted,
    /// A value failed a test and the stream has not come back since: a value must come back
    /// to the estimate.
    Suspected,
}

/// Whether a stream is noisy: zero-mean noise fails the stream test with random signs, an
/// offset or a drift with one sign.
///
/// | from | event | to |
/// |---|---|---|
/// | `Quiet` | a failure, with [`NOISY_FLIPS`] sign flips among the last 10 failing residuals | `Noisy` |
/// | `Noisy` | [`CALM_STEPS`] consecutive passes of the stream test | `Quiet` |
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
enum Noise {
    /// Failures are treated as lies.
    #[default]
    Quiet,
    /// Values are used as they come, still with the alarm (reconstructing from the velocity
    /// would integrate the noise).
    Noisy,
}

/// The evidence for [`Noise`]: the failing residuals' signs and the passes since a failure.
#[derive(Debug, Clone, Copy, Default)]
struct NoiseWatch {
    /// Sign of the last failing stream residual.
    last_sign: Option<bool>,
    /// Whether each of the last 16 failing residuals flipped the sign.
    flips: u16,
    /// Consecutive passes of the stream test.
    calm: u32,
    state: Noise,
}

impl NoiseWatch {
    /// A value's stream test: [`CALM_STEPS`] passes in a row end a noisy spell.
    fn stream_test(&mut self, passed: bool) {
        self.calm = if passed { self.calm + 1 } else { 0 };
        if self.calm >= CALM_STEPS {
            self.state = Noise::Quiet;
        }
    }

    /// A value failed: notes the sign of its kinematic residual beyond `tol` (if it has one);
    /// [`NOISY_FLIPS`] recent sign flips make the stream noisy.
    fn failed(&mut self, residual: Option<f64>, tol: f64) {
        if let Some(r) = residual.filter(|r| r.abs() > tol) {
            let sign = r > 0.0;
            let flipped = self.last_sign.is_some_and(|s| s != sign);
            self.flips = (self.flips << 1) | flipped as u16;
            self.last_sign = Some(sign);
        }
        if (self.flips & 0x3ff).count_ones() >= NOISY_FLIPS {
            self.state = Noise::Noisy;
        }
    }
}

/// Alarms of one screened value.
#[derive(Debug, Clone, Copy, Default)]
struct Alarms {
    implausible: bool,
    inconsistent: bool,
}

/// Sign flips among the last 10 failing stream residuals that make a stream noisy rather than
/// lying (an offset fails once at each end, a drift with one sign).
const NOISY_FLIPS: u32 = 4;

/// Consecutive passes of the stream test that end a noisy spell.
const CALM_STEPS: u32 = 5;

impl Guard {
    /// A guard that has seen nothing yet; it gives `start` until a first value arrives, and
    /// takes the first value within the physical bounds.
    pub fn new(start: State) -> Self {
        Self {
            last: None,
            start,
            prev_raw: None,
            trust: Trust::Trusted,
            since: 0,
            noise: NoiseWatch::default(),
        }
    }

    /// A guard whose last value was `last` (and the raw stream's too).
    pub fn from_last(last: State) -> Self {
        Self {
            last: Some(last),
            prev_raw: Some(last),
            ..Self::new(last)
        }
    }

    /// The value last let through.
    pub fn last(&self) -> Option<State> {
        self.last
    }

    /// The one-step prediction from the last value with predicted velocity `v_hat`.
    pub fn prediction(&self, p: &GuardParams, v_hat: Option<f64>) -> Option<State> {
        let last = self.last?;
        let v = v_hat.filter(|v| v.is_finite()).unwrap_or(last[1]);
        Some(State::new(last[0] + p.ts_s / 2.0 * (last[1] + v), v))
    }

    /// Screens this step's value (`None`: missing). `v_hat` is the predicted velocity, if a
    /// model gives one. `extra_inconsistent` is a further consistency test of the caller (the
    /// invariant set of eq. 88), asked only when the built-in tests pass.
    pub fn screen(
        &mut self,
        p: &GuardParams,
        value: Option<State>,
        v_hat: Option<f64>,
        extra_inconsistent: impl FnOnce(&State) -> bool,
    ) -> Screened {
        let value = value.filter(|y| y.iter().all(|v| v.is_finite()));
        let prev_raw = std::mem::replace(&mut self.prev_raw, value);
        let in_bounds =
            |y: &State| (0..2).all(|i| !p.plausibility || y[i].abs() <= p.state_bound[i]);
        let Some(last) = self.last else {
            // Nothing to compare with: the first value in bounds starts the stream.
            return match value {
                Some(y) if in_bounds(&y) => self.take(y, Source::Accepted, Alarms::default()),
                other => self.held_at_start(other.is_some()),
            };
        };
        let k = self.since;
        let v = v_hat.filter(|v| v.is_finite()).unwrap_or(last[1]);
        let kinematic = |a: &State, b: &State| b[0] - a[0] - p.ts_s / 2.0 * (a[1] + b[1]);
        let mut alarms = Alarms::default();
        if let Some(y) = value {
            // Rates over the steps since the estimate was last a measurement.
            let rate_ok = |i: usize| {
                !p.plausibility || (y[i] - last[i]).abs() <= p.rate_bound[i] * (1 + k) as f64
            };
            alarms.implausible = !in_bounds(&y) || !rate_ok(0) || !rate_ok(1);
            let velocity_ok = !p.consistency || (y[1] - v).abs() <= p.velocity_tol;
            let stream_ok = prev_raw.is_none_or(|a| kinematic(&a, &y).abs() <= p.kinematic_tol);
            self.noise.stream_test(stream_ok);
            let consistent = !p.consistency
                || match self.trust {
                    // Two consecutive raw values must obey kinematics (after a gap there is
                    // nothing to compare: a denial is not a lie).
                    Trust::Trusted => stream_ok,
                    // The value must come back to the estimate, whose drift the gate allows
                    // for (10% of the tolerance per step).
                    Trust::Suspected => {
                        kinematic(&last, &y).abs() <= p.kinematic_tol * (1.0 + 0.1 * k as f64)
                    }
                };
            let mut extra = false;
            if !alarms.implausible && consistent {
                // Physically consistent. A velocity off its prediction is an alarm but not a
                // reason to replace it: an actuator attack or a model error looks the same,
                // and hiding a real disturbance from the controller is worse than the lie.
                extra = p.consistency && extra_inconsistent(&y);
                if !extra {
                    let velocity_alarm = Alarms {
                        implausible: false,
                        inconsistent: !velocity_ok,
                    };
                    return self.take(y, Source::Accepted, velocity_alarm);
                }
            }
            alarms.inconsistent = p.consistency && !alarms.implausible;
            self.trust = Trust::Suspected;
            self.noise
                .failed(prev_raw.map(|a| kinematic(&a, &y)), p.kinematic_tol);
            if alarms.inconsistent && self.noise.state == Noise::Noisy {
                return self.take(y, Source::Accepted, alarms);
            }
            // A position lie: the velocity is physical and where the model expects it.
            let position_only = in_bounds(&y) && rate_ok(1) && velocity_ok && !extra;
            if p.consistency && position_only && k < p.reconstruct_max {
                let state = State::new(last[0] + p.ts_s / 2.0 * (last[1] + y[1]), y[1]);
                return self.keep(state, Source::Reconstructed, alarms);
            }
        }
        let failed = alarms.implausible || alarms.inconsistent;
        let resync = value.filter(|y| failed && in_bounds(y));
        self.stand_in(p, v, resync, alarms)
    }

    /// Before any value was let through: the start, held (`implausible` if a value came).
    fn held_at_start(&self, implausible: bool) -> Screened {
        Screened {
            state: self.start,
            source: Source::Held,
            implausible,
            inconsistent: false,
        }
    }

    /// What stands in for a value that was not accepted: the prediction (within its budget),
    /// else the value itself if it may re-synchronise (`resync`: within the physical bounds),
    /// else the last value, held.
    fn stand_in(
        &mut self,
        p: &GuardParams,
        v: f64,
        resync: Option<State>,
        alarms: Alarms,
    ) -> Screened {
        if self.since < p.predict_max {
            if let Some(pred) = self.prediction(p, Some(v)) {
                return self.keep(pred, Source::Predicted, alarms);
            }
        }
        match (resync, self.last) {
            // The way back: past the budgets (at once, if they are 0), a value within the
            // physical bounds is taken even though it failed a test.
            (Some(y), _) => self.take(y, Source::Resynced, alarms),
            (None, last) => {
                self.since += 1;
                screened(last.unwrap_or(self.start), Source::Held, alarms)
            }
        }
    }

    /// Lets `state` through in the value's place: the estimate moves, the stream is still
    /// suspected.
    fn keep(&mut self, state: State, source: Source, alarms: Alarms) -> Screened {
        self.since += 1;
        self.last = Some(state);
        screened(state, source, alarms)
    }

    /// Lets the value `y` through: the stream is trusted again.
    fn take(&mut self, y: State, source: Source, alarms: Alarms) -> Screened {
        self.last = Some(y);
        self.trust = Trust::Trusted;
        self.since = 0;
        screened(y, source, alarms)
    }
}

fn screened(state: State, source: Source, alarms: Alarms) -> Screened {
    Screened {
        state,
        source,
        implausible: alarms.implausible,
        inconsistent: alarms.inconsistent,
    }
}

/// The W-MSR filter (weighted mean-subsequence-reduced; LeBlanc et al., 2013), per state
/// component: of the neighbour values above the robot's own, the `f` largest are removed, and
/// of those below, the `f` smallest. A removed value is replaced by the robot's own, so its
/// term drops out of the consensus error. Returns, per neighbour, whether any component of it
/// was removed.
pub fn wmsr(own: &State, values: &mut [State], f: usize) -> Vec<bool> {
    let mut trimmed = vec![false; values.len()];
    for i in 0..2 {
        let mut order: Vec<usize> = (0..values.len()).collect();
        // Total order: NaN cannot reach here (guards screen it), but be total anyway.
        order.sort_by(|&a, &b| values[a][i].total_cmp(&values[b][i]));
        let above: Vec<usize> = order
            .iter()
            .rev()
            .copied()
            .filter(|&k| values[k][i] > own[i])
            .take(f)
            .collect();
        let below: Vec<usize> = order
            .iter()
            .copied()
            .filter(|&k| values[k][i] < own[i])
            .take(f)
            .collect();
        for k in above.into_iter().chain(below) {
            values[k][i] = own[i];
            trimmed[k] = true;
        }
    }
    trimmed
}

/// A guard's alarms, by test (`{"implausible": n, "inconsistent": m}` in `summary.json`; an
/// older summary's `[n, m]` still reads).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct GuardAlarms {
    /// Values outside the plausible box (non-finite ones among them).
    pub implausible: u64,
    /// Values too far from the guard's prediction.
    pub inconsistent: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: GuardParams = GuardParams {
        ts_s: 0.05,
        plausibility: true,
        state_bound: [10.0, 50.0],
        rate_bound: [2.0, 20.0],
        consistency: true,
        kinematic_tol: 0.01,
        velocity_tol: 5.0,
        predict_max: 3,
        reconstruct_max: 6,
    };

    fn ok(_: &State) -> bool {
        false
    }

    /// A true trajectory at constant velocity 1: position advances by Ts per step.
    fn truth(k: u32) -> State {
        State::new(0.05 * k as f64, 1.0)
    }

    #[test]
    fn a_smooth_stream_passes_untouched() {
        let mut g = Guard::from_last(truth(0));
        for k in 1..50 {
            let s = g.screen(&P, Some(truth(k)), Some(1.0), ok);
            assert_eq!((s.state, s.source), (truth(k), Source::Accepted));
            assert!(!s.implausible && !s.inconsistent);
        }
    }

    #[test]
    fn a_position_lie_is_reconstructed_from_the_velocity_then_resynchronised() {
        let mut g = Guard::from_last(truth(0));
        // A +1 position offset from step 1 on: kinematically impossible at the jump.
        let biased = |k| truth(k) + State::new(1.0, 0.0);
        for k in 1..=6 {
            let s = g.screen(&P, Some(biased(k)), Some(1.0), ok);
            assert_eq!(s.source, Source::Reconstructed, "step {k}");
            assert!(s.inconsistent);
            assert!(
                (s.state - truth(k)).norm() < 1e-12,
                "step {k}: {:?}",
                s.state
            );
        }
        // The budget (6) is spent: the next value is taken, flagged, and is the new reference.
        let s = g.screen(&P, Some(biased(7)), Some(1.0), ok);
        assert_eq!((s.source, s.state), (Source::Resynced, biased(7)));
        let s = g.screen(&P, Some(biased(8)), Some(1.0), ok);
        assert_eq!(s.source, Source::Accepted);
    }

    #[test]
    fn a_lie_that_ends_within_the_budget_is_left_behind() {
        let mut g = Guard::from_last(truth(0));
        for k in 1..=3 {
            g.screen(&P, Some(truth(k) + State::new(1.0, 0.0)), Some(1.0), ok);
        }
        // The bias is gone: the true value matches the reconstruction and is accepted.
        let s = g.screen(&P, Some(truth(4)), Some(1.0), ok);
        assert_eq!(s.source, Source::Accepted);
        assert!(!s.inconsistent);
    }

    #[test]
    fn a_noisy_stream_is_used_as_it_comes_with_the_alarm() {
        // Position noise of +-0.02 (twice the kinematic tolerance), alternating: the stream
        // residuals alternate in sign. Suspected from the first failure, the values are
        // reconstructed until the fourth sign flip (step 5) makes the stream noisy.
        let noise = |k: u32| if k % 2 == 1 { 0.02 } else { -0.02 };
        let noisy = |k: u32| truth(k) + State::new(noise(k), 0.0);
        let mut g = Guard::from_last(truth(0));
        for k in 1..=4 {
            let s = g.screen(&P, Some(noisy(k)), Some(1.0), ok);
            assert_eq!(s.source, Source::Reconstructed, "step {k}");
        }
        for k in 5..=10 {
            let s = g.screen(&P, Some(noisy(k)), Some(1.0), ok);
            assert_eq!(
                (s.source, s.state),
                (Source::Accepted, noisy(k)),
                "step {k}"
            );
            assert!(s.inconsistent && !s.implausible, "step {k}");
        }
        // The noise stops: the first clean value still jumps (a failure, taken as noise), the
        // next ones pass without an alarm.
        let s = g.screen(&P, Some(truth(11)), Some(1.0), ok);
        assert_eq!((s.source, s.inconsistent), (Source::Accepted, true));
        for k in 12..=20 {
            let s = g.screen(&P, Some(truth(k)), Some(1.0), ok);
            assert_eq!(s.source, Source::Accepted, "step {k}");
            assert!(!s.inconsistent, "step {k}");
        }
        assert_eq!(g.noise.state, Noise::Quiet);
        assert_eq!(g.trust, Trust::Trusted);
    }

    #[test]
    fn a_velocity_lie_is_predicted_not_reconstructed() {
        let mut g = Guard::from_last(truth(0));
        // Velocity +8 (beyond velocity_tol 5 around the prediction 1): the prediction is used.
        let s = g.screen(&P, Some(truth(1) + State::new(0.0, 8.0)), Some(1.0), ok);
        assert_eq!(s.source, Source::Predicted);
        assert!((s.state - truth(1)).norm() < 1e-12);
    }

    #[test]
    fn the_way_back_from_a_drifted_estimate_takes_the_true_value() {
        // The estimate is 0.5 off (a false alarm drifted it): true values fail the kinematic
        // test, but only until the budget is spent; then the truth is taken and kept.
        let mut g = Guard::from_last(truth(0) + State::new(0.5, 0.0));
        let sources: Vec<Source> = (1..=9)
            .map(|k| g.screen(&P, Some(truth(k)), Some(1.0), ok).source)
            .collect();
        assert_eq!(sources[..6], [Source::Reconstructed; 6]);
        assert_eq!(sources[6], Source::Resynced);
        assert_eq!(sources[7..], [Source::Accepted; 2]);
        assert_eq!(g.last(), Some(truth(9)));
    }

    #[test]
    fn a_model_error_is_an_alarm_but_the_value_is_used() {
        // The model predicts velocity 3, the (true, kinematically consistent) stream has 1.
        let p = GuardParams {
            velocity_tol: 1.0,
            ..P
        };
        let mut g = Guard::from_last(truth(0));
        for k in 1..=5 {
            let s = g.screen(&p, Some(truth(k)), Some(3.0), ok);
            assert_eq!((s.source, s.state), (Source::Accepted, truth(k)));
            assert!(s.inconsistent && !s.implausible);
        }
    }

    #[test]
    fn missing_values_are_predicted_for_a_bounded_time_then_held() {
        let mut g = Guard::from_last(truth(0));
        let s: Vec<Source> = (1..=5)
            .map(|_| g.screen(&P, None, Some(1.0), ok).source)
            .collect();
        assert_eq!(
            s,
            [
                Source::Predicted,
                Source::Predicted,
                Source::Predicted,
                Source::Held,
                Source::Held
            ]
        );
        // Hold means the last prediction (step 3), not the last measurement.
        assert!((g.last().unwrap() - truth(3)).norm() < 1e-12);
        let held = g.screen(&P, None, None, ok);
        assert!(!held.implausible && !held.inconsistent);
    }

    #[test]
    fn non_finite_and_impossible_values_never_pass() {
        let mut g = Guard::from_last(truth(0));
        for bad in [
            State::new(f64::NAN, 1.0),
            State::new(f64::INFINITY, 1.0),
            State::new(0.05, 1e6),
            State::new(50.0, 1.0),
        ] {
            let s = g.screen(&P, Some(bad), Some(1.0), ok);
            assert!(s.state.iter().all(|v| v.is_finite() && v.abs() < 10.0));
            assert_ne!(s.source, Source::Accepted);
        }
        // Out of the physical bounds is never taken, even past the budget.
        let s = g.screen(&P, Some(State::new(50.0, 1.0)), Some(1.0), ok);
        assert_eq!(s.source, Source::Held);
        assert!(s.implausible);
    }

    #[test]
    fn switched_off_tests_accept_everything_finite() {
        let p = GuardParams {
            plausibility: false,
            consistency: false,
            predict_max: 0,
            ..P
        };
        let mut g = Guard::from_last(truth(0));
        let y = State::new(500.0, -300.0);
        assert_eq!(
            g.screen(&p, Some(y), Some(1.0), ok).source,
            Source::Accepted
        );
        // Missing with no prediction budget: hold, as without defences.
        let s = g.screen(&p, None, Some(1.0), ok);
        assert_eq!((s.source, s.state), (Source::Held, y));
    }

    #[test]
    fn the_extra_test_is_asked_only_when_the_others_pass() {
        let mut g = Guard::from_last(truth(0));
        let s = g.screen(&P, Some(truth(1)), Some(1.0), |_| true);
        assert!(s.inconsistent && s.source == Source::Predicted);
        let mut asked = false;
        g.screen(&P, Some(State::new(9.0, 1.0)), Some(1.0), |_| {
            asked = true;
            false
        });
        assert!(!asked);
    }

    #[test]
    fn wmsr_removes_f_extremes_on_each_side_of_own_value() {
        let own = State::new(0.0, 0.0);
        let mut v = vec![
            State::new(5.0, 0.1),
            State::new(0.2, -0.1),
            State::new(-0.1, 9.0),
        ];
        let t = wmsr(&own, &mut v, 1);
        // Position: 5.0 (largest above) and -0.1 (smallest below) removed; velocity: 9.0 and -0.1.
        assert_eq!(v[0], State::new(0.0, 0.1));
        assert_eq!(v[1], State::new(0.2, 0.0));
        assert_eq!(v[2], State::new(0.0, 0.0));
        assert_eq!(t, vec![true, true, true]);
        // f = 0 removes nothing.
        let mut w = vec![State::new(5.0, 5.0)];
        assert_eq!(wmsr(&own, &mut w, 0), vec![false]);
        assert_eq!(w[0], State::new(5.0, 5.0));
    }
}
