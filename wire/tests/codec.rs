//! Round trips of the wire codec, as properties: whatever a process puts on the wire, the
//! receiver decodes to the same value, bit for bit (NaN payloads and signed zeros included),
//! and a signature verifies under its own key only.

use common::math::lmi::LmiStatus;
use common::math::mpc::{MpcStatus, SolveRecord};
use common::security::attack::{PlantEffect, Tamper, MAX_LAG};
use common::security::auth::{ControlRefusals, Refusals, RunKey, Signer, TAG_LEN};
use common::security::sample::{NeighbourSample, Origin};
use common::trace::{AgentReport, Injections, NodeCounters, StepRecord, StepSpan};
use common::{RobotId, State, Step};
use proptest::prelude::*;
use wire::{
    open_report, AttackCommand, Injected, Refused, Telemetry, Tick, TickCommand, WireSample,
};

/// Any f64 bit pattern: NaNs with payloads, infinities, subnormals, signed zeros.
fn any_bits() -> impl Strategy<Value = f64> {
    any::<u64>().prop_map(f64::from_bits)
}

fn any_state() -> impl Strategy<Value = State> {
    (any_bits(), any_bits()).prop_map(|(a, b)| State::new(a, b))
}

fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

fn any_origin() -> impl Strategy<Value = Origin> {
    prop_oneof![
        Just(Origin::Genuine),
        Just(Origin::Insider),
        Just(Origin::Outsider)
    ]
}

fn any_status() -> impl Strategy<Value = MpcStatus> {
    prop_oneof![
        Just(MpcStatus::Solved),
        Just(MpcStatus::Reused),
        Just(MpcStatus::KeptLast),
        Just(MpcStatus::Fallback),
        Just(MpcStatus::Idle),
        Just(MpcStatus::NotMpc),
        Just(MpcStatus::Offline),
    ]
}

fn any_tamper() -> impl Strategy<Value = Tamper> {
    prop_oneof![
        Just(Tamper::Keep),
        Just(Tamper::Jam),
        any_state().prop_map(Tamper::Add),
        any_state().prop_map(Tamper::Set),
        (0..=MAX_LAG).prop_map(Tamper::Replay),
    ]
}

fn any_record() -> impl Strategy<Value = StepRecord> {
    let floats = proptest::collection::vec(any_bits(), 14);
    let solve = proptest::option::of((any::<bool>(), any::<u32>(), any::<u32>()));
    (
        0..1_000_000u64,
        any::<u16>(),
        floats,
        any_status(),
        any::<u32>(),
        solve,
    )
        .prop_map(|(step, robot, f, mpc, flags, solve)| StepRecord {
            step,
            robot: RobotId(robot),
            t_s: step as f64 * 0.05,
            state: [f[0], f[1]],
            measured: [f[2], f[3]],
            v1: f[4],
            v2: f[5],
            v: f[6],
            d: [f[7], f[8]],
            h_hat: f[9],
            k_hat: f[10],
            xi: f[11],
            gain_ratio: f[12],
            mpc,
            flags,
            solve: solve.map(|(ok, us, iterations)| SolveRecord { ok, us, iterations }),
        })
}

