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
//!
//! With the defences of the scenario's `[security]` on, the measurement and each neighbour's
//! due sample first pass a [`Guard`] (plausibility, consistency, prediction for missing or
//! rejected data for a bounded time, re-synchronisation), and the neighbour values the W-MSR
//! filter. Samples are taken into the inboxes at the start of the first step after the one
//! they were measured at, in a fixed order (by sender, step, sequence number, tag): so which of
//! two samples claiming the same step wins does not depend on arrival order, and the in-process
//! and multi-process runtimes agree bit for bit even under forgery.

use rand::rngs::Xoshiro256PlusPlus;
use rand::SeedableRng;
use std::collections::VecDeque;

use crate::math::control::{Control, Controller, ControllerParams, Feedback};
use crate::math::graph::{consensus_error, Graph};
use crate::math::plant::{DuffingParams, DuffingPlant};
use crate::math::theorem::MpcError;
use crate::security::attack::{gaussian, InForce, PlantEffect, Tamper, MAX_LAG};
use crate::security::auth::{self, EdgeKey, RunKey};
use crate::security::defence::{wmsr, Guard, GuardParams, Screened, Source};
use crate::security::sample::{NeighbourSample, Origin, Rejection};
use crate::trace::{flags, NodeCounters, StepRecord};
use crate::{RobotId, State, Step};

/// How far ahead of a robot a neighbour's sample may claim to be (steps): far beyond any real
/// lag between agents (real-time mode catches up in order), far below what memory minds.
pub const MAX_AHEAD: u64 = 1000;

/// Most samples waiting to be taken in.
pub const MAX_OFFERED: usize = 4096;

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

impl NodeOutput {
    /// The trajectory row of this output, with the true state and the true input gain.
    pub fn record(
        &self,
        step: Step,
        robot: RobotId,
        ts_s: f64,
        truth: State,
        input_gain: f64,
    ) -> StepRecord {
        let out = self;
        let c = &out.control;
        StepRecord {
            step: step.0,
            robot,
            t_s: step.0 as f64 * ts_s,
            state: [truth[0], truth[1]],
            measured: [out.measured[0], out.measured[1]],
            v1: c.v1,
            v2: c.v2,
            v: c.v,
            d: [out.d[0], out.d[1]],
            h_hat: c.h_hat,
            k_hat: c.k_hat,
            gain_ratio: input_gain / c.k_feedback,
            xi: c.xi,
            mpc: c.mpc,
            flags: out.flags,
            solve: c.solve,
        }
    }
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
    /// Screens the due samples.
    guard: Guard,
}

/// Everything one robot's controller side is built from (converted from the scenario by
/// `Scenario::robot_params`).
#[derive(Debug, Clone)]
pub struct RobotParams {
    /// Which robot.
    pub id: RobotId,
    /// Robots in the network (normalises the consensus error, eq. 10).
    pub robots: usize,
    /// The communication delay `T` in samples.
    pub delay: u64,
    /// Steps of consensus-error history the controller keeps.
    pub history_len: usize,
    /// The robot's initial state (where the measurement guard starts).
    pub initial_state: State,
    /// The guards' thresholds.
    pub guard: GuardParams,
    /// W-MSR's `F` when the filter is on.
    pub trim: Option<usize>,
    /// First step of the consistency tests.
    pub armed_from: u64,
    /// Multiple of the model's last error the velocity test allows.
    pub invariant_factor: f64,
    /// Whether samples on the edges are authenticated.
    pub authenticate: bool,
    /// The controller.
    pub controller: ControllerParams,
}

/// Everything one robot's plant side is built from (`Scenario::plant_params`).
#[derive(Debug, Clone, Copy)]
pub struct PlantParams {
    /// Dynamics, actuator and sensor noise (eq. 94).
    pub dynamics: DuffingParams,
    /// Sample period `Ts` (s).
    pub ts_s: f64,
    /// The dynamics' delay `tau` in samples.
    pub delay_samples: usize,
    /// The initial state.
    pub initial_state: State,
    /// Seed of this robot's sensor noise.
    pub noise_seed: u64,
}

/// One whole robot: plant side, controller side and its outgoing edges. Its step, in two
/// halves around the exchange of samples ([`Robot::sense`], then [`Robot::act`]), is the one
/// both the in-process runner and the agent process run.
#[derive(Debug, Clone)]
pub struct Robot {
    /// The plant side (true dynamics, sensor, actuator).
    pub plant: PlantSide,
    /// The attacks in force on it: its plant side's effect, its outgoing edges' tampers.
    pub attacks: InForce,
    /// The controller side.
    pub node: RobotNode,
    /// The outgoing edges.
    pub sender: Sender,
    ts_s: f64,
}

