//! One robot, split the way a real robot is: the plant side (true dynamics, sensor, actuator) and
//! the controller side, which only ever sees the measurement and what neighbours sent.
//!
//! This is the per-robot code that both the in-process runner and the agent process run.
//!
//! Delays and missing data, on the controller side:
//! - a neighbour's sample of step `s` is used at step `s + T` (eq. 10 with `a_m(u - T)`);
//! - before the start (`u < T`) the neighbour term is zero: no sample can have arrived yet, and
//!   zero is the consensus target. This needs no communication and is the same in every runtime;
//! - a sample that did not arrive is replaced by the neighbour's latest older sample (hold) and
//!   the step is flagged [`flags::MISSING_SAMPLE`];
//! - a non-finite measurement is replaced by the last good one and flagged.

use std::collections::VecDeque;

use crate::attack::PlantAttacks;
use crate::auth::{self, EdgeKey, RunKey};
use crate::control::{Control, Controller};
use crate::graph::{consensus_error, Graph};
use crate::mpc::MpcError;
use crate::plant::DuffingPlant;
use crate::scenario::Scenario;
use crate::{RobotId, State, Step};

/// Bit flags recorded per step and robot.
pub mod flags {
    /// A neighbour's sample for `u - T` was missing; an older one was held.
    pub const MISSING_SAMPLE: u32 = 1;
    /// The measurement was not finite; the last good one was used.
    pub const MEASUREMENT_REJECTED: u32 = 1 << 1;
    /// `v2` was saturated at `vmax`.
    pub const SATURATED: u32 = 1 << 2;
    /// The fuzzy systems fired no rule.
    pub const FUZZY_FALLBACK: u32 = 1 << 3;
    /// The learning update was skipped.
    pub const LEARNING_SKIPPED: u32 = 1 << 4;
    /// No measurement this step (sensor denial of service); the last good one was held.
    pub const MEASUREMENT_MISSING: u32 = 1 << 5;
}

/// A state sample from a neighbour, as the controller side receives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeighbourSample {
    /// Sender.
    pub from: RobotId,
    /// Step at which the sender measured it.
    pub step: Step,
    /// The sender's measured state.
    pub state: State,
    /// Sequence number on its edge (starts at 1).
    pub seq: u64,
    /// Authentication tag ([`crate::auth`]); zero when authentication is off.
    pub tag: [u8; crate::auth::TAG_LEN],
}

/// Why a neighbour sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// The sender is not an in-neighbour.
    NotANeighbour,
    /// NaN or infinite values.
    NonFinite,
    /// A sample for this step from this sender is already held.
    Duplicate,
    /// Older than every sample still needed.
    Stale,
    /// Its payload names another sender or receiver than the channel it came on.
    Misrouted,
    /// Its authentication tag does not verify (forged or altered).
    BadTag,
    /// Its sequence number is not newer than one already accepted (a replay).
    Replayed,
}

/// Counters of the controller side.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NodeCounters {
    /// Samples accepted.
    pub samples_accepted: u64,
    /// Samples refused, by reason: not a neighbour, non-finite, duplicate, stale, misrouted,
    /// bad tag, replayed.
    pub samples_rejected: [u64; 7],
    /// Neighbour terms that used a held sample.
    pub samples_missing: u64,
    /// Measurements rejected as non-finite.
    pub measurements_rejected: u64,
    /// Steps without a measurement (denied).
    pub measurements_missing: u64,
}

/// Everything the controller side produced at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeOutput {
    /// The measurement used.
    pub measured: State,
    /// Local consensus error `d_l(u)`, eq. (10).
    pub d: State,
    /// The controller's output.
    pub control: Control,
    /// [`flags`] bits.
    pub flags: u32,
}

#[derive(Debug, Clone)]
struct Inbox {
    from: RobotId,
    /// Samples by increasing step.
    samples: VecDeque<(Step, State)>,
    /// The edge's key when samples are authenticated.
    key: Option<EdgeKey>,
    /// Highest sequence number accepted (replays are refused).
    last_seq: u64,
}

