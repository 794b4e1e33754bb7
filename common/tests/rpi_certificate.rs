//! The bounded-disturbance certificate on the paper scenario's own loops (`math::rpi`,
//! `eval::certificate`): every robot has an invariant ellipsoid for its reference gain and the
//! default box; along runs of the certified loop with the gain scale and `w` drawn anew at
//! every step inside the polytope and the box, `d` never leaves the ellipsoid it starts on,
//! and the premise holds at every step; a `w` outside the box is caught on its step.

use common::eval::certificate::{coverage, Polytope, RpiPremise};
use common::io::scenario::Scenario;
use common::math::mpc::MpcStatus;
use common::math::rpi::RpiCertificate;
use common::trace::StepRecord;
use common::{RobotId, State};
use nalgebra::Vector2;
use proptest::prelude::*;

/// One row of a robot's records: what the certificate reads.
fn row(step: u64, d: State, v2: f64, g: f64) -> StepRecord {
    StepRecord {
        step,
        robot: RobotId(0),
        t_s: step as f64 * 0.05,
        state: [0.0; 2],
        measured: [0.0; 2],
        v1: 0.0,
        v2,
        v: 0.0,
        d: [d[0], d[1]],
        h_hat: 0.0,
        k_hat: 0.05,
        gain_ratio: g,
        xi: 0.0,
        mpc: MpcStatus::Solved,
        flags: 0,
        solve: None,
    }
}

/// Robot `l`'s polytope with its premise and certificate (computed once per test binary).
fn certified(l: usize) -> (Polytope, RpiPremise, RpiCertificate) {
    static ALL: std::sync::OnceLock<Vec<Polytope>> = std::sync::OnceLock::new();
    let all = ALL.get_or_init(|| {
        let s = Scenario::paper();
        (0..4)
            .map(|l| s.polytope(RobotId::from_index(l)).expect("an MPC robot"))
            .collect()
    });
    let p = all[l];
    let premise = p.rpi.expect("the offline design has an innermost set");
    let cert = premise
        .certificate
        .unwrap_or_else(|| panic!("robot {}: no invariant ellipsoid", l + 1));
    (p, premise, cert)
}

/// A point on the boundary of the ellipsoid minimising `Q11`, at angle `theta`.
fn on_boundary(cert: &RpiCertificate, theta: f64) -> State {
    let e = cert.pos.q.symmetric_eigen();
    let root = e.eigenvectors
        * nalgebra::Matrix2::from_diagonal(&e.eigenvalues.map(f64::sqrt))
        * e.eigenvectors.transpose();
    // Inside the intersection too: scaled back if the other ellipsoid cuts it.
    let z = root * Vector2::new(theta.cos(), theta.sin());
    let p = cert.vel.q.try_inverse().unwrap();
    let v = (z.transpose() * p * z)[0];
    if v > 1.0 {
        z / v.sqrt()
    } else {
        z
    }
}

#[test]
fn every_paper_robot_has_a_certificate_with_its_bound_inside_the_box_reach() {
    for l in 0..4 {
        let (_, premise, cert) = certified(l);
        let b = cert.bound();
        println!(
            "robot {}: F* = {:?}, box {:?}, bound |d1| <= {:.4}, |d2| <= {:.4}, lambda {:.3}/{:.3}",
            l + 1,
            premise.gain,
            premise.disturbance,
            b[0],
            b[1],
            cert.pos.lambda,
            cert.vel.lambda
        );
        // The ellipsoid must hold the box: one step from the origin reaches any w.
        assert!(b[0] >= premise.disturbance.pos * (1.0 - 1e-6));
        assert!(b[1] >= premise.disturbance.vel * (1.0 - 1e-6));
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 48,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn the_certified_loop_never_leaves_its_ellipsoid(
        l in 0usize..4,
        theta in 0.0..std::f64::consts::TAU,
        steps in proptest::collection::vec((0.0f64..=1.0, -1.0f64..=1.0, -1.0f64..=1.0), 150),
    ) {
        let (p, premise, cert) = certified(l);
        let (lo, hi) = p.gain;
        let w_box = premise.disturbance;
        let mut d = on_boundary(&cert, theta);
        let mut records = Vec::new();
        for (u, (gs, w1, w2)) in steps.iter().enumerate() {
            prop_assert!(cert.contains(&d), "robot {} left at step {u}: {d:?}", l + 1);
            let g = lo + gs * (hi - lo);
            let v2 = (premise.gain * d)[0];
            records.push(row(u as u64, d, v2, g));
            let w = Vector2::new(w1 * w_box.pos, w2 * w_box.vel);
            d = p.alpha * d + p.gamma * (g * v2) + w;
        }
        prop_assert!(cert.contains(&d));
        let mut polytopes = vec![None; 4];
        polytopes[0] = Some(p);
        let c = coverage(&records, &polytopes).unwrap();
        let r = c.robots[0].rpi.as_ref().unwrap();
        prop_assert_eq!(r.steps_covered, 149);
        prop_assert_eq!((r.steps_inside, r.escapes, r.first_inside), (149, 0, Some(0)));
    }
}

#[test]
fn a_residual_outside_the_box_fails_the_premise_on_its_step() {
    let (p, premise, cert) = certified(3);
    let mut d = on_boundary(&cert, 0.3);
    let mut records = Vec::new();
    for u in 0..40u64 {
        let v2 = (premise.gain * d)[0];
        records.push(row(u, d, v2, 1.0));
        // At step 10 the velocity residual is 1.5 times the box; elsewhere half of it.
        let w_vel = if u == 10 { 1.5 } else { 0.5 } * premise.disturbance.vel;
        d = p.alpha * d + p.gamma * v2 + Vector2::new(0.0, w_vel);
    }
    let mut polytopes = vec![None; 4];
    polytopes[0] = Some(p);
    let c = coverage(&records, &polytopes).unwrap();
    let r = c.robots[0].rpi.as_ref().unwrap();
    assert_eq!((c.robots[0].steps, r.steps_covered), (39, 38));
    assert!((r.w_max[1] / (1.5 * premise.disturbance.vel) - 1.0).abs() < 1e-12);
    assert_eq!(r.escapes, 0);
}

#[test]
fn the_run_computes_each_distinct_polytope_once_with_the_same_answer() {
    // A swarm of 8 whose robots repeat the paper's four x_e: the same polytope per x_e.
    let s = Scenario::paper_with(&[
        "run.initial_states=[[1.0, 0.0], [-0.8, 0.5], [0.6, -0.4], [-1.0, 0.3], [0.5, 0.0], [-0.4, 0.2], [0.3, -0.1], [-0.5, 0.1]]".into(),
        "mpc.x_e=[0.2, 0.25, 0.4, 0.6, 0.2, 0.25, 0.4, 0.6]".into(),
        "graph.topology=\"ring\"".into(),
    ])
    .unwrap();
    let all = s.polytopes();
    assert_eq!(all.len(), 8);
    for l in 0..4 {
        assert_eq!(all[l], all[l + 4]);
        assert_eq!(all[l], certified_polytope(l));
    }
}

fn certified_polytope(l: usize) -> Option<Polytope> {
    Some(certified(l).0)
}
