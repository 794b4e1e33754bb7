//! Scenarios of `N` robots from the command line (`--robots N --topology T --seed S`): the
//! paper's parameters with `N` robots on topology `T`, their initial states and `x_e` drawn from
//! a generator seeded by `S`. They become ordinary `--set` overrides of the paper scenario, so
//! they are validated like any other and the run directory's `scenario.toml` holds the result.
//!
//! Distributions (all uniform, drawn in robot order from one Xoshiro256++ stream): position
//! `a_1` in `[-1, 1]` and velocity `a_2` in `[-0.5, 0.5]` (the paper's four initial states lie
//! there), `x_e` in `[0.2, 0.6]` (the paper's four values span it).

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use std::fmt;
use std::str::FromStr;

/// A topology as the command line names it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TopologySpec {
    /// `ring`.
    Ring,
    /// `complete`.
    Complete,
    /// `circulant:K`: each robot hears its `K` nearest on each side.
    Circulant(usize),
    /// `random:P`: Erdos-Renyi, each pair linked with probability `P`.
    Random(f64),
    /// `robust:R`: `R`-robust by construction.
    Robust(usize),
    /// `custom`: the adjacency matrix of the scenario file (`graph.adjacency`), which must
    /// then be N x N.
    Custom,
}

impl FromStr for TopologySpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (kind, arg) = match s.split_once(':') {
            Some((k, a)) => (k, Some(a)),
            None => (s, None),
        };
        let number = |what: &str| -> Result<&str, String> {
            arg.ok_or_else(|| format!("`{kind}` needs a number: {kind}:{what}"))
        };
        let whole = |what: &str| {
            number(what)?
                .parse::<usize>()
                .map_err(|_| format!("`{s}`: {what} must be a whole number"))
        };
        match kind {
            "ring" | "complete" | "custom" if arg.is_some() => {
                Err(format!("`{kind}` takes no number"))
            }
            "custom" => Ok(Self::Custom),
            "ring" => Ok(Self::Ring),
            "complete" => Ok(Self::Complete),
            "circulant" => Ok(Self::Circulant(whole("K")?)),
            "robust" => Ok(Self::Robust(whole("R")?)),
            "random" => number("P")?
                .parse::<f64>()
                .map(Self::Random)
                .map_err(|_| format!("`{s}`: P must be a number")),
            _ => Err(format!(
                "unknown topology `{s}`: ring, complete, circulant:K, random:P, robust:R or \
                 custom"
            )),
        }
    }
}

impl fmt::Display for TopologySpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Ring => write!(f, "ring"),
            Self::Complete => write!(f, "complete"),
            Self::Circulant(k) => write!(f, "circulant:{k}"),
            Self::Random(p) => write!(f, "random:{p}"),
            Self::Robust(r) => write!(f, "robust:{r}"),
            Self::Custom => write!(f, "custom"),
        }
    }
}

/// A generated scenario: how many robots, on which topology, from which seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwarmSpec {
    /// Robots.
    pub robots: usize,
    /// Topology.
    pub topology: TopologySpec,
    /// Seed of the initial states, the `x_e` and the random topologies.
    pub seed: u64,
}

impl SwarmSpec {
    /// The `key=value` overrides of the paper scenario that make this swarm.
    pub fn overrides(&self) -> Vec<String> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(self.seed);
        let mut uniform = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
        let mut states = Vec::with_capacity(self.robots);
        let mut x_e = Vec::with_capacity(self.robots);
        for _ in 0..self.robots {
            let (a1, a2) = (uniform(-1.0, 1.0), uniform(-0.5, 0.5));
            states.push(format!("[{a1:?}, {a2:?}]"));
            x_e.push(format!("{:?}", uniform(0.2, 0.6)));
        }
        let mut out = vec![
            format!("run.initial_states=[{}]", states.join(", ")),
            format!("mpc.x_e=[{}]", x_e.join(", ")),
        ];
        let (topology, extra) = match self.topology {
            TopologySpec::Ring => ("ring", None),
            TopologySpec::Complete => ("complete", None),
            TopologySpec::Circulant(k) => ("circulant", Some(format!("graph.k={k}"))),
            TopologySpec::Random(p) => ("random", Some(format!("graph.p={p:?}"))),
            TopologySpec::Robust(r) => ("robust", Some(format!("graph.r={r}"))),
            TopologySpec::Custom => ("custom", None),
        };
        out.push(format!("graph.topology={topology}"));
        out.extend(extra);
        out.push(format!("graph.seed={}", self.seed));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::scenario::Scenario;
    use crate::RobotId;

    fn scenario(robots: usize, topology: &str, seed: u64) -> Scenario {
        let spec = SwarmSpec {
            robots,
            topology: topology.parse().unwrap(),
            seed,
        };
        Scenario::paper_with(&spec.overrides()).unwrap()
    }

    #[test]
    fn topologies_parse_and_print_back() {
        for t in [
            "ring",
            "complete",
            "circulant:3",
            "random:0.25",
            "robust:2",
            "custom",
        ] {
            assert_eq!(t.parse::<TopologySpec>().unwrap().to_string(), t);
        }
        for bad in [
            "star",
            "circulant",
            "circulant:x",
            "ring:2",
            "custom:3",
            "random:",
            "robust:-1",
        ] {
            assert!(bad.parse::<TopologySpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn a_generated_scenario_is_valid_the_same_for_a_seed_and_inside_its_ranges() {
        let a = scenario(16, "circulant:2", 3);
        assert_eq!(a.to_toml(), scenario(16, "circulant:2", 3).to_toml());
        assert_ne!(a.to_toml(), scenario(16, "circulant:2", 4).to_toml());
        assert_eq!(a.robots(), 16);
        for l in 0..16u16 {
            let x = a.initial_state(RobotId(l));
            assert!(x[0].abs() <= 1.0 && x[1].abs() <= 0.5, "{x:?}");
        }
        assert!(a.mpc.x_e.iter().all(|x| (0.2..=0.6).contains(x)));
        assert_eq!(a.mpc.x_e.len(), 16);
    }

    #[test]
    fn each_generated_topology_has_the_in_degrees_it_claims() {
        let degrees = |s: &Scenario| -> Vec<usize> {
            let g = s.graph().unwrap();
            (0..s.robots())
                .map(|l| g.in_neighbours(RobotId::from_index(l)).len())
                .collect()
        };
        assert!(degrees(&scenario(64, "ring", 1)).iter().all(|&d| d == 2));
        assert!(degrees(&scenario(12, "complete", 1))
            .iter()
            .all(|&d| d == 11));
        assert!(degrees(&scenario(64, "circulant:3", 1))
            .iter()
            .all(|&d| d == 6));
        assert!(degrees(&scenario(64, "robust:3", 1))
            .iter()
            .all(|&d| d >= 3));
        let random = degrees(&scenario(64, "random:0.5", 1));
        let mean = random.iter().sum::<usize>() as f64 / 64.0;
        assert!(
            (25.0..38.0).contains(&mean),
            "mean in-degree {mean}, expected 31.5"
        );
    }

    #[test]
    fn a_topology_the_robots_cannot_hold_is_refused_by_the_scenario() {
        let spec = SwarmSpec {
            robots: 6,
            topology: TopologySpec::Circulant(3),
            seed: 1,
        };
        let e = Scenario::paper_with(&spec.overrides())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("graph.topology") && e.contains("2K < robots"),
            "{e}"
        );
    }
}