/// The controller side of one robot.
#[derive(Debug, Clone)]
pub struct RobotNode {
    id: RobotId,
    normaliser: usize,
    delay: u64,
    history_len: usize,
    inboxes: Vec<Inbox>,
    d_history: VecDeque<State>,
    controller: Controller,
    last_good: State,
    counters: NodeCounters,
}

impl RobotNode {
    /// The controller side of robot `l` in a scenario.
    pub fn new(s: &Scenario, graph: &Graph, l: RobotId) -> Result<Self, MpcError> {
        let inboxes = graph
            .in_neighbours(l)
            .into_iter()
            .map(|from| Inbox {
                from,
                samples: VecDeque::new(),
                key: None,
                last_seq: 0,
            })
            .collect();
        Ok(Self {
            id: l,
            normaliser: s.robots(),
            delay: s.delay.samples as u64,
            history_len: s.mpc_history(),
            inboxes,
            d_history: VecDeque::with_capacity(s.mpc_history() + 1),
            controller: Controller::for_robot(s, l)?,
            last_good: s.initial_state(l),
            counters: NodeCounters::default(),
        })
    }

    /// This robot.
    pub fn id(&self) -> RobotId {
        self.id
    }

    /// Counters so far.
    pub fn counters(&self) -> NodeCounters {
        self.counters
    }

    /// The controller (for statistics).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// Authenticates incoming samples with the run's key (when the scenario says so).
    pub fn with_key(mut self, s: &Scenario, key: &RunKey) -> Self {
        if s.security.authenticate {
            let to = self.id;
            for i in &mut self.inboxes {
                i.key = Some(key.edge_key(i.from, to));
            }
        }
        self
    }

    /// Counts a sample refused before it could be offered (e.g. misrouted on the wire).
    pub fn refuse(&mut self, r: Rejection) {
        self.counters.samples_rejected[r as usize] += 1;
    }

    /// Offers a neighbour sample.
    pub fn receive(&mut self, sample: NeighbourSample) -> Result<(), Rejection> {
        let result = self.accept(sample);
        match result {
            Ok(()) => self.counters.samples_accepted += 1,
            Err(r) => self.counters.samples_rejected[r as usize] += 1,
        }
        result
    }

    fn accept(&mut self, sample: NeighbourSample) -> Result<(), Rejection> {
        let delay = self.delay;
        let inbox = self
            .inboxes
            .iter_mut()
            .find(|i| i.from == sample.from)
            .ok_or(Rejection::NotANeighbour)?;
        if let Some(key) = &inbox.key {
            let to = self.id;
            if !auth::verify(
                key,
                sample.from,
                to,
                sample.seq,
                sample.step,
                &sample.state,
                &sample.tag,
            ) {
                return Err(Rejection::BadTag);
            }
        }
        if inbox.key.is_some() && sample.seq <= inbox.last_seq {
            return Err(Rejection::Replayed);
        }
        if !sample.state.iter().all(|v| v.is_finite()) {
            return Err(Rejection::NonFinite);
        }
        inbox.last_seq = inbox.last_seq.max(sample.seq);
        let q = &mut inbox.samples;
        if q.iter().any(|(s, _)| *s == sample.step) {
            return Err(Rejection::Duplicate);
        }
        if let Some((newest, _)) = q.back() {
            if sample.step.0 + delay + 1 < newest.0 {
                return Err(Rejection::Stale);
            }
        }
        let pos = q
            .iter()
            .position(|(s, _)| *s > sample.step)
            .unwrap_or(q.len());
        q.insert(pos, (sample.step, sample.state));
        // Keep what the next steps can need: the newest T + 2 samples.
        while q.len() > delay as usize + 2 {
            q.pop_front();
        }
        Ok(())
    }

    /// The neighbour term `a_m(u - T)`, with the rules of the module docs. Returns the state and
    /// whether it was held.
    fn neighbour_state(inbox: &Inbox, wanted: Option<Step>) -> (State, bool) {
        let Some(wanted) = wanted else {
            return (State::zeros(), false);
        };
        match inbox.samples.iter().rev().find(|(s, _)| *s <= wanted) {
            Some((s, state)) => (*state, *s != wanted),
            None => (State::zeros(), true),
        }
    }

