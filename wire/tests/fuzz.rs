//! Every message type of the wire, fed random and mutated payloads: no panic, nothing forged
//! verifies, every decoder refuses what is out of range. At least 1e6 payloads per type (half
//! random, half mutations of a valid, signed message); the handlers on the controller side
//! (a robot's intake of neighbour samples) get 1e6 random samples.

use common::io::scenario::Scenario;
use common::security::auth::{RunKey, Signer, TAG_LEN};
use common::sim::robot::RobotNode;
use common::{RobotId, Step};
use wire::{
    open_report, AttackCommand, Header, Hello, Injected, Signed, Telemetry, Tick, WireSample,
};

/// Payloads per message type.
const N: u64 = 1_000_000;

/// splitmix64: a fixed, dependency-free stream.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Any f64 bit pattern half the time (NaN, infinities, subnormals), else a modest value.
    fn f64(&mut self) -> f64 {
        if self.next() & 1 == 0 {
            f64::from_bits(self.next())
        } else {
            (self.next() as i64 as f64) / 1e18
        }
    }
    fn pair(&mut self) -> [f64; 2] {
        [self.f64(), self.f64()]
    }
    fn small(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn tag(&mut self) -> [u8; TAG_LEN] {
        let mut t = [0u8; TAG_LEN];
        for c in t.chunks_mut(8) {
            c.copy_from_slice(&self.next().to_le_bytes());
        }
        t
    }
}

/// Half random, half a valid message with one random field changed; none may verify unless the
/// mutation changed nothing.
fn fuzz<T: Signed + PartialEq + std::fmt::Debug>(
    rng: &mut Rng,
    key: &common::security::auth::ControlKey,
    random: impl Fn(&mut Rng) -> T,
    mutate: impl Fn(&mut Rng, &mut T),
    mut check: impl FnMut(&T),
) {
    let mut verified = 0u64;
    for k in 0..N {
        let m = if k % 2 == 0 {
            random(rng)
        } else {
            let good = wire::sign(random(rng), key);
            assert!(wire::verify(&good, key));
            let mut m = good;
            mutate(rng, &mut m);
            if m == good {
                continue;
            }
            m
        };
        verified += wire::verify(&m, key) as u64;
        check(&m);
    }
    assert_eq!(verified, 0, "forged messages verified");
}

#[test]
fn control_messages_refuse_every_forgery_and_decode_without_panic() {
    let run = RunKey::from_seed(3);
    let coordinator = run.control_key(Signer::Coordinator);
    let attacker = run.control_key(Signer::Attacker);
    let robot = run.control_key(Signer::Robot(RobotId(1)));
    let mut rng = Rng(1);

    fuzz(
        &mut rng,
        &coordinator,
        |r| Header {
            protocol: r.next() as u32,
            robots: r.next() as u32,
            steps: r.next(),
            scenario_hash: r.next(),
            realtime: r.next() as u8,
            pid: r.next() as u32,
            tag: r.tag(),
        },
        |r, m| match r.small(6) {
            0 => m.steps ^= 1 << r.small(64),
            1 => m.robots ^= 1 << r.small(32),
            2 => m.scenario_hash ^= 1 << r.small(64),
            3 => m.realtime ^= 1 << r.small(8),
            4 => m.pid ^= 1 << r.small(32),
            _ => m.tag[r.small(32) as usize] ^= 1 << r.small(8),
        },
        |_| {},
    );
    fuzz(
        &mut rng,
        &coordinator,
        |r| Tick {
            step: r.next(),
            command: r.next() as u8,
            tag: r.tag(),
        },
        |r, m| match r.small(3) {
            0 => m.step ^= 1 << r.small(64),
            1 => m.command ^= 1 << r.small(8),
            _ => m.tag[r.small(32) as usize] ^= 1 << r.small(8),
        },
        |_| {},
    );
    fuzz(
        &mut rng,
        &robot,
        |r| Hello {
            protocol: r.next() as u32,
            role: r.next() as u8,
            robot: r.next() as u16,
            scenario_hash: r.next(),
            pid: r.next() as u32,
            tag: r.tag(),
        },
        |r, m| match r.small(3) {
            0 => m.robot ^= 1 << r.small(16),
            1 => m.role ^= 1 << r.small(8),
            _ => m.pid ^= 1 << r.small(32),
        },
        |_| {},
    );
    let mut rows = 0u64;
    fuzz(
        &mut rng,
        &robot,
        |r| {
            let mut t = Telemetry::ack(r.next(), RobotId(r.next() as u16));
            t.mpc = r.next() as u8;
            t.solve_attempted = r.next() as u8;
            t.flags = r.next() as u32;
            t.state = r.pair();
            t.measured = r.pair();
            t.input = [r.f64(), r.f64(), r.f64()];
            t.d = r.pair();
            t.model = [r.f64(), r.f64(), r.f64(), r.f64()];
            t.tag = r.tag();
            t
        },
        |r, m| match r.small(4) {
            0 => m.step ^= 1 << r.small(64),
            1 => m.state[r.small(2) as usize] = r.f64(),
            2 => m.robot ^= 1 << r.small(16),
            _ => m.model[r.small(4) as usize] = r.f64(),
        },
        |t| {
            // The record a coordinator would keep; every u8 field maps to something.
            let rec = t.to_record(0.05);
            rows += (rec.step == t.step) as u64;
        },
    );
    assert!(rows > 0);
    let (mut plant, mut edge, mut refused) = (0u64, 0u64, 0u64);
    fuzz(
        &mut rng,
        &attacker,
        |r| {
            let mut c =
                AttackCommand::plant(RobotId(r.next() as u16), r.next(), &Default::default());
            c.receiver = r.next() as u16;
            c.target = r.small(4) as u8;
            c.mode = r.small(8) as u8;
            c.lag = r.next() as u32 % 300;
            c.value = r.pair();
            c.sensor_scale = r.f64();
            c.actuator_bias = r.f64();
            c.seq = r.next();
            c.tag = r.tag();
            c
        },
        |r, m| match r.small(4) {
            0 => m.seq ^= 1 << r.small(64),
            1 => m.value[r.small(2) as usize] = r.f64(),
            2 => m.receiver ^= 1 << r.small(16),
            _ => m.target ^= 1 << r.small(8),
        },
        |c| match c.decode() {
            Some(Injected::Plant(e)) => {
                assert!(e.is_finite(), "{c:?}");
                plant += 1;
            }
            Some(Injected::Edge(..)) => edge += 1,
            None => refused += 1,
        },
    );
    // Each outcome happened: the decoder was exercised on every branch.
    assert!(
        plant > 0 && edge > 0 && refused > 0,
        "{plant} {edge} {refused}"
    );
}

