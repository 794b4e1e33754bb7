//! Counterfactual replay: a robot's recorded inputs through its controller side, open loop.
//!
//! Step `u` offers the samples of steps before `u` that reached the robot (a payload that
//! names another edge is refused as misrouted, as the agent does) and runs the controller
//! side on what the sensor read. In lockstep the controller side takes in exactly the samples
//! of steps before `u` at step `u`, whenever they arrived, so with the recorded run's settings
//! the replay decides what the robot decided, bit for bit; with other settings (a defence on
//! or off) it says what they would have decided against the same inputs. Open loop: the
//! robot's own commands do not change what its sensor reads next.

use common::security::sample::Rejection;
use common::sim::robot::{NodeOutput, RobotNode};
use common::Step;

use crate::read::RobotRecording;

/// Runs `node` through the first `steps` steps of `rec`; a step without a recorded row
/// (the robot had failed) ends the replay there.
pub fn replay(node: &mut RobotNode, rec: &RobotRecording, steps: u64) -> Vec<(Step, NodeOutput)> {
    let mut samples: Vec<_> = rec.samples.iter().collect();
    samples.sort_by_key(|s| s.sample.step.0);
    let mut next = 0;
    let me = node.id();
    let mut out = Vec::with_capacity(steps as usize);
    for u in 0..steps {
        let Some(row) = rec.rows.get(&u) else {
            break;
        };
        while next < samples.len() && samples[next].sample.step.0 < u {
            let s = samples[next];
            if s.sample.from != s.edge_from || s.to != me.0 {
                node.refuse(Rejection::Misrouted);
            } else {
                node.offer(s.sample);
            }
            next += 1;
        }
        out.push((Step(u), node.step(Step(u), row.sensed)));
    }
    out
}
