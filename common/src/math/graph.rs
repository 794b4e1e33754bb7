//! Communication graph (section 2.1, eq. 93) and the consensus error (eq. 10).
//!
//! `phi[l][m] = 1` means robot `l` hears robot `m` (edge `m -> l`). The consensus error of robot
//! `l` is computed locally from its own state and its in-neighbours' delayed samples:
//! `d_l(u) = a_l(u) - (1/w) sum_m phi[l][m] a_m(u - T)`, with `w` the number of robots (the
//! paper's normaliser). With the paper's graph `I - phi/w` is invertible, so `d -> 0` means every
//! robot goes to the origin; [`disagreement`] shows agreement directly.

use nalgebra::DMatrix;
use thiserror::Error;

use crate::{RobotId, State};

/// Invalid adjacency matrices.
#[derive(Debug, Error, PartialEq)]
pub enum GraphError {
    /// No robots.
    #[error("the graph has no robots")]
    Empty,
    /// Row `row` has the wrong length.
    #[error("adjacency is not square: row {row} has {len} entries, expected {expected}")]
    NotSquare {
        row: usize,
        len: usize,
        expected: usize,
    },
    /// An entry other than 0 or 1.
    #[error("adjacency[{row}][{col}] = {value}: entries must be 0 or 1")]
    NotBinary { row: usize, col: usize, value: i64 },
    /// A self-loop.
    #[error("adjacency[{0}][{0}] = 1: a robot cannot be its own neighbour")]
    SelfLoop(usize),
    /// A ring or complete graph needs at least this many robots.
    #[error("{kind} topology needs at least {min} robots, got {got}")]
    TooSmall {
        kind: &'static str,
        min: usize,
        got: usize,
    },
    /// A generator's parameter out of its range.
    #[error("{kind} topology: {reason}")]
    Parameter { kind: &'static str, reason: String },
}

/// A directed communication graph over `w` robots.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Graph {
    adjacency: Vec<Vec<bool>>,
}

impl Graph {
    /// From a 0/1 adjacency matrix, validated: square, binary, no self-loops.
    pub fn from_adjacency(rows: &[Vec<i64>]) -> Result<Self, GraphError> {
        let w = rows.len();
        if w == 0 {
            return Err(GraphError::Empty);
        }
        let mut adjacency = vec![vec![false; w]; w];
        for (l, row) in rows.iter().enumerate() {
            if row.len() != w {
                return Err(GraphError::NotSquare {
                    row: l,
                    len: row.len(),
                    expected: w,
                });
            }
            for (m, &v) in row.iter().enumerate() {
                match v {
                    0 => {}
                    1 if l == m => return Err(GraphError::SelfLoop(l)),
                    1 => adjacency[l][m] = true,
                    _ => {
                        return Err(GraphError::NotBinary {
                            row: l,
                            col: m,
                            value: v,
                        })
                    }
                }
            }
        }
        Ok(Self { adjacency })
    }

    /// The paper's graph, eq. (93): robot 1 hears 2, 3, 4; robot 2 hears 3, 4; robot 3 hears 4.
    pub fn paper() -> Self {
        Self::from_adjacency(&[
            vec![0, 1, 1, 1],
            vec![0, 0, 1, 1],
            vec![0, 0, 0, 1],
            vec![0, 0, 0, 0],
        ])
        .expect("the paper's graph is valid")
    }

    /// Bidirectional ring: robot `l` hears `l - 1` and `l + 1` (mod `w`).
    pub fn ring(w: usize) -> Result<Self, GraphError> {
        if w < 3 {
            return Err(GraphError::TooSmall {
                kind: "ring",
                min: 3,
                got: w,
            });
        }
        let mut adjacency = vec![vec![false; w]; w];
        for (l, row) in adjacency.iter_mut().enumerate() {
            row[(l + 1) % w] = true;
            row[(l + w - 1) % w] = true;
        }
        Ok(Self { adjacency })
    }

    /// Complete graph: everyone hears everyone else.
    pub fn complete(w: usize) -> Result<Self, GraphError> {
        if w < 2 {
            return Err(GraphError::TooSmall {
                kind: "complete",
                min: 2,
                got: w,
            });
        }
        let adjacency = (0..w).map(|l| (0..w).map(|m| m != l).collect()).collect();
        Ok(Self { adjacency })
    }