fn record_bits(r: &StepRecord) -> Vec<u64> {
    let mut f = vec![r.t_s, r.state[0], r.state[1], r.measured[0], r.measured[1]];
    f.extend([
        r.v1,
        r.v2,
        r.v,
        r.d[0],
        r.d[1],
        r.h_hat,
        r.k_hat,
        r.xi,
        r.gain_ratio,
    ]);
    bits(&f)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// A neighbour sample survives the edge unchanged.
    #[test]
    fn samples_round_trip(
        from in any::<u16>(), to in any::<u16>(), step in any::<u64>(), seq in any::<u64>(),
        state in any_state(), tag in any::<[u8; TAG_LEN]>(), origin in any_origin(),
    ) {
        let x = NeighbourSample { from: RobotId(from), step: Step(step), state, seq, tag, origin };
        let w = WireSample::from_sample(RobotId(to), &x);
        prop_assert_eq!((w.from, w.to), (from, to));
        let y = w.to_sample();
        prop_assert_eq!((y.from, y.step, y.seq, y.tag, y.origin), (x.from, x.step, x.seq, x.tag, x.origin));
        prop_assert_eq!(bits(y.state.as_slice()), bits(x.state.as_slice()));
    }

    /// A finite plant effect decodes to itself; one with a non-finite field is refused.
    #[test]
    fn plant_commands_round_trip(
        robot in any::<u16>(), step in any::<u64>(), scale in any_bits(),
        bias in any_state(), denied in any::<bool>(), actuator in any_bits(),
    ) {
        let e = PlantEffect { sensor_scale: scale, sensor_bias: bias, sensor_denied: denied, actuator_bias: actuator };
        let c = AttackCommand::plant(RobotId(robot), step, &e);
        prop_assert_eq!((c.robot, c.step), (robot, step));
        match c.decode() {
            Some(Injected::Plant(d)) => {
                prop_assert!(e.is_finite());
                prop_assert_eq!(d, e);
            }
            None => prop_assert!(!e.is_finite()),
            other => prop_assert!(false, "{:?}", other),
        }
    }

    /// Every edge tamper decodes to itself, NaN and infinite values included (what an insider
    /// sends is the attack).
    #[test]
    fn edge_commands_round_trip(from in any::<u16>(), to in any::<u16>(), step in any::<u64>(), t in any_tamper()) {
        let c = AttackCommand::edge(RobotId(from), RobotId(to), step, t);
        let Some(Injected::Edge(r, d)) = c.decode() else {
            return Err(TestCaseError::fail(format!("{t:?} did not decode")));
        };
        prop_assert_eq!(r, RobotId(to));
        match (t, d) {
            (Tamper::Add(a), Tamper::Add(b)) | (Tamper::Set(a), Tamper::Set(b)) => {
                prop_assert_eq!(bits(a.as_slice()), bits(b.as_slice()));
            }
            _ => prop_assert_eq!(t, d),
        }
    }

    /// A step's record reaches the coordinator unchanged.
    #[test]
    fn telemetry_round_trips(r in any_record()) {
        let back = Telemetry::from_record(&r).to_record(0.05);
        prop_assert_eq!(record_bits(&back), record_bits(&r));
        prop_assert_eq!((back.step, back.robot, back.mpc, back.flags, back.solve), (r.step, r.robot, r.mpc, r.flags, r.solve));
    }

    /// A signed tick verifies under its signer's key, and under no other.
    #[test]
    fn signatures_verify_under_their_own_key_only(step in any::<u64>(), seed in any::<u64>(), other in any::<u64>()) {
        prop_assume!(seed != other);
        let key = RunKey::from_seed(seed).control_key(Signer::Coordinator);
        let t = wire::sign(Tick::new(step, TickCommand::Step), &key);
        prop_assert!(wire::verify(&t, &key));
        prop_assert!(!wire::verify(&t, &RunKey::from_seed(other).control_key(Signer::Coordinator)));
        prop_assert!(!wire::verify(&t, &RunKey::from_seed(seed).control_key(Signer::Attacker)));
    }

    /// A report opens to itself; cut anywhere, it is refused, never misread.
    #[test]
    fn reports_round_trip(
        robot in 0u16..4, counts in any::<[u64; 4]>(), failed in proptest::collection::vec(any::<u64>(), 0..4),
        injections in any::<[u64; 2]>(), steps in proptest::option::of(any::<[u64; 2]>()), cut in any::<usize>(),
    ) {
        let statuses = [LmiStatus::Infeasible, LmiStatus::MaxIterations, LmiStatus::NumericalError, LmiStatus::InsufficientProgress];
        let report = AgentReport {
            robot,
            counters: NodeCounters { samples_accepted: counts[0], samples_missing: counts[1], ..Default::default() },
            failed_by_status: failed.iter().zip(statuses).map(|(&n, s)| (s, n)).collect(),
            dense_fallbacks: counts[1] / 2,
            injections: Injections { applied: injections[0], refused: injections[1] },
            injection_steps: steps.map(|[first, last]| StepSpan { first, last }),
            control: ControlRefusals {
                tick: Refusals { forged: counts[2], ..Default::default() },
                attack: Refusals { forged: counts[3], replayed: counts[2], malformed: counts[1] },
                ..Default::default()
            },
        };
        let run = RunKey::from_seed(7);
        let key = run.control_key(Signer::Robot(RobotId(robot)));
        let mut bytes = wire::encode_report(&report);
        let tag = key.tag(b"report", &bytes);
        bytes.extend_from_slice(&tag);
        prop_assert_eq!(open_report(&bytes, &run, 4), Ok(report));
        let cut = cut % bytes.len();
        prop_assert!(matches!(open_report(&bytes[..cut], &run, 4), Err(Refused::Malformed | Refused::Forged)));
    }
}
