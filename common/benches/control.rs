//! Benchmarks of the control core; prints medians. Run with `cargo bench -p common`.
//!
//! Timings are per call (batched for sub-microsecond work), so a bimodal distribution (the
//! triggered MPC: most steps reuse the gain, a few solve) shows as it is: median and p90 both.

use std::ops::ControlFlow;

use std::hint::black_box;
use std::time::{Duration, Instant};

use common::io::scenario::Scenario;
use common::math::lmi::{Backend, SolverSettings};
use common::math::theorem::{solve_theorem, Invariance};
use common::sim::runner::run_in_process;
use common::{RobotId, State};

struct Stats {
    median: Duration,
    p90: Duration,
    mean: Duration,
    n: usize,
}

fn stats(mut v: Vec<Duration>) -> Stats {
    v.sort();
    let n = v.len();
    let mean = v.iter().sum::<Duration>() / n as u32;
    Stats {
        median: v[n / 2],
        p90: v[(n * 9) / 10],
        mean,
        n,
    }
}

fn fmt(d: Duration) -> String {
    let us = d.as_secs_f64() * 1e6;
    if us < 10.0 {
        format!("{:.3} us", us)
    } else if us < 10_000.0 {
        format!("{:.1} us", us)
    } else {
        format!("{:.1} ms", us / 1000.0)
    }
}

fn report(name: &str, s: &Stats) {
    println!(
        "{name:<48} median {:>10}  p90 {:>10}  mean {:>10}  (n = {})",
        fmt(s.median),
        fmt(s.p90),
        fmt(s.mean),
        s.n
    );
}

/// Times `f` `samples` times, each sample a batch of `batch` calls; returns per-call durations.
fn time_batched(samples: usize, batch: usize, mut f: impl FnMut()) -> Vec<Duration> {
    for _ in 0..batch.min(100) {
        f();
    }
    (0..samples)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..batch {
                f();
            }
            t.elapsed() / batch as u32
        })
        .collect()
}

fn main() {
    // `cargo bench` passes `--bench`; a filter word selects groups.
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let on = |g: &str| filter.as_deref().is_none_or(|f| g.contains(f));
    let s = Scenario::paper();
    println!("secure-consensus control core benchmarks (release, one thread)\n");

    if on("fuzzy") {
        let model = s.fuzzy_model();
        let a = State::new(0.3, -0.7);
        report(
            "fuzzy eval (T3, 9 rules, 3 levels: h_hat, k_hat)",
            &stats(time_batched(200, 200, || {
                black_box(model.estimate(black_box(&a)));
            })),
        );
        let mut m = model.clone();
        let mut x = 0.0f64;
        report(
            "fuzzy learn (one NLMS step of h and k)",
            &stats(time_batched(200, 200, || {
                x += 0.01;
                black_box(m.learn(black_box(&a), 50.0, x.sin()));
            })),
        );
        for kind in ["t2", "t1"] {
            let m = Scenario::paper_with(&[format!("fuzzy.kind={kind}")])
                .unwrap()
                .fuzzy_model();
            report(
                &format!("fuzzy eval ({kind})"),
                &stats(time_batched(200, 200, || {
                    black_box(m.estimate(black_box(&a)));
                })),
            );
        }
    }

    if on("solve") {
        let vs = s.vertices(RobotId(3));
        for (label, settings) in [
            ("tuned", SolverSettings::tuned()),
            ("clarabel defaults", SolverSettings::clarabel_default()),
            (
                "dense",
                SolverSettings {
                    backend: Backend::Dense,
                    ..SolverSettings::tuned()
                },
            ),
        ] {
            let mut p = s.theorem_params();
            p.settings = settings;
            for e in [1usize, 5, 10] {
                let hist: Vec<State> = (0..=e)
                    .map(|k| State::new(0.05 - 0.002 * k as f64, -0.02 + 0.001 * k as f64))
                    .collect();
                let mut iters = 0;
                let t = time_batched(40, 1, || {
                    let o = solve_theorem(&vs, &p, Invariance::History(&hist))
                        .unwrap()
                        .unwrap();
                    assert!(o.solution.is_some(), "benchmark problem must be feasible");
                    iters = o.iterations;
                });
                report(
                    &format!("one MPC solve, e = {e:>2}, {label} ({iters} it)"),
                    &stats(t),
                );
            }
        }
    }

    // The controller step per re-solve policy, with p99, and whole runs over processes:
    // `launch bench`.

    if on("scenario") {
        for resolve in ["every_step", "triggered"] {
            let sc = Scenario::paper_with(&[format!("mpc.resolve={resolve}")]).unwrap();
            let t = time_batched(3, 1, || {
                black_box(
                    run_in_process(&sc.run_params().unwrap(), None, |_| {
                        ControlFlow::Continue(())
                    })
                    .unwrap(),
                );
            });
            report(
                &format!("paper scenario in-process (4 x 400 steps), {resolve}"),
                &stats(t),
            );
        }
    }
}