    /// Circulant graph: robot `l` hears its `k` nearest robots on each side of the ring
    /// (`l +- 1, ..., l +- k` mod `w`; `k = 1` is the ring), so every robot has `2k`
    /// in-neighbours. Needs `1 <= k` and `2k < w`.
    pub fn circulant(w: usize, k: usize) -> Result<Self, GraphError> {
        if k == 0 || 2 * k >= w {
            return Err(GraphError::Parameter {
                kind: "circulant",
                reason: format!("needs 1 <= K and 2K < robots, got K = {k} with {w} robots"),
            });
        }
        let mut adjacency = vec![vec![false; w]; w];
        for (l, row) in adjacency.iter_mut().enumerate() {
            for j in 1..=k {
                row[(l + j) % w] = true;
                row[(l + w - j) % w] = true;
            }
        }
        Ok(Self { adjacency })
    }

    /// Erdos-Renyi graph: each robot hears each other one with probability `p`, independently
    /// and in both directions at once (an undirected edge), from a seeded generator: the same
    /// `(w, p, seed)` gives the same graph everywhere.
    pub fn random(w: usize, p: f64, seed: u64) -> Result<Self, GraphError> {
        use rand::{RngExt, SeedableRng};
        if w < 2 || !(p > 0.0 && p <= 1.0) {
            return Err(GraphError::Parameter {
                kind: "random",
                reason: format!("needs 2 or more robots and 0 < P <= 1, got {w} robots, P = {p}"),
            });
        }
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed);
        let pairs = (0..w).flat_map(|l| (l + 1..w).map(move |m| (l, m)));
        let links: Vec<(usize, usize)> = pairs.filter(|_| rng.random::<f64>() < p).collect();
        let mut adjacency = vec![vec![false; w]; w];
        for (l, m) in links {
            adjacency[l][m] = true;
            adjacency[m][l] = true;
        }
        Ok(Self { adjacency })
    }

    /// An `r`-robust graph by construction (LeBlanc, Zhang, Koutsoukos and Sundaram, "Resilient
    /// asymptotic consensus in robust networks", 2013): the complete graph on `2r - 1` robots (which is `r`-robust), then each further
    /// robot joined by undirected edges to `r` of the robots before it, chosen with probability
    /// proportional to their degree (preferential attachment), from a seeded generator. Adding
    /// a robot that hears `r` robots of an `r`-robust graph keeps it `r`-robust.
    pub fn robust(w: usize, r: usize, seed: u64) -> Result<Self, GraphError> {
        use rand::{RngExt, SeedableRng};
        if r == 0 || w < 2 * r - 1 || w < 2 {
            return Err(GraphError::Parameter {
                kind: "robust",
                reason: format!(
                    "needs R >= 1 and at least 2R - 1 robots, got R = {r} with {w} robots"
                ),
            });
        }
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed);
        let core = 2 * r - 1;
        let mut adjacency: Vec<Vec<bool>> = (0..w)
            .map(|l| (0..w).map(|m| l != m && l < core && m < core).collect())
            .collect();
        for l in core.max(1)..w {
            let mut chosen: Vec<usize> = Vec::with_capacity(r);
            while chosen.len() < r.min(l) {
                // Degree + 1, so that robots without an edge yet can be drawn too.
                let weight = |m: usize| adjacency[m].iter().filter(|&&e| e).count() + 1;
                let total: usize = (0..l).filter(|m| !chosen.contains(m)).map(weight).sum();
                let mut pick = rng.random_range(0..total);
                for m in (0..l).filter(|m| !chosen.contains(m)) {
                    if pick < weight(m) {
                        chosen.push(m);
                        break;
                    }
                    pick -= weight(m);
                }
            }
            for m in chosen {
                adjacency[l][m] = true;
                adjacency[m][l] = true;
            }
        }
        Ok(Self { adjacency })
    }

    /// Number of robots `w`.
    pub fn robots(&self) -> usize {
        self.adjacency.len()
    }

    /// `phi[l][m]`.
    pub fn hears(&self, l: RobotId, m: RobotId) -> bool {
        // Total: ids from the wire may name robots that do not exist (then nobody hears).
        self.adjacency
            .get(l.index())
            .and_then(|row| row.get(m.index()))
            .copied()
            .unwrap_or(false)
    }

    /// Robots that `l` hears, in index order.
    pub fn in_neighbours(&self, l: RobotId) -> Vec<RobotId> {
        (0..self.robots())
            .filter(|&m| self.adjacency[l.index()][m])
            .map(RobotId::from_index)
            .collect()
    }

    /// Robots that hear `m`, in index order.
    pub fn out_neighbours(&self, m: RobotId) -> Vec<RobotId> {
        (0..self.robots())
            .filter(|&l| self.adjacency[l][m.index()])
            .map(RobotId::from_index)
            .collect()
    }

    /// Every edge `(from, to)`: `to` hears `from`.
    pub fn edges(&self) -> Vec<(RobotId, RobotId)> {
        let w = self.robots();
        (0..w)
            .flat_map(|l| {
                (0..w)
                    .filter(move |&m| self.adjacency[l][m])
                    .map(move |m| (m, l))
            })
            .map(|(m, l)| (RobotId::from_index(m), RobotId::from_index(l)))
            .collect()
    }

    /// Adjacency as a 0/1 matrix.
    pub fn adjacency_matrix(&self) -> DMatrix<f64> {
        let w = self.robots();
        DMatrix::from_fn(w, w, |l, m| if self.adjacency[l][m] { 1.0 } else { 0.0 })
    }

    /// Laplacian `L = D - phi` with `D` the in-degrees.
    pub fn laplacian(&self) -> DMatrix<f64> {
        let phi = self.adjacency_matrix();
        let deg = DMatrix::from_diagonal(&nalgebra::DVector::from_fn(self.robots(), |l, _| {
            phi.row(l).sum()
        }));
        deg - phi
    }
}