#[test]
fn reports_refuse_random_and_altered_bytes() {
    let run = RunKey::from_seed(4);
    let key = run.control_key(Signer::Robot(RobotId(2)));
    let report = common::trace::AgentReport {
        robot: 2,
        counters: Default::default(),
        failed_by_status: vec![],
        dense_fallbacks: 0,
        injections: common::trace::Injections {
            applied: 3,
            refused: 1,
        },
        injection_steps: Some(common::trace::StepSpan {
            first: 10,
            last: 40,
        }),
        control: Default::default(),
    };
    let mut good = wire::encode_report(&report);
    good.extend_from_slice(&key.tag(b"report", &wire::encode_report(&report)));
    assert_eq!(open_report(&good, &run, 4), Ok(report));
    let mut rng = Rng(2);
    let mut accepted = 0;
    for k in 0..N {
        let bytes: Vec<u8> = if k % 2 == 0 {
            let len = rng.small(4200) as usize;
            (0..len).map(|_| rng.next() as u8).collect()
        } else {
            let mut b = good.clone();
            match rng.small(3) {
                0 => {
                    let i = rng.small(b.len() as u64) as usize;
                    b[i] ^= 1 << rng.small(8);
                }
                1 => b.truncate(rng.small(b.len() as u64) as usize),
                _ => b.insert(rng.small(b.len() as u64) as usize, rng.next() as u8),
            }
            b
        };
        accepted += open_report(&bytes, &run, 4).is_ok() as u64;
    }
    assert_eq!(accepted, 0);
}

#[test]
fn a_robot_takes_in_random_samples_without_panic_and_accepts_no_forgery() {
    // The paper scenario authenticates samples: no random sample carries a valid tag.
    let s = Scenario::paper();
    let graph = s.graph().unwrap();
    let me = RobotId(0);
    let mut node = RobotNode::new(&s.robot_params(me), &graph)
        .unwrap()
        .with_key(s.security.authenticate.then_some(&RunKey::from_seed(5)));
    let mut rng = Rng(3);
    let mut step = 0u64;
    for k in 0..N {
        let w = WireSample {
            from: rng.small(6) as u16,
            to: 0,
            seq: rng.next(),
            // Mostly near the robot's step, sometimes anywhere.
            step: if k % 4 == 0 {
                rng.next()
            } else {
                step + rng.small(4)
            },
            state: rng.pair(),
            tag: rng.tag(),
            origin: rng.next() as u8,
        };
        node.offer(w.to_sample());
        if k % 20_000 == 0 {
            let out = node.step(Step(step), Some(common::State::new(0.1, 0.0)));
            assert!(out.control.v.is_finite() && out.d.iter().all(|x| x.is_finite()));
            step += 1;
        }
    }
    let c = node.counters();
    assert_eq!(c.samples_accepted, 0, "{c:?}");
    assert!(
        c.samples_early > 0 && c.samples_rejected.total() > 0,
        "{c:?}"
    );
}