    /// One step at `u` with the measured state.
    pub fn step(&mut self, u: Step, measured: Option<State>) -> NodeOutput {
        let mut flags = 0;
        let measured = match measured {
            Some(m) if m.iter().all(|v| v.is_finite()) => {
                self.last_good = m;
                m
            }
            Some(_) => {
                self.counters.measurements_rejected += 1;
                flags |= flags::MEASUREMENT_REJECTED;
                self.last_good
            }
            None => {
                self.counters.measurements_missing += 1;
                flags |= flags::MEASUREMENT_MISSING;
                self.last_good
            }
        };
        let wanted = u.back(self.delay);
        let mut neighbours = Vec::with_capacity(self.inboxes.len());
        for inbox in &self.inboxes {
            let (state, held) = Self::neighbour_state(inbox, wanted);
            if held {
                self.counters.samples_missing += 1;
                flags |= flags::MISSING_SAMPLE;
            }
            neighbours.push(state);
        }
        let d = consensus_error(&measured, &neighbours, self.normaliser);
        self.d_history.push_front(d);
        self.d_history.truncate(self.history_len + 1);
        let history = self.d_history.make_contiguous();
        let control = self.controller.step(&measured, history);
        if control.saturated {
            flags |= flags::SATURATED;
        }
        if control.fuzzy_fallback {
            flags |= flags::FUZZY_FALLBACK;
        }
        if control.learning_skipped {
            flags |= flags::LEARNING_SKIPPED;
        }
        NodeOutput {
            measured,
            d,
            control,
            flags,
        }
    }
}

/// Numbers and tags a robot's outgoing samples, one sequence per edge.
#[derive(Debug, Clone)]
pub struct Sender {
    from: RobotId,
    edges: Vec<(RobotId, Option<EdgeKey>, u64)>,
}

impl Sender {
    /// Robot `l`'s outgoing edges; tagged with the run key when the scenario authenticates.
    pub fn new(s: &Scenario, graph: &Graph, l: RobotId, key: &RunKey) -> Self {
        let edges = graph
            .out_neighbours(l)
            .into_iter()
            .map(|to| (to, s.security.authenticate.then(|| key.edge_key(l, to)), 0))
            .collect();
        Self { from: l, edges }
    }

    /// The samples of `state` at `step`, one per out-neighbour.
    pub fn samples(&mut self, step: Step, state: State) -> Vec<(RobotId, NeighbourSample)> {
        let from = self.from;
        self.edges
            .iter_mut()
            .map(|(to, key, seq)| {
                *seq += 1;
                let tag = key.as_ref().map_or([0; auth::TAG_LEN], |k| {
                    auth::tag(k, from, *to, *seq, step, &state)
                });
                (
                    *to,
                    NeighbourSample {
                        from,
                        step,
                        state,
                        seq: *seq,
                        tag,
                    },
                )
            })
            .collect()
    }
}

/// What is injected into a robot's sensor and actuator (eqs. 14-15): the attack-injection port
/// of the plant side. The controller side never sees it, only its effect on the measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    /// Added to the measurement: false data `delta_s`, eq. (14).
    pub sensor_bias: State,
    /// Multiplies the measurement before the bias (1 = none).
    pub sensor_scale: f64,
    /// Added to the applied command: `delta_a`, eq. (15).
    pub actuator_bias: f64,
}

impl Default for Injection {
    fn default() -> Self {
        Self {
            sensor_bias: State::zeros(),
            sensor_scale: 1.0,
            actuator_bias: 0.0,
        }
    }
}

/// The plant side of one robot: true dynamics, sensor and actuator, with the attack-injection
/// port (live [`Injection`]s) and the attacks a script scheduled on it.
#[derive(Debug, Clone)]
pub struct PlantSide {
    plant: DuffingPlant,
    ts_s: f64,
    injection: Injection,
    attacks: PlantAttacks,
}

impl PlantSide {
    /// Robot `l`'s plant at its initial state, nothing injected.
    pub fn new(s: &Scenario, l: RobotId) -> Self {
        let plant = DuffingPlant::new(s.plant, s.run.ts_s, s.delay.samples, s.initial_state(l));
        Self {
            plant,
            ts_s: s.run.ts_s,
            injection: Injection::default(),
            attacks: PlantAttacks::default(),
        }
    }