impl Robot {
    /// Robot `p.id` on `graph`, its samples tagged with `key` when `p.authenticate`.
    pub fn new(
        p: &RobotParams,
        plant: &PlantParams,
        graph: &Graph,
        key: &RunKey,
    ) -> Result<Self, MpcError> {
        let key = p.authenticate.then_some(key);
        Ok(Self {
            plant: PlantSide::new(plant),
            attacks: InForce::default(),
            node: RobotNode::new(p, graph)?.with_key(key),
            sender: Sender::new(graph, p.id, key),
            ts_s: plant.ts_s,
        })
    }

    /// This robot.
    pub fn id(&self) -> RobotId {
        self.node.id()
    }

    /// The first half of step `u`: the sensor measures `y_l(u)` (eq. 14, under the attacks in
    /// force; `None` when denied) and, if it did, the samples for every out-neighbour, each
    /// tampered as its edge's attack says. A denied measurement is neither used nor sent.
    pub fn sense(&mut self, u: Step) -> (Option<State>, Vec<(RobotId, NeighbourSample)>) {
        let measured = self.plant.measure(&self.attacks.plant());
        let attacks = &self.attacks;
        let samples = match measured {
            Some(state) => self.sender.samples(u, state, |to| attacks.tamper(to)),
            None => Vec::new(),
        };
        (measured, samples)
    }

    /// The second half of step `u`, once the neighbours' samples are offered: the controller
    /// computes `v_l(u)` from `measured` and the samples due, the plant advances one sample
    /// under it, and the step's trajectory row is returned.
    pub fn act(&mut self, u: Step, measured: Option<State>) -> StepRecord {
        let out = self.node.step(u, measured);
        let id = self.node.id();
        let effect = self.attacks.plant();
        self.plant.close_loop(u, id, self.ts_s, &out, &effect)
    }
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
    /// Screens the measurement.
    guard: Guard,
    params: GuardParams,
    /// W-MSR's `F` when the filter is on.
    trim: Option<usize>,
    /// First step of the consistency tests.
    armed_from: u64,
    /// The model's last one-step velocity error on a real measurement (added to its prediction).
    xi_last: f64,
    invariant_factor: f64,
    /// Samples offered, taken in at the next step.
    pending: Vec<NeighbourSample>,
    /// The step this robot runs next.
    next_step: u64,
    counters: NodeCounters,
}

