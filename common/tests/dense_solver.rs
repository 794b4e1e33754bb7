//! The dense interior-point method (`mpc.solver = "dense"`) against clarabel at a tight
//! tolerance, on a grid of Theorem 5.1's problems well away from the paper's: `x_e` from 0.05
//! to 0.6, `eta` 0.05-0.2, delays 1-10, `v_max` 5-40, and histories from 1e-6 up to the
//! input bound's reach. On every point the two agree on feasibility and, where feasible, on
//! `lambda` to 1e-5 relative: the dense method stops only on small residuals and gap, and
//! where it cannot get there it hands the problem to clarabel (counted by the MPC).

use common::io::scenario::Scenario;
use common::math::lmi::{Backend, SolverSettings};
use common::math::theorem::{solve_theorem, Invariance, TheoremParams};
use common::{RobotId, State};

/// One problem of the grid.
#[derive(Debug, Clone, Copy)]
struct Point {
    x_e: f64,
    eta: f64,
    delay: usize,
    v_max: f64,
    /// The history's size `|d|` (every entry the same, in the direction (1, 0.5)).
    size: f64,
}

/// 48 points: every `x_e` with every size, the other factors cycled through so that each
/// value of each appears with many of the others.
fn grid() -> Vec<Point> {
    let x_e = [0.05, 0.1, 0.2, 0.4, 0.6, 0.3];
    // Up to the input bound's reach (0.3-1 at v_max = 20); beyond it the problems are near
    // infeasible and clarabel's own answers move by 2e-5 between tolerances 1e-8 and 1e-10.
    let size = [1e-6, 1e-3, 0.05, 0.3, 1.0, 1e-4, 0.6, 0.01];
    let eta = [0.05, 0.1, 0.2];
    let delay = [1, 5, 10, 3];
    let v_max = [5.0, 20.0, 40.0, 10.0, 30.0];
    let mut out = Vec::new();
    for (i, &x) in x_e.iter().enumerate() {
        for (j, &h) in size.iter().enumerate() {
            let k = i * size.len() + j;
            out.push(Point {
                x_e: x,
                eta: eta[k % eta.len()],
                delay: delay[(k / 2) % delay.len()],
                v_max: v_max[(k + i) % v_max.len()],
                size: h,
            });
        }
    }
    out
}

/// `lambda` of the point's problem under `settings`, or `None` if it has no solution; and
/// whether the dense method handed it to clarabel.
fn lambda(pt: &Point, settings: SolverSettings) -> (Option<f64>, bool) {
    let s = Scenario::paper_with(&[
        format!("mpc.x_e=[{0}, {0}, {0}, {0}]", pt.x_e),
        format!("control.eta=[{0}, {0}]", pt.eta),
        format!("delay.samples={}", pt.delay),
        format!("mpc.v_max={}", pt.v_max),
    ])
    .unwrap();
    let p = TheoremParams {
        settings,
        ..s.theorem_params()
    };
    let history = vec![State::new(pt.size, 0.5 * pt.size); s.mpc_history() + 1];
    let out = solve_theorem(&s.vertices(RobotId(0)), &p, Invariance::History(&history)).unwrap();
    let fell_back = out.as_ref().is_some_and(|o| o.dense_fallback);
    (out.and_then(|o| o.solution).map(|x| x.lambda), fell_back)
}

#[test]
fn the_dense_method_agrees_with_clarabel_on_a_grid_of_48_problems() {
    let dense = SolverSettings {
        backend: Backend::Dense,
        ..SolverSettings::tuned()
    };
    let tight = SolverSettings {
        tolerance: 1e-10,
        max_iter: 400,
        ..SolverSettings::tuned()
    };
    let (mut feasible, mut worst, mut handed) = (0, 0.0f64, 0);
    let mut wrong = Vec::new();
    for pt in grid() {
        let ((d, fell_back), (c, _)) = (lambda(&pt, dense), lambda(&pt, tight));
        handed += fell_back as usize;
        match (d, c) {
            (Some(d), Some(c)) => {
                feasible += 1;
                let rel = (d - c).abs() / c.abs().max(1e-300);
                worst = worst.max(rel);
                if rel > 1e-5 {
                    wrong.push(format!(
                        "{pt:?}: lambda {d} (dense) vs {c} (clarabel), {rel:.1e}"
                    ));
                }
            }
            (None, None) => {}
            _ => wrong.push(format!("{pt:?}: dense {d:?}, clarabel {c:?}")),
        }
    }
    println!(
        "48 problems, {feasible} feasible; worst lambda error {worst:.2e}; {handed} handed to clarabel"
    );
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    assert!(
        feasible >= 30,
        "only {feasible} feasible problems: the grid tests too little"
    );
}