/// Eq. (10): `d_l = own - (1/w) sum neighbours`, where `neighbours` are the in-neighbours'
/// (delayed) states and `w` the normaliser.
pub fn consensus_error<'a>(
    own: &State,
    neighbours: impl IntoIterator<Item = &'a State>,
    w: usize,
) -> State {
    let sum = neighbours
        .into_iter()
        .fold(State::zeros(), |acc, s| acc + s);
    own - sum / w as f64
}

/// Plain disagreement per state component: `max_{l,m} |a_l,i - a_m,i|`.
pub fn disagreement(states: &[State]) -> State {
    let mut out = State::zeros();
    for i in 0..2 {
        let (lo, hi) = states
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
                (lo.min(s[i]), hi.max(s[i]))
            });
        out[i] = if states.is_empty() { 0.0 } else { hi - lo };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::robustness::is_r_robust;

    fn in_degrees(g: &Graph) -> Vec<usize> {
        (0..g.robots())
            .map(|l| g.in_neighbours(RobotId::from_index(l)).len())
            .collect()
    }

    #[test]
    fn a_circulant_graph_has_2k_in_neighbours_each_and_k_1_is_the_ring() {
        for (w, k) in [(5, 1), (8, 2), (16, 3), (64, 4)] {
            let g = Graph::circulant(w, k).unwrap();
            assert!(in_degrees(&g).iter().all(|&d| d == 2 * k), "{w}, {k}");
            assert!(g.hears(RobotId(0), RobotId::from_index(w - k)));
            assert!(!g.hears(RobotId(0), RobotId::from_index(k + 1)));
        }
        assert_eq!(Graph::circulant(7, 1).unwrap(), Graph::ring(7).unwrap());
        assert!(Graph::circulant(6, 3).is_err() && Graph::circulant(6, 0).is_err());
    }

    #[test]
    fn a_random_graph_is_the_same_for_a_seed_symmetric_and_as_dense_as_asked() {
        let g = Graph::random(40, 0.3, 7).unwrap();
        assert_eq!(g, Graph::random(40, 0.3, 7).unwrap());
        assert_ne!(g, Graph::random(40, 0.3, 8).unwrap());
        for (l, m) in g.edges() {
            assert!(g.hears(m, l), "undirected");
        }
        // 40 * 39 ordered pairs with probability 0.3: 468 expected, sd about 20 (pairs come
        // in twos).
        let n = g.edges().len();
        assert!((400..540).contains(&n), "{n} edges");
        assert_eq!(
            Graph::random(10, 1.0, 1).unwrap(),
            Graph::complete(10).unwrap()
        );
        assert!(Graph::random(10, 0.0, 1).is_err() && Graph::random(10, f64::NAN, 1).is_err());
    }

    #[test]
    fn a_graph_robust_by_construction_passes_the_exhaustive_check() {
        for (w, r, seed) in [(5, 2, 1), (7, 2, 2), (8, 3, 3), (9, 2, 4), (9, 3, 5)] {
            let g = Graph::robust(w, r, seed).unwrap();
            assert_eq!(
                is_r_robust(&g, r),
                Some(true),
                "{w} robots, r = {r}, seed {seed}: not {r}-robust"
            );
            // Every robot beyond the core hears at least r others.
            assert!(in_degrees(&g).iter().all(|&d| d >= r), "{w}, {r}");
            assert_eq!(g, Graph::robust(w, r, seed).unwrap());
        }
        // And the ring, which is only 1-robust, is found out by the same check.
        let ring = Graph::ring(6).unwrap();
        assert_eq!(is_r_robust(&ring, 2), Some(false));
        assert_eq!(is_r_robust(&ring, 1), Some(true));
        // K3 is 2-robust, K2 only 1-robust.
        assert_eq!(is_r_robust(&Graph::complete(3).unwrap(), 2), Some(true));
        assert_eq!(is_r_robust(&Graph::complete(2).unwrap(), 2), Some(false));
        assert!(Graph::robust(4, 3, 1).is_err());
    }

    #[test]
    fn paper_laplacian_matches_the_paper() {
        let expected = DMatrix::from_row_slice(
            4,
            4,
            &[
                3.0, -1.0, -1.0, -1.0, 0.0, 2.0, -1.0, -1.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0,
                0.0,
            ],
        );
        assert_eq!(Graph::paper().laplacian(), expected);
    }

    #[test]
    fn hears_is_total_for_ids_off_the_wire() {
        let g = Graph::paper();
        let r = RobotId::from_index;
        assert!(g.hears(r(0), r(1)) && !g.hears(r(1), r(0)));
        // A malformed attack command named receiver 65535: false, not a panic.
        assert!(!g.hears(RobotId(u16::MAX), r(0)));
        assert!(!g.hears(r(0), RobotId(4)));
    }

    #[test]
    fn neighbours_and_edges() {
        let g = Graph::paper();
        let r = RobotId::from_index;
        assert_eq!(g.in_neighbours(r(0)), vec![r(1), r(2), r(3)]);
        assert_eq!(g.in_neighbours(r(2)), vec![r(3)]);
        assert!(g.in_neighbours(r(3)).is_empty());
        assert_eq!(g.out_neighbours(r(3)), vec![r(0), r(1), r(2)]);
        assert_eq!(g.edges().len(), 6);
        assert!(g.edges().contains(&(r(3), r(2))));
        let ring = Graph::ring(4).unwrap();
        assert_eq!(ring.in_neighbours(r(0)), vec![r(1), r(3)]);
        assert_eq!(Graph::complete(4).unwrap().edges().len(), 12);
    }

    #[test]
    fn invalid_adjacency_is_rejected() {
        assert_eq!(Graph::from_adjacency(&[]), Err(GraphError::Empty));
        assert_eq!(
            Graph::from_adjacency(&[vec![0, 1], vec![0]]),
            Err(GraphError::NotSquare {
                row: 1,
                len: 1,
                expected: 2
            })
        );
        assert_eq!(
            Graph::from_adjacency(&[vec![1, 0], vec![0, 0]]),
            Err(GraphError::SelfLoop(0))
        );
        assert_eq!(
            Graph::from_adjacency(&[vec![0, 2], vec![0, 0]]),
            Err(GraphError::NotBinary {
                row: 0,
                col: 1,
                value: 2
            })
        );
        assert!(Graph::ring(2).is_err());
    }

    #[test]
    fn consensus_error_by_hand() {
        // Robot 1 of the paper: d = a1 - (a2 + a3 + a4) / 4.
        let a = [
            State::new(1.0, 0.0),
            State::new(2.0, 4.0),
            State::new(-1.0, 0.0),
            State::new(3.0, -2.0),
        ];
        let d = consensus_error(&a[0], &a[1..], 4);
        assert_eq!(d, State::new(1.0 - 4.0 / 4.0, 0.0 - 2.0 / 4.0));
        assert_eq!(disagreement(&a), State::new(4.0, 6.0));
    }
}