    /// With scheduled attacks (eqs. 14-15), applied by step.
    pub fn with_attacks(mut self, attacks: PlantAttacks) -> Self {
        self.attacks = attacks;
        self
    }

    /// The true state.
    pub fn true_state(&self) -> State {
        self.plant.state()
    }

    /// Sets what is injected from now on. Non-finite values are refused: a port that accepted
    /// NaN would let a malformed command corrupt the true plant.
    pub fn inject(&mut self, i: Injection) -> bool {
        let ok = i
            .sensor_bias
            .iter()
            .chain([&i.sensor_scale, &i.actuator_bias])
            .all(|v| v.is_finite());
        if ok {
            self.injection = i;
        }
        ok
    }

    /// What is injected now.
    pub fn injection(&self) -> Injection {
        self.injection
    }

    /// What the sensor reports this step: the scheduled attacks, then `scale * y + bias`;
    /// `None` if the sample is denied.
    pub fn measure(&mut self) -> Option<State> {
        let u = self.plant.step_index();
        let y = self.attacks.sensor(u, self.ts_s, self.plant.state())?;
        Some(y * self.injection.sensor_scale + self.injection.sensor_bias)
    }

    /// Applies the command through the actuator for one sample: scheduled attacks, then `+ delta_a`.
    pub fn actuate(&mut self, v: f64) -> State {
        let u = self.plant.step_index();
        let applied = self.attacks.actuator(u, self.ts_s, v) + self.injection.actuator_bias;
        self.plant.advance(applied)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(delay: usize) -> RobotNode {
        let mut s = Scenario::paper();
        s.delay.samples = delay;
        RobotNode::new(&s, &s.graph().unwrap(), RobotId(2)).unwrap() // robot 3 hears robot 4 only
    }

    /// An untagged sample (these nodes do not authenticate).
    fn sample(from: u16, step: u64, x: f64) -> NeighbourSample {
        NeighbourSample {
            from: RobotId(from),
            step: Step(step),
            state: State::new(x, 0.0),
            seq: step + 1,
            tag: [0; 32],
        }
    }

    #[test]
    fn authenticated_samples_refuse_forgeries_and_replays() {
        let s = Scenario::paper();
        let g = s.graph().unwrap();
        let key = RunKey::from_seed(42);
        let mut n = RobotNode::new(&s, &g, RobotId(2))
            .unwrap()
            .with_key(&s, &key);
        let mut sender = Sender::new(&s, &g, RobotId(3), &key); // robot 4 sends to 1, 2, 3
        let to_3 = |v: Vec<(RobotId, NeighbourSample)>| {
            v.into_iter().find(|(to, _)| *to == RobotId(2)).unwrap().1
        };
        let genuine = to_3(sender.samples(Step(0), State::new(0.4, 0.0)));
        assert_eq!(n.receive(genuine), Ok(()));
        // An outsider without the key: same fields, its own guess of a tag.
        let forged = NeighbourSample {
            step: Step(1),
            seq: 2,
            state: State::new(9.0, 0.0),
            tag: [7; 32],
            ..genuine
        };
        assert_eq!(n.receive(forged), Err(Rejection::BadTag));
        // A genuine sample altered in flight.
        let mut altered = to_3(sender.samples(Step(1), State::new(0.5, 0.0)));
        altered.state[0] = 9.0;
        assert_eq!(n.receive(altered), Err(Rejection::BadTag));
        // A replay of a genuine sample.
        assert_eq!(n.receive(genuine), Err(Rejection::Replayed));
        let next = to_3(sender.samples(Step(2), State::new(0.6, 0.0)));
        assert_eq!(n.receive(next), Ok(()));
        let c = n.counters();
        assert_eq!(
            (
                c.samples_accepted,
                c.samples_rejected[5],
                c.samples_rejected[6]
            ),
            (2, 2, 1)
        );
        // A sample tagged for another edge (robot 4 -> robot 1) does not verify on 4 -> 3.
        let other = sender
            .samples(Step(3), State::new(0.7, 0.0))
            .into_iter()
            .find(|(to, _)| *to == RobotId(0))
            .unwrap()
            .1;
        assert_eq!(n.receive(other), Err(Rejection::BadTag));
    }

    #[test]
    fn consensus_error_uses_the_delayed_sample() {
        let mut n = node(2);
        // Before any sample can be due (u < T), the neighbour term is zero.
        let out = n.step(Step(0), Some(State::new(1.0, 0.0)));
        assert_eq!(out.d, State::new(1.0, 0.0));
        assert_eq!(out.flags & flags::MISSING_SAMPLE, 0);
        for k in 0..3 {
            n.receive(sample(3, k, 0.4 * (k + 1) as f64)).unwrap();
        }
        // At u = 2 the sample of step 0 (0.4) is due: d = 1 - 0.4 / 4 = 0.9.
        let out = n.step(Step(2), Some(State::new(1.0, 0.0)));
        assert!((out.d[0] - 0.9).abs() < 1e-12);
        // At u = 4 the sample of step 2 (1.2) is due.
        let out = n.step(Step(4), Some(State::new(1.0, 0.0)));
        assert!((out.d[0] - (1.0 - 1.2 / 4.0)).abs() < 1e-12);
        assert_eq!(out.flags & flags::MISSING_SAMPLE, 0);
    }

    #[test]
    fn missing_sample_holds_the_last_and_is_flagged() {
        let mut n = node(1);
        n.receive(sample(3, 0, 2.0)).unwrap();
        // At u = 2 the sample of step 1 is due but never came: hold step 0's.
        let out = n.step(Step(2), Some(State::new(1.0, 0.0)));
        assert!((out.d[0] - 0.5).abs() < 1e-12);
        assert_ne!(out.flags & flags::MISSING_SAMPLE, 0);
        assert_eq!(n.counters().samples_missing, 1);
    }

    #[test]
    fn bad_samples_are_rejected_and_counted() {
        let mut n = node(1);
        assert_eq!(n.receive(sample(0, 0, 1.0)), Err(Rejection::NotANeighbour));
        assert_eq!(n.receive(sample(3, 0, f64::NAN)), Err(Rejection::NonFinite));
        n.receive(sample(3, 5, 1.0)).unwrap();
        assert_eq!(n.receive(sample(3, 5, 1.0)), Err(Rejection::Duplicate));
        assert_eq!(n.receive(sample(3, 1, 1.0)), Err(Rejection::Stale));
        assert_eq!(n.counters().samples_rejected, [1, 1, 1, 1, 0, 0, 0]);
        n.refuse(Rejection::Misrouted);
        assert_eq!(n.counters().samples_rejected[4], 1);
    }

    #[test]
    fn injection_port_corrupts_sensor_and_actuator_only() {
        let s = Scenario::paper();
        let mut a = PlantSide::new(&s, RobotId(0));
        let mut b = a.clone();
        assert!(a.inject(Injection {
            sensor_bias: State::new(2.0, 0.0),
            ..Injection::default()
        }));
        // Sensor false data: the report moves by the bias, the truth does not.
        assert_eq!(
            a.measure().unwrap(),
            b.measure().unwrap() + State::new(2.0, 0.0)
        );
        assert_eq!(a.true_state(), b.true_state());
        assert!(a.inject(Injection {
            actuator_bias: 5.0,
            ..Injection::default()
        }));
        // Actuator perturbation: applying v with bias 5 is applying v + 5.
        assert_eq!(a.actuate(1.0), b.actuate(6.0));
        assert!(!a.inject(Injection {
            actuator_bias: f64::NAN,
            ..Injection::default()
        }));
        assert_eq!(a.injection().actuator_bias, 5.0);
    }

    #[test]
    fn non_finite_measurement_uses_the_last_good_one() {
        let mut n = node(1);
        let good = n.step(Step(0), Some(State::new(0.3, 0.1)));
        let out = n.step(Step(1), Some(State::new(f64::NAN, 0.0)));
        assert_eq!(out.measured, good.measured);
        assert_ne!(out.flags & flags::MEASUREMENT_REJECTED, 0);
        assert!(out.control.v.is_finite());
    }
}