impl RobotNode {
    /// The controller side `p` describes, hearing its in-neighbours on `graph`.
    pub fn new(p: &RobotParams, graph: &Graph) -> Result<Self, MpcError> {
        let l = p.id;
        let inboxes = graph
            .in_neighbours(l)
            .into_iter()
            .map(|from| Inbox {
                from,
                samples: VecDeque::new(),
                key: None,
                last_seq: 0,
                guard: Guard::new(State::zeros()),
            })
            .collect();
        Ok(Self {
            id: l,
            normaliser: p.robots,
            delay: p.delay,
            history_len: p.history_len,
            inboxes,
            d_history: VecDeque::with_capacity(p.history_len + 1),
            controller: Controller::new(p.controller.clone())?,
            guard: Guard::new(p.initial_state),
            params: p.guard,
            trim: p.trim,
            armed_from: p.armed_from,
            xi_last: 0.0,
            invariant_factor: p.invariant_factor,
            pending: Vec::new(),
            next_step: 0,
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

    /// Authenticates incoming samples with the run's key (`None`: samples are not tagged).
    pub fn with_key(mut self, key: Option<&RunKey>) -> Self {
        if let Some(key) = key {
            let to = self.id;
            for i in &mut self.inboxes {
                i.key = Some(key.edge_key(i.from, to));
            }
        }
        self
    }

    /// Counts a sample refused before it could be offered (e.g. misrouted on the wire).
    pub fn refuse(&mut self, r: Rejection) {
        self.counters.samples_rejected[r] += 1;
    }

    /// Offers a neighbour sample as it arrives: it is taken in (and accepted or refused) at the
    /// start of the first step after the one it claims.
    pub fn offer(&mut self, sample: NeighbourSample) {
        if sample.step.0 > self.next_step.saturating_add(MAX_AHEAD)
            || self.pending.len() >= MAX_OFFERED
        {
            self.counters.samples_early += 1;
            return;
        }
        self.pending.push(sample);
    }

    /// Takes in the offered samples of steps before `u`, in the fixed order. A non-finite
    /// sample is an alarm (always on: no NaN ever passes); returns the step's flags.
    fn take_in(&mut self, u: Step) -> u32 {
        let (mut due, later): (Vec<_>, Vec<_>) = self.pending.drain(..).partition(|x| x.step < u);
        self.pending = later;
        due.sort_by_key(NeighbourSample::order_key);
        let mut f = 0;
        for x in due {
            match self.receive(x) {
                Err(Rejection::NonFinite) => {
                    self.counters.sample_alarms.implausible += 1;
                    f |= flags::SAMPLE_IMPLAUSIBLE;
                }
                Err(Rejection::BadTag | Rejection::Replayed) => f |= flags::SAMPLE_FORGED,
                _ => {}
            }
        }
        f
    }

    /// Accepts or refuses a neighbour sample now.
    pub fn receive(&mut self, sample: NeighbourSample) -> Result<(), Rejection> {
        let result = self.accept(sample);
        match result {
            Ok(()) => {
                self.counters.samples_accepted += 1;
                match sample.origin {
                    Origin::Genuine => {}
                    Origin::Insider => self.counters.insider_accepted += 1,
                    Origin::Outsider => self.counters.outsider_accepted += 1,
                }
            }
            Err(r) => self.counters.samples_rejected[r] += 1,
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

    /// One step at `u` with the measured state (`None`: denied): the samples due and the
    /// measurement screened, `d_l(u)` (eq. 10), the controller's step.
    pub fn step(&mut self, u: Step, measured: Option<State>) -> NodeOutput {
        self.next_step = u.0 + 1;
        let mut flags = self.take_in(u);
        let mut p = self.params;
        p.consistency &= u.0 >= self.armed_from;
        let mut neighbours = self.due_neighbours(u, &p, &mut flags);
        flags |= self.count_measurement(measured);
        let v_hat = self.controller.predict_velocity().map(|v| v + self.xi_last);
        let (normaliser, factor) = (self.normaliser, self.invariant_factor);
        let (controller, d_history, history_len) =
            (&self.controller, &self.d_history, self.history_len);
        let invariant_broken = |y: &State| {
            let Feedback::Mpc(mpc) = controller.feedback() else {
                return false;
            };
            if factor <= 0.0 {
                return false;
            }
            let mut h = Vec::with_capacity(history_len + 1);
            h.push(consensus_error(y, &neighbours, normaliser));
            h.extend(d_history.iter().take(history_len).copied());
            mpc.certified_value(&h).is_some_and(|rho| rho > factor)
        };
        let sc = self.guard.screen(&p, measured, v_hat, invariant_broken);
        flags |= Self::count(&mut self.counters, &sc, true);
        let used = sc.state;
        if let Some(f) = self.trim {
            let trimmed = wmsr(&used, &mut neighbours, f);
            let n = trimmed.iter().filter(|t| **t).count() as u64;
            self.counters.samples_trimmed += n;
            if n > 0 {
                flags |= flags::SAMPLE_TRIMMED;
            }
        }
        let d = consensus_error(&used, &neighbours, self.normaliser);
        self.d_history.push_front(d);
        self.d_history.truncate(self.history_len + 1);
        // Before the start the error is held at its first value, as the plant's history is held
        // at the initial state: the first solve already sees `e + 1` entries, as `check-lmi` does.
        if let Some(&oldest) = self.d_history.back() {
            self.d_history.resize(self.history_len + 1, oldest);
        }
        let history = self.d_history.make_contiguous();
        // Learning goes on through a prediction: its velocity assumes the model's last error
        // persists (it is nearly constant from step to step: the learning lags the forcing by a
        // steady amount), so learning from it keeps the model tracking as it would. A held value
        // says nothing about now: no learning from it.
        let real = matches!(
            sc.source,
            Source::Accepted | Source::Resynced | Source::Reconstructed
        );
        let learn = real || sc.source == Source::Predicted;
        let control = self.controller.step_with(&used, history, learn);
        // The model's error is learned only from measurements with no alarm at all: an attacked
        // one would teach it the attack.
        let clean = sc.source == Source::Accepted && !sc.inconsistent && !sc.implausible;
        if clean && control.xi.is_finite() && control.xi.abs() <= p.velocity_tol {
            self.xi_last = control.xi;
        }
        flags |= control_flags(&control);
        NodeOutput {
            measured: used,
            d,
            control,
            flags,
        }
    }

    /// The neighbour terms `a_m(u - T)`: zero before the start, else each in-neighbour's due
    /// sample through its guard (missing ones counted and flagged in `flags`).
    fn due_neighbours(&mut self, u: Step, p: &GuardParams, flags: &mut u32) -> Vec<State> {
        let wanted = u.back(self.delay);
        let mut neighbours = Vec::with_capacity(self.inboxes.len());
        for inbox in &mut self.inboxes {
            let Some(wanted) = wanted else {
                neighbours.push(State::zeros());
                continue;
            };
            let due = inbox
                .samples
                .iter()
                .find(|(s, _)| *s == wanted)
                .map(|x| x.1);
            if due.is_none() {
                self.counters.samples_missing += 1;
                *flags |= flags::MISSING_SAMPLE;
            }
            let sc = inbox.guard.screen(p, due, None, |_| false);
            *flags |= Self::count(&mut self.counters, &sc, false);
            neighbours.push(sc.state);
        }
        neighbours
    }

    /// Counts a denied or non-finite measurement; returns its flags (the guard decides what
    /// replaces it).
    fn count_measurement(&mut self, measured: Option<State>) -> u32 {
        match measured {
            None => {
                self.counters.measurements_missing += 1;
                flags::MEASUREMENT_MISSING
            }
            Some(m) if !m.iter().all(|v| v.is_finite()) => {
                self.counters.measurements_rejected += 1;
                self.counters.measurement_alarms.implausible += 1;
                flags::MEASUREMENT_REJECTED | flags::MEASUREMENT_IMPLAUSIBLE
            }
            Some(_) => 0,
        }
    }

    /// Counts a guard's decision; returns its flags.
    fn count(c: &mut NodeCounters, sc: &Screened, own: bool) -> u32 {
        use crate::trace::flags::*;
        let (alarms, predicted, resyncs) = if own {
            (
                &mut c.measurement_alarms,
                &mut c.measurements_predicted,
                &mut c.measurement_resyncs,
            )
        } else {
            (
                &mut c.sample_alarms,
                &mut c.samples_predicted,
                &mut c.sample_resyncs,
            )
        };
        let [implausible, inconsistent, pred, resync] = if own {
            [
                MEASUREMENT_IMPLAUSIBLE,
                MEASUREMENT_INCONSISTENT,
                MEASUREMENT_PREDICTED,
                MEASUREMENT_RESYNCED,
            ]
        } else {
            [
                SAMPLE_IMPLAUSIBLE,
                SAMPLE_INCONSISTENT,
                SAMPLE_PREDICTED,
                SAMPLE_RESYNCED,
            ]
        };
        let mut f = 0;
        if sc.implausible {
            alarms.implausible += 1;
            f |= implausible;
        }
        if sc.inconsistent {
            alarms.inconsistent += 1;
            f |= inconsistent;
        }
        match sc.source {
            Source::Predicted => {
                *predicted += 1;
                f |= pred;
            }
            Source::Resynced => {
                *resyncs += 1;
                f |= resync;
            }
            Source::Reconstructed => {
                *predicted += 1;
                f |= pred;
            }
            Source::Accepted | Source::Held => {}
        }
        f
    }
}

/// The flags of what the controller did: saturated, fuzzy fallback, learning skipped.
fn control_flags(c: &Control) -> u32 {
    let mut f = 0;
    if c.saturated {
        f |= flags::SATURATED;
    }
    if c.fuzzy_fallback {
        f |= flags::FUZZY_FALLBACK;
    }
    if c.learning_skipped {
        f |= flags::LEARNING_SKIPPED;
    }
    f
}

/// Numbers and tags a robot's outgoing samples, one sequence per edge; a compromised sender
/// (an insider) tampers with them before tagging, with its real key.
#[derive(Debug, Clone)]
pub struct Sender {
    from: RobotId,
    edges: Vec<(RobotId, Option<EdgeKey>, u64)>,
    /// The robot's own recent measurements, for an insider's replay.
    history: VecDeque<(Step, State)>,
}

impl Sender {
    /// Robot `l`'s outgoing edges on `graph`; tagged with the run key if one is given.
    pub fn new(graph: &Graph, l: RobotId, key: Option<&RunKey>) -> Self {
        let edges = graph
            .out_neighbours(l)
            .into_iter()
            .map(|to| (to, key.map(|k| k.edge_key(l, to)), 0))
            .collect();
        Self {
            from: l,
            edges,
            history: VecDeque::with_capacity(MAX_LAG as usize + 1),
        }
    }

    /// The samples of `state` at `step`, one per out-neighbour, as `tamper` says for each edge
    /// (a jammed sample uses up its sequence number and is not returned).
    pub fn samples(
        &mut self,
        step: Step,
        state: State,
        tamper: impl Fn(RobotId) -> Tamper,
    ) -> Vec<(RobotId, NeighbourSample)> {
        let from = self.from;
        self.history.push_front((step, state));
        self.history.truncate(MAX_LAG as usize + 1);
        let history = &self.history;
        self.edges
            .iter_mut()
            .filter_map(|(to, key, seq)| {
                *seq += 1;
                let (sent, origin) = match tamper(*to) {
                    Tamper::Keep => (state, Origin::Genuine),
                    Tamper::Jam => return None,
                    Tamper::Add(x) => (state + x, Origin::Insider),
                    Tamper::Set(x) => (x, Origin::Insider),
                    Tamper::Replay(lag) => {
                        let old = history
                            .iter()
                            .find(|(s, _)| s.0 + lag as u64 <= step.0)
                            .or(history.back())
                            .map_or(state, |x| x.1);
                        (old, Origin::Insider)
                    }
                };
                let tag = key.as_ref().map_or([0; auth::TAG_LEN], |k| {
                    auth::tag(k, from, *to, *seq, step, &sent)
                });
                Some((
                    *to,
                    NeighbourSample {
                        from,
                        step,
                        state: sent,
                        seq: *seq,
                        tag,
                        origin,
                    },
                ))
            })
            .collect()
    }
}

/// The plant side of one robot: true dynamics, sensor and actuator, under the [`PlantEffect`]
/// in force (the attacker's, [`InForce::plant`]). The controller side never sees the effect,
/// only what it does to the measurement.
#[derive(Debug, Clone)]
pub struct PlantSide {
    plant: DuffingPlant,
    /// The sensor's own noise (`plant.sensor_noise`), with its generator.
    noise: Option<([f64; 2], Xoshiro256PlusPlus)>,
}

impl PlantSide {
    /// The plant `p` describes at its initial state, nothing injected.
    pub fn new(p: &PlantParams) -> Self {
        let plant = DuffingPlant::new(p.dynamics, p.ts_s, p.delay_samples, p.initial_state);
        let std = p.dynamics.sensor_noise;
        let noise =
            (std != [0.0, 0.0]).then(|| (std, Xoshiro256PlusPlus::seed_from_u64(p.noise_seed)));
        Self { plant, noise }
    }

    /// The true state.
    pub fn true_state(&self) -> State {
        self.plant.state()
    }

    /// What the sensor reports this step under `effect` (eq. 14); `None` if it is denied.
    pub fn measure(&mut self, effect: &PlantEffect) -> Option<State> {
        let mut y = self.plant.state();
        if let Some((std, rng)) = &mut self.noise {
            y += State::new(std[0] * gaussian(rng), std[1] * gaussian(rng));
        }
        effect.sensor(y)
    }

    /// Applies the command through the actuator under `effect` for one sample (eq. 15).
    pub fn actuate(&mut self, v: f64, effect: &PlantEffect) -> State {
        self.plant.advance(effect.actuator(v))
    }

    /// The true discrete input gain at this step, `d a2(u+1) / d v` at the command `v`
    /// (central difference through the actuator and the plant; 0 where the actuator
    /// saturates). Ground truth for the certificate's coverage, never seen by the controller.
    pub fn input_gain(&self, v: f64, effect: &PlantEffect) -> f64 {
        let h = 1e-4 * (1.0 + v.abs());
        let next = |w: f64| self.plant.clone().advance(effect.actuator(w))[1];
        (next(v + h) - next(v - h)) / (2.0 * h)
    }

    /// Closes the loop for one step under `effect`: records it (with the true state and input
    /// gain before the command acts) and applies the command.
    pub fn close_loop(
        &mut self,
        u: Step,
        l: RobotId,
        ts_s: f64,
        out: &NodeOutput,
        effect: &PlantEffect,
    ) -> StepRecord {
        let record = out.record(
            u,
            l,
            ts_s,
            self.true_state(),
            self.input_gain(out.control.v, effect),
        );
        self.actuate(out.control.v, effect);
        record
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::scenario::Scenario;
    use crate::security::attack::{Forgery, Injected, Outsider, StepAttacks};
    use crate::security::sample::RejectionCounts;

    /// Robot 3 with the delay rules alone (no screening of values).
    fn node(delay: usize) -> RobotNode {
        let mut s = Scenario::paper();
        s.delay.samples = delay;
        s.security.plausibility = false;
        s.security.consistency = false;
        s.security.predict_max = 0;
        RobotNode::new(&s.robot_params(RobotId(2)), &s.graph().unwrap()).unwrap()
        // robot 3 hears robot 4 only
    }

    /// An untagged sample (these nodes do not authenticate).
    fn sample(from: u16, step: u64, x: f64) -> NeighbourSample {
        NeighbourSample {
            from: RobotId(from),
            step: Step(step),
            state: State::new(x, 0.0),
            seq: step + 1,
            tag: [0; 32],
            origin: Origin::Genuine,
        }
    }

    #[test]
    fn authenticated_samples_refuse_forgeries_and_replays() {
        let s = Scenario::paper();
        let g = s.graph().unwrap();
        let key = RunKey::from_seed(42);
        let mut n = RobotNode::new(&s.robot_params(RobotId(2)), &g)
            .unwrap()
            .with_key(s.security.authenticate.then_some(&key));
        let mut sender = Sender::new(&g, RobotId(3), s.security.authenticate.then_some(&key)); // robot 4 sends to 1, 2, 3
        let to_3 = |v: Vec<(RobotId, NeighbourSample)>| {
            v.into_iter().find(|(to, _)| *to == RobotId(2)).unwrap().1
        };
        let genuine = to_3(sender.samples(Step(0), State::new(0.4, 0.0), |_| Tamper::Keep));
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
        let mut altered = to_3(sender.samples(Step(1), State::new(0.5, 0.0), |_| Tamper::Keep));
        altered.state[0] = 9.0;
        assert_eq!(n.receive(altered), Err(Rejection::BadTag));
        // A replay of a genuine sample.
        assert_eq!(n.receive(genuine), Err(Rejection::Replayed));
        let next = to_3(sender.samples(Step(2), State::new(0.6, 0.0), |_| Tamper::Keep));
        assert_eq!(n.receive(next), Ok(()));
        let c = n.counters();
        assert_eq!(
            (
                c.samples_accepted,
                c.samples_rejected[Rejection::BadTag],
                c.samples_rejected[Rejection::Replayed]
            ),
            (2, 2, 1)
        );
        // A sample tagged for another edge (robot 4 -> robot 1) does not verify on 4 -> 3.
        let other = sender
            .samples(Step(3), State::new(0.7, 0.0), |_| Tamper::Keep)
            .into_iter()
            .find(|(to, _)| *to == RobotId(0))
            .unwrap()
            .1;
        assert_eq!(n.receive(other), Err(Rejection::BadTag));
    }

    #[test]
    fn a_compromised_sender_tampers_before_tagging() {
        let s = Scenario::paper();
        let g = s.graph().unwrap();
        let key = RunKey::from_seed(1);
        let mut sender = Sender::new(&g, RobotId(3), s.security.authenticate.then_some(&key));
        let tamper = |to: RobotId| match to.0 {
            0 => Tamper::Jam,
            1 => Tamper::Add(State::new(1.0, 0.0)),
            _ => Tamper::Replay(2),
        };
        for k in 0..2 {
            sender.samples(Step(k), State::new(k as f64, 0.0), |_| Tamper::Keep);
        }
        let out = sender.samples(Step(2), State::new(2.0, 0.0), tamper);
        // The jammed edge sends nothing (its sequence number is used up all the same).
        assert_eq!(out.iter().map(|x| x.0 .0).collect::<Vec<_>>(), [1, 2]);
        let (to2, to3) = (&out[0].1, &out[1].1);
        assert_eq!(
            (to2.state, to2.origin, to2.seq),
            (State::new(3.0, 0.0), Origin::Insider, 3)
        );
        // Replay 2 steps back: the state of step 0, claimed for step 2.
        assert_eq!((to3.state, to3.step), (State::new(0.0, 0.0), Step(2)));
        // Correctly tagged: an insider has the key, authentication cannot tell.
        let mut n = RobotNode::new(&s.robot_params(RobotId(2)), &g)
            .unwrap()
            .with_key(s.security.authenticate.then_some(&key));
        assert_eq!(n.receive(*to3), Ok(()));
        assert_eq!(n.counters().insider_accepted, 1);
        let next = sender.samples(Step(3), State::new(3.0, 0.0), |_| Tamper::Keep);
        assert_eq!(next[0].1.seq, 4, "sequence numbers continue past the jam");
    }

    #[test]
    fn forgeries_are_taken_in_by_content_order_and_refused_with_a_key() {
        let g = Scenario::paper().graph().unwrap();
        let key = RunKey::from_seed(2);
        for authenticate in [false, true] {
            let mut s = Scenario::paper();
            s.security.authenticate = authenticate;
            let mut n = RobotNode::new(&s.robot_params(RobotId(2)), &g)
                .unwrap()
                .with_key(s.security.authenticate.then_some(&key));
            let mut sender = Sender::new(&g, RobotId(3), s.security.authenticate.then_some(&key));
            let mut outsider = Outsider::default();
            let to_3 = |v: Vec<(RobotId, NeighbourSample)>| {
                v.into_iter().find(|(to, _)| *to == RobotId(2)).unwrap().1
            };
            for k in 0..3u64 {
                let x = to_3(
                    sender.samples(Step(k), State::new(0.1 * k as f64, 0.0), |_| Tamper::Keep),
                );
                outsider.overhear(RobotId(2), x);
                n.offer(x);
            }
            // At step 2 the outsider forges a sample claiming step 3, offered before the genuine one.
            let spoof = outsider
                .forge(
                    RobotId(3),
                    RobotId(2),
                    Step(2),
                    Forgery::Spoof(State::new(5.0, 0.0)),
                )
                .unwrap();
            assert_eq!(
                (spoof.step, spoof.seq, spoof.origin),
                (Step(3), 0, Origin::Outsider)
            );
            let replay = outsider
                .forge(RobotId(3), RobotId(2), Step(2), Forgery::Replay(2))
                .unwrap();
            assert_eq!((replay.step, replay.state), (Step(3), State::new(0.1, 0.0)));
            n.offer(spoof);
            let genuine = to_3(sender.samples(Step(3), State::new(0.3, 0.0), |_| Tamper::Keep));
            n.offer(genuine);
            for u in 0..5 {
                n.step(Step(u), Some(State::new(0.0, 0.0)));
            }
            let c = n.counters();
            if authenticate {
                // Refused (bad tag); the genuine sample is used.
                assert_eq!(
                    (c.samples_rejected[Rejection::BadTag], c.outsider_accepted),
                    (1, 0)
                );
            } else {
                // Sequence 0 sorts first: the forgery wins, the genuine one is a duplicate.
                assert_eq!(
                    (
                        c.samples_rejected[Rejection::Duplicate],
                        c.outsider_accepted
                    ),
                    (1, 1)
                );
            }
        }
    }

    #[test]
    fn the_first_solve_sees_the_history_check_lmi_assumes() {
        // Before the start the error is held at d(0), so the first step's solve is check-lmi's
        // (a constant history of e + 1 entries): robot 4 is infeasible at e = 1 in both.
        use crate::math::control::Feedback;
        use crate::math::mpc::MpcStatus;
        use crate::math::theorem::check_feasibility;
        for e in [1, 5] {
            let mut s = Scenario::paper();
            s.delay.samples = e;
            let g = s.graph().unwrap();
            for l in (0..4).map(RobotId::from_index) {
                let mut n = RobotNode::new(&s.robot_params(l), &g).unwrap();
                let out = n.step(Step(0), Some(s.initial_state(l)));
                let f = check_feasibility(
                    &s.vertices(l),
                    &s.theorem_params(),
                    s.initial_state(l),
                    e,
                    e,
                )
                .unwrap();
                let solved = out.control.mpc == MpcStatus::Solved;
                assert_eq!(solved, f.feasible, "robot {} at e = {e}", l.number());
                assert!(solved || out.control.mpc == MpcStatus::Fallback);
                if let Feedback::Mpc(m) = n.controller().feedback() {
                    if let (Some(sol), Some(gain)) = (m.solution(), f.gain) {
                        assert!((sol.gain[0] - gain[0]).abs() < 1e-9 * gain[0].abs());
                    }
                }
            }
        }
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
        n.step(Step(0), Some(State::new(1.0, 0.0)));
        n.step(Step(1), Some(State::new(1.0, 0.0)));
        // At u = 2 the sample of step 1 is due but never came: hold step 0's.
        let out = n.step(Step(2), Some(State::new(1.0, 0.0)));
        assert!((out.d[0] - 0.5).abs() < 1e-12);
        assert_ne!(out.flags & flags::MISSING_SAMPLE, 0);
        assert_eq!(n.counters().samples_missing, 1);
    }

    #[test]
    fn rejection_reasons_index_the_counters() {
        for (i, r) in Rejection::ALL.iter().enumerate() {
            assert_eq!(*r as usize, i, "{}", r.name());
        }
        let names: std::collections::BTreeSet<_> =
            Rejection::ALL.iter().map(|r| r.name()).collect();
        assert_eq!(names.len(), Rejection::ALL.len());
    }

    #[test]
    fn bad_samples_are_rejected_and_counted() {
        let mut n = node(1);
        assert_eq!(n.receive(sample(0, 0, 1.0)), Err(Rejection::NotANeighbour));
        assert_eq!(n.receive(sample(3, 0, f64::NAN)), Err(Rejection::NonFinite));
        n.receive(sample(3, 5, 1.0)).unwrap();
        assert_eq!(n.receive(sample(3, 5, 1.0)), Err(Rejection::Duplicate));
        assert_eq!(n.receive(sample(3, 1, 1.0)), Err(Rejection::Stale));
        assert_eq!(
            n.counters().samples_rejected,
            RejectionCounts::from([1, 1, 1, 1, 0, 0, 0])
        );
        n.refuse(Rejection::Misrouted);
        assert_eq!(n.counters().samples_rejected[Rejection::Misrouted], 1);
    }

    #[test]
    fn an_attack_in_force_corrupts_sensor_and_actuator_only() {
        let s = Scenario::paper();
        let mut a = PlantSide::new(&s.plant_params(RobotId(0)));
        let mut b = a.clone();
        let clean = PlantEffect::default();
        let bias = PlantEffect {
            sensor_bias: State::new(2.0, 0.0),
            ..PlantEffect::default()
        };
        // Sensor false data: the report moves by the bias, the truth does not.
        assert_eq!(
            a.measure(&bias).unwrap(),
            b.measure(&clean).unwrap() + State::new(2.0, 0.0)
        );
        assert_eq!(a.true_state(), b.true_state());
        // Actuator perturbation: applying v with bias 5 is applying v + 5.
        let push = PlantEffect {
            actuator_bias: 5.0,
            ..PlantEffect::default()
        };
        assert_eq!(a.actuate(1.0, &push), b.actuate(6.0, &clean));
    }

    #[test]
    fn what_is_in_force_changes_only_through_accepted_changes() {
        let s = Scenario::paper();
        let graph = s.graph().unwrap();
        let me = RobotId(2); // robot 3 sends to robots 1 and 2, not to 4
        let mut f = InForce::default();
        let push = PlantEffect {
            actuator_bias: 5.0,
            ..PlantEffect::default()
        };
        assert!(f.apply(me, &graph, Injected::Plant(push)));
        let nan = PlantEffect {
            actuator_bias: f64::NAN,
            ..PlantEffect::default()
        };
        assert!(!f.apply(me, &graph, Injected::Plant(nan)));
        assert_eq!(f.plant(), push);
        assert!(f.apply(me, &graph, Injected::Edge(RobotId(0), Tamper::Jam)));
        assert!(!f.apply(me, &graph, Injected::Edge(RobotId(3), Tamper::Jam)));
        assert_eq!(
            (f.tamper(RobotId(0)), f.tamper(RobotId(3))),
            (Tamper::Jam, Tamper::Keep)
        );
        // A step that asks for nothing undoes both, in two changes.
        let none = StepAttacks {
            plant: vec![PlantEffect::default(); 4],
            ..StepAttacks::default()
        };
        let changes = f.changes_to(me, &none);
        assert_eq!(
            changes,
            [
                Injected::Plant(PlantEffect::default()),
                Injected::Edge(RobotId(0), Tamper::Keep)
            ]
        );
        for c in changes {
            assert!(f.apply(me, &graph, c));
        }
        assert_eq!(f, InForce::default());
        assert!(f.changes_to(me, &none).is_empty());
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
