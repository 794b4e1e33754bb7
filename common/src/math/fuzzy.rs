//! Interval Type-3 fuzzy logic system of section 4, eqs. (17)-(33), with Type-2 and Type-1 as
//! configurations of the same machinery.
//!
//! Structure (one instance approximates one scalar map of the robot's state):
//! - every input has the same fuzzy sets: centres `J` and left/right widths `Delta` (Table 1);
//! - each uncertainty level `t` is a pair `(r_lower, r_upper)`; for every exponent `r` of a level
//!   a set has an upper and a lower membership, eqs. (17)-(20);
//! - rules are the grid of all set combinations (3 sets x 2 inputs = 9 rules), fired with the
//!   product t-norm, eqs. (21)-(24);
//! - each rule has an interval consequent `[zeta_lower, zeta_upper]`, eq. (25);
//! - the output per exponent is eqs. (27)/(28), aggregated across levels by eq. (26).
//!
//! Because (26)-(28) are linear in the consequents, the output is `sum_f (wu_f zu_f + wl_f zl_f)`
//! with normalised weights that sum to one ([`Firing`]). That gives the exact gradient for
//! learning (eqs. 30-33 with the sum over levels kept) and shows the output lies in the hull of
//! the consequents.
//!
//! Departures from the printed paper, each deliberate:
//! - Eqs. (17)-(20) as printed make the "upper" membership `1 - x^r` the smaller one for
//!   `0 < r < 1`. The two formulas are kept and assigned so that `upper >= lower`:
//!   `upper = 1 - x^(1/r)`, `lower = 1 - x^r`, with `x = |z - J| / Delta`.
//! - Inputs are normalised by a scale and clamped to `[min J, max J]` (outside it the system
//!   extrapolates flat). Non-finite inputs are mapped into the universe: `+inf` to the top, `-inf`
//!   to the bottom, NaN to the middle, so the output is finite for any input.
//! - Zero total firing (possible when `Delta` is at most half the centre spacing, e.g. Table 1's
//!   0.5 at inputs exactly between two centres): eqs. (27)-(28) would divide by zero. The rule
//!   whose centre is nearest the input then takes all the weight, split evenly between its two
//!   bounds. See [`ZERO_FIRING`].

use serde::{Deserialize, Serialize};

/// Total firing below which a level is treated as "no rule fires" (see module docs).
pub const ZERO_FIRING: f64 = 1e-12;

/// Which kind of fuzzy system: the three are configurations of one implementation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FuzzyKind {
    /// Crisp memberships (`r = 1`: triangular) and crisp consequents.
    T1,
    /// One uncertainty level: interval memberships and interval consequents.
    T2,
    /// Several uncertainty levels aggregated by eq. (26).
    T3,
}

/// One uncertainty level `t`: exponents `(r_lower, r_upper)` of eqs. (17)-(20), `0 < r_lower < r_upper <= 1`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Level {
    /// Lower exponent `r_t`.
    pub r_lower: f64,
    /// Upper exponent `r̄_t`.
    pub r_upper: f64,
}

/// Shape of a fuzzy system: sets per input and the uncertainty levels.
#[derive(Debug, Clone, PartialEq)]
pub struct FuzzyShape {
    /// Number of inputs `p`.
    pub inputs: usize,
    /// Centres `J` of the sets (shared by every input), strictly increasing.
    pub centres: Vec<f64>,
    /// Left width `Delta_lower` (distance from the centre to the left zero).
    pub width_left: f64,
    /// Right width `Delta_upper`.
    pub width_right: f64,
    /// Exponents of every level, in order; each contributes its `r_lower` and `r_upper` cut.
    pub levels: Vec<Level>,
}

impl FuzzyShape {
    /// The shape a [`FuzzyKind`] implies, from the Type-3 levels: T3 keeps them all, T2 keeps
    /// the first one, T1 uses the crisp level `r = 1` (triangular memberships).
    pub fn for_kind(
        kind: FuzzyKind,
        inputs: usize,
        centres: Vec<f64>,
        width_left: f64,
        width_right: f64,
        t3_levels: &[Level],
    ) -> Self {
        let levels = match kind {
            FuzzyKind::T3 => t3_levels.to_vec(),
            FuzzyKind::T2 => t3_levels.iter().take(1).copied().collect(),
            FuzzyKind::T1 => vec![Level {
                r_lower: 1.0,
                r_upper: 1.0,
            }],
        };
        Self {
            inputs,
            centres,
            width_left,
            width_right,
            levels,
        }
    }

    /// Number of rules `p_s` (grid of all set combinations).
    pub fn rules(&self) -> usize {
        self.centres.len().pow(self.inputs as u32)
    }

    /// Clamps one normalised input into the universe `[min J, max J]`; non-finite values are
    /// mapped as the module docs say.
    pub fn clamp_input(&self, z: f64) -> f64 {
        let lo = self.centres[0];
        let hi = self.centres[self.centres.len() - 1];
        if z.is_nan() {
            0.5 * (lo + hi)
        } else {
            z.clamp(lo, hi)
        }
    }
}

/// Upper and lower membership of one set at exponent `r`, eqs. (17)-(20) with the ordering fixed:
/// returns `(upper, lower)` with `upper = 1 - x^(1/r) >= lower = 1 - x^r`, `x = |z - centre| / width`.
/// Zero outside `(centre - width_left, centre + width_right]`, as printed.
pub fn membership(z: f64, centre: f64, width_left: f64, width_right: f64, r: f64) -> (f64, f64) {
    let (dist, width) = if z <= centre {
        (centre - z, width_left)
    } else {
        (z - centre, width_right)
    };
    let x = dist / width;
    if x >= 1.0 || x.is_nan() {
        return (0.0, 0.0);
    }
    if x == 0.0 {
        return (1.0, 1.0);
    }
    let upper = 1.0 - x.powf(1.0 / r);
    let lower = 1.0 - x.powf(r);
    (upper.max(lower), upper.min(lower))
}

/// Normalised rule weights of one evaluation: the output is `sum_f (upper[f] zeta_upper[f] +
/// lower[f] zeta_lower[f])`, and every weight is `>= 0` with total one. `upper[f]` collects the
/// upper firing strengths of rule `f` over all cuts of eqs. (26)-(28), `lower[f]` the lower ones.
#[derive(Debug, Clone, PartialEq)]
pub struct Firing {
    /// Weight of each rule's upper consequent.
    pub upper: Vec<f64>,
    /// Weight of each rule's lower consequent.
    pub lower: Vec<f64>,
    /// True when no rule fired and the nearest-rule fallback was used.
    pub fallback: bool,
}

/// Interval consequent `[lower, upper]` of one rule, eq. (25).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Consequent {
    /// `zeta_lower`.
    pub lower: f64,
    /// `zeta_upper`.
    pub upper: f64,
}

/// Rule firing strengths at one cut, eqs. (21)-(24): the product t-norm of the memberships of
/// each rule's sets, upper (`th_u[f]`) and lower (`th_l[f]`), from the grades `mu_u`, `mu_l`
/// of every input `i` and set `j` (at `i * sets + j`); rule `f` takes set `j_i` of input `i`
/// with the first input varying slowest. Returns `sum_f (th_u[f] + th_l[f])`.
pub fn rule_firing(
    mu_u: &[f64],
    mu_l: &[f64],
    inputs: usize,
    sets: usize,
    th_u: &mut [f64],
    th_l: &mut [f64],
) -> f64 {
    let mut total = 0.0;
    for f in 0..th_u.len() {
        let (mut pu, mut pl) = (1.0, 1.0);
        let mut rest = f;
        for i in (0..inputs).rev() {
            let j = rest % sets;
            rest /= sets;
            pu *= mu_u[i * sets + j];
            pl *= mu_l[i * sets + j];
        }
        th_u[f] = pu;
        th_l[f] = pl;
        total += pu + pl;
    }
    total
}

/// Type reduction at one cut `r`, eqs. (27)-(28), weighted for eq. (26): the output at the cut
/// is `b(r) = sum_f (th_u[f] zu_f + th_l[f] zl_f) / total` with `total = sum_f (th_u[f] +
/// th_l[f])`, and eq. (26) averages the cuts with weight `r / r_total`. Linear in the
/// consequents, so it adds `r / (r_total total) th[f]` to each rule's weights `upper`, `lower`.
pub fn type_reduce_cut(
    r: f64,
    r_total: f64,
    total: f64,
    th_u: &[f64],
    th_l: &[f64],
    upper: &mut [f64],
    lower: &mut [f64],
) {
    let scale = r / (r_total * total);
    for f in 0..upper.len() {
        upper[f] += scale * th_u[f];
        lower[f] += scale * th_l[f];
    }
}

/// A fuzzy system: shape plus one interval consequent per rule.
#[derive(Debug, Clone, PartialEq)]
pub struct FuzzySystem {
    shape: FuzzyShape,
    consequents: Vec<Consequent>,
}

impl FuzzySystem {
    /// A system whose consequents are all `[value - spread/2, value + spread/2]`.
    pub fn constant(shape: FuzzyShape, value: f64, spread: f64) -> Self {
        let c = Consequent {
            lower: value - 0.5 * spread,
            upper: value + 0.5 * spread,
        };
        let consequents = vec![c; shape.rules()];
        Self { shape, consequents }
    }

    /// The shape.
    pub fn shape(&self) -> &FuzzyShape {
        &self.shape
    }

    /// The consequents, rule `f` at index `f` (rules are ordered with the first input varying slowest).
    pub fn consequents(&self) -> &[Consequent] {
        &self.consequents
    }

    /// Mutable consequents (for learning laws and tests).
    pub fn consequents_mut(&mut self) -> &mut [Consequent] {
        &mut self.consequents
    }

    /// Normalised weights at the normalised input `z` (one entry per input), eqs. (21)-(28).
    ///
    /// Each cut `r` (both exponents of every level) gives a type-reduced output
    /// `b(r) = sum_f (Thu_f zu_f + Thl_f zl_f) / sum_f (Thu_f + Thl_f)`, eqs. (27)-(28), and
    /// eq. (26) averages them with weight `r`: `b = sum_r r b(r) / sum_r r`.
    pub fn firing(&self, z: &[f64]) -> Firing {
        let s = &self.shape;
        assert_eq!(z.len(), s.inputs, "fuzzy input has the wrong size");
        let sets = s.centres.len();
        let rules = s.rules();
        let mut upper = vec![0.0; rules];
        let mut lower = vec![0.0; rules];
        let z: Vec<f64> = z.iter().map(|&zi| s.clamp_input(zi)).collect();
        let r_total: f64 = s.levels.iter().map(|l| l.r_lower + l.r_upper).sum();
        // Membership grades of every input and set at one cut, reused across rules.
        let mut mu_u = vec![0.0; s.inputs * sets];
        let mut mu_l = vec![0.0; s.inputs * sets];
        let mut th_u = vec![0.0; rules];
        let mut th_l = vec![0.0; rules];
        let mut fired = true;
        'cuts: for level in &s.levels {
            for r in [level.r_lower, level.r_upper] {
                for (i, &zi) in z.iter().enumerate() {
                    for (j, &c) in s.centres.iter().enumerate() {
                        let (u, l) = membership(zi, c, s.width_left, s.width_right, r);
                        mu_u[i * sets + j] = u;
                        mu_l[i * sets + j] = l;
                    }
                }
                let total = rule_firing(&mu_u, &mu_l, s.inputs, sets, &mut th_u, &mut th_l);
                if total <= ZERO_FIRING {
                    // Zero firing depends on the input only (both memberships vanish together),
                    // so it holds for every cut: use the nearest-rule fallback.
                    fired = false;
                    break 'cuts;
                }
                type_reduce_cut(r, r_total, total, &th_u, &th_l, &mut upper, &mut lower);
            }
        }
        if !fired {
            upper.iter_mut().for_each(|w| *w = 0.0);
            lower.iter_mut().for_each(|w| *w = 0.0);
            let f = self.nearest_rule(&z);
            upper[f] = 0.5;
            lower[f] = 0.5;
        }
        Firing {
            upper,
            lower,
            fallback: !fired,
        }
    }

    /// Index of the rule whose centre is nearest `z` (per input, the nearest centre).
    fn nearest_rule(&self, z: &[f64]) -> usize {
        let s = &self.shape;
        let sets = s.centres.len();
        z.iter().fold(0, |acc, &zi| {
            let j = s
                .centres
                .iter()
                .enumerate()
                .min_by(|a, b| (a.1 - zi).abs().total_cmp(&(b.1 - zi).abs()))
                .map_or(0, |(j, _)| j);
            acc * sets + j
        })
    }

    /// Output for given weights: `sum_f (upper_f zeta_upper_f + lower_f zeta_lower_f)`.
    pub fn output_from(&self, firing: &Firing) -> f64 {
        self.consequents
            .iter()
            .zip(firing.upper.iter().zip(&firing.lower))
            .map(|(c, (wu, wl))| wu * c.upper + wl * c.lower)
            .sum()
    }

    /// Output at the normalised input `z`, eq. (26).
    pub fn eval(&self, z: &[f64]) -> f64 {
        self.output_from(&self.firing(z))
    }

    /// Smallest and largest consequent bound: the hull that contains every output.
    pub fn consequent_hull(&self) -> (f64, f64) {
        self.consequents
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| {
                (lo.min(c.lower).min(c.upper), hi.max(c.upper).max(c.lower))
            })
    }

    /// Adds `step * weight` to every consequent bound (one gradient step along `firing`), then
    /// clamps every bound into `[min, max]` and restores `lower <= upper` (a violated pair is
    /// replaced by its mean). This projection is what keeps `k_hat` away from zero.
    pub fn apply_step(&mut self, firing: &Firing, step: f64, min: f64, max: f64) {
        for (c, (wu, wl)) in self
            .consequents
            .iter_mut()
            .zip(firing.upper.iter().zip(&firing.lower))
        {
            c.upper = (c.upper + step * wu).clamp(min, max);
            c.lower = (c.lower + step * wl).clamp(min, max);
            if c.lower > c.upper {
                let m = 0.5 * (c.lower + c.upper);
                c.lower = m;
                c.upper = m;
            }
        }
    }
}

/// Squared norm of a firing's weights, `|w_upper|^2 + |w_lower|^2`.
pub fn firing_norm_sq(f: &Firing) -> f64 {
    f.upper.iter().chain(&f.lower).map(|w| w * w).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn table1_levels() -> Vec<Level> {
        vec![
            Level {
                r_lower: 0.2,
                r_upper: 0.7,
            },
            Level {
                r_lower: 0.3,
                r_upper: 0.8,
            },
            Level {
                r_lower: 0.4,
                r_upper: 0.9,
            },
        ]
    }

    fn shape(kind: FuzzyKind, width: f64) -> FuzzyShape {
        FuzzyShape::for_kind(
            kind,
            2,
            vec![-1.0, 0.0, 1.0],
            width,
            width,
            &table1_levels(),
        )
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn rule_firing_and_type_reduction_by_hand() {
        // Two inputs, two sets each: rule f = 2 j_0 + j_1 (first input slowest).
        let (mu_u, mu_l) = ([1.0, 0.5, 0.5, 0.25], [0.5, 0.25, 1.0, 0.0]);
        let (mut th_u, mut th_l) = ([0.0; 4], [0.0; 4]);
        let total = rule_firing(&mu_u, &mu_l, 2, 2, &mut th_u, &mut th_l);
        assert_eq!(th_u, [0.5, 0.25, 0.25, 0.125]);
        assert_eq!(th_l, [0.5, 0.0, 0.25, 0.0]);
        assert_eq!(total, 1.875);
        // Eq. (27) at one cut, weighted r / r_total = 0.5 for eq. (26): with consequents
        // zu = [2, 4, 6, 8], zl = [1, 3, 5, 7] the cut's output is
        // b = (0.5*2 + 0.25*4 + 0.25*6 + 0.125*8 + 0.5*1 + 0.25*5) / 1.875 = 6.25 / 1.875.
        let (mut upper, mut lower) = ([0.0; 4], [0.0; 4]);
        type_reduce_cut(0.3, 0.6, total, &th_u, &th_l, &mut upper, &mut lower);
        let out: f64 = (0..4)
            .map(|f| upper[f] * [2.0, 4.0, 6.0, 8.0][f] + lower[f] * [1.0, 3.0, 5.0, 7.0][f])
            .sum();
        assert!((out - 0.5 * 6.25 / 1.875).abs() < 1e-15, "{out}");
    }

    #[test]
    fn membership_hand_computed() {
        // z = 0.25, centre 0, width 0.5: x = 0.5.
        // r = 0.5: upper = 1 - 0.5^(1/0.5) = 1 - 0.25 = 0.75; lower = 1 - 0.5^0.5 = 1 - 0.70711 = 0.29289.
        let (u, l) = membership(0.25, 0.0, 0.5, 0.5, 0.5);
        assert!(close(u, 0.75, 1e-12), "{u}");
        assert!(close(l, 1.0 - 0.5f64.sqrt(), 1e-12), "{l}");
        // Left side uses the left width: z = -0.3, centre 0, left width 0.6, right 0.1: x = 0.5.
        let (u, l) = membership(-0.3, 0.0, 0.6, 0.1, 0.5);
        assert!(close(u, 0.75, 1e-12) && close(l, 1.0 - 0.5f64.sqrt(), 1e-12));
        // r = 1 (Type-1): triangular, upper = lower = 1 - x. z = 0.8, centre 1, width 1: x = 0.2 -> 0.8.
        let (u, l) = membership(0.8, 1.0, 1.0, 1.0, 1.0);
        assert!(close(u, 0.8, 1e-12) && close(l, 0.8, 1e-12));
        // r = 0.2, x = 0.5: upper = 1 - 0.5^5 = 0.96875; lower = 1 - 0.5^0.2 = 1 - 0.870551 = 0.129449.
        let (u, l) = membership(0.5, 0.0, 1.0, 1.0, 0.2);
        assert!(close(u, 0.96875, 1e-12));
        assert!(close(l, 0.129449436703876, 1e-12), "{l}");
        // At the centre both are 1; at and beyond the width both are 0 (boundary as printed:
        // the right edge c + Delta belongs to the set, where x = 1 gives 0 anyway).
        assert_eq!(membership(0.0, 0.0, 0.5, 0.5, 0.3), (1.0, 1.0));
        assert_eq!(membership(0.5, 0.0, 0.5, 0.5, 0.3), (0.0, 0.0));
        assert_eq!(membership(-0.7, 0.0, 0.5, 0.5, 0.3), (0.0, 0.0));
    }

    /// A whole 2-input, 9-rule, 3-level output by hand.
    ///
    /// Input z = (0.5, 0), width 1, centres (-1, 0, 1). Input 1 fires the sets at 0 and 1 with
    /// x = 0.5 each (the set at -1 has x = 1.5 -> 0); input 2 fires only the set at 0 with x = 0
    /// (membership 1; the sets at +-1 have x = 1 -> 0). So rules (0,0) [index 4] and (1,0)
    /// [index 7] fire, with identical strengths at every cut: upper m_u(r) = 1 - 0.5^(1/r),
    /// lower m_l(r) = 1 - 0.5^r. In eqs. (27)-(28) the two rules share the weight equally:
    /// b(r) = [m_u (zu4 + zu7) + m_l (zl4 + zl7)] / [2 (m_u + m_l)].
    /// With consequents zl4 = 1, zu4 = 3, zl7 = 5, zu7 = 9: zu4 + zu7 = 12, zl4 + zl7 = 6, so
    /// b(r) = (12 m_u + 6 m_l) / (2 (m_u + m_l)) = 3 + 3 m_u / (m_u + m_l).
    /// Cuts and weights r (sum 3.3):
    ///   r=0.2: m_u = 1 - 0.5^5       = 0.9687500, m_l = 1 - 0.5^0.2 = 0.1294494; b = 5.646377
    ///   r=0.7: m_u = 1 - 0.5^(1/0.7) = 0.6285014, m_l = 1 - 0.5^0.7 = 0.3844278; b = 4.861437
    ///   r=0.3: m_u = 1 - 0.5^(1/0.3) = 0.9007874, m_l = 1 - 0.5^0.3 = 0.1877476; b = 5.482568
    ///   r=0.8: m_u = 1 - 0.5^1.25    = 0.5795518, m_l = 1 - 0.5^0.8 = 0.4256508; b = 4.729657
    ///   r=0.4: m_u = 1 - 0.5^2.5     = 0.8232233, m_l = 1 - 0.5^0.4 = 0.2421417; b = 5.318144
    ///   r=0.9: m_u = 1 - 0.5^(1/0.9) = 0.5370626, m_l = 1 - 0.5^0.9 = 0.4641133; b = 4.609296
    /// b = (0.2*5.646377 + 0.7*4.861437 + 0.3*5.482568 + 0.8*4.729657 + 0.4*5.318144 + 0.9*4.609296) / 3.3
    ///   = (1.129275 + 3.403006 + 1.644770 + 3.783726 + 2.127258 + 4.148366) / 3.3 = 16.236401 / 3.3 = 4.920122
    #[test]
    fn t3_output_hand_computed() {
        let mut fls = FuzzySystem::constant(shape(FuzzyKind::T3, 1.0), 0.0, 0.0);
        assert_eq!(fls.shape().rules(), 9);
        fls.consequents_mut()[4] = Consequent {
            lower: 1.0,
            upper: 3.0,
        };
        fls.consequents_mut()[7] = Consequent {
            lower: 5.0,
            upper: 9.0,
        };
        let firing = fls.firing(&[0.5, 0.0]);
        assert!(!firing.fallback);
        let fired: Vec<usize> = (0..9).filter(|&f| firing.upper[f] > 0.0).collect();
        assert_eq!(fired, vec![4, 7]);
        let y = fls.eval(&[0.5, 0.0]);
        assert!(close(y, 4.920122, 1e-6), "{y}");
    }

    #[test]
    fn zero_firing_uses_nearest_rule() {
        // Width 0.5 (Table 1): at z1 = 0.5 the sets at 0 and 1 both have x = 1 -> no rule fires.
        let mut fls = FuzzySystem::constant(shape(FuzzyKind::T3, 0.5), 0.0, 0.0);
        // Nearest centre to 0.5: tie between 0 and 1; min_by keeps the first (0). Input 2 = 0 -> set 1.
        // Rule (1, 1) = index 4.
        fls.consequents_mut()[4] = Consequent {
            lower: 2.0,
            upper: 4.0,
        };
        let firing = fls.firing(&[0.5, 0.0]);
        assert!(firing.fallback);
        assert_eq!(fls.output_from(&firing), 3.0);
    }

    #[test]
    fn t1_is_triangular_and_crisp() {
        // Type-1, width 1, z = (0.25, 0): rules 4 (centre 0,0) and 7 (centre 1,0) fire with
        // 0.75 and 0.25; output = 0.75*c4 + 0.25*c7.
        let mut fls = FuzzySystem::constant(shape(FuzzyKind::T1, 1.0), 0.0, 0.0);
        fls.consequents_mut()[4] = Consequent {
            lower: 2.0,
            upper: 2.0,
        };
        fls.consequents_mut()[7] = Consequent {
            lower: 6.0,
            upper: 6.0,
        };
        assert!(close(
            fls.eval(&[0.25, 0.0]),
            0.75 * 2.0 + 0.25 * 6.0,
            1e-12
        ));
    }

    fn random_system(kind: FuzzyKind, seed: &[f64]) -> FuzzySystem {
        let mut fls = FuzzySystem::constant(shape(kind, 1.0), 0.0, 0.0);
        for (c, s) in fls.consequents_mut().iter_mut().zip(seed.chunks(2)) {
            c.lower = s[0].min(s[1]);
            c.upper = s[0].max(s[1]);
        }
        fls
    }

    proptest! {
        #[test]
        fn lower_never_exceeds_upper(z in -3.0f64..3.0, c in -1.0f64..1.0, wl in 0.05f64..2.0, wr in 0.05f64..2.0, r in 0.01f64..1.0) {
            let (u, l) = membership(z, c, wl, wr, r);
            prop_assert!(l <= u);
            prop_assert!((0.0..=1.0).contains(&l) && (0.0..=1.0).contains(&u));
        }

        #[test]
        fn output_in_hull_and_finite(
            z1 in prop::num::f64::ANY, z2 in prop::num::f64::ANY,
            seed in prop::collection::vec(-10.0f64..10.0, 18),
            width in 0.3f64..2.0,
        ) {
            for kind in [FuzzyKind::T1, FuzzyKind::T2, FuzzyKind::T3] {
                let mut fls = random_system(kind, &seed);
                fls.shape.width_left = width;
                fls.shape.width_right = width;
                let y = fls.eval(&[z1, z2]);
                let (lo, hi) = fls.consequent_hull();
                prop_assert!(y.is_finite());
                prop_assert!(y >= lo - 1e-9 && y <= hi + 1e-9, "{} not in [{}, {}]", y, lo, hi);
                let f = fls.firing(&[z1, z2]);
                let total: f64 = f.upper.iter().chain(&f.lower).sum();
                prop_assert!((total - 1.0).abs() < 1e-9);
            }
        }

        #[test]
        fn finite_far_outside_universe(z1 in -1e300f64..1e300, z2 in -1e300f64..1e300, seed in prop::collection::vec(-10.0f64..10.0, 18)) {
            let fls = random_system(FuzzyKind::T3, &seed);
            prop_assert!(fls.eval(&[z1, z2]).is_finite());
        }

        #[test]
        fn one_level_t3_equals_t2(z1 in -2.0f64..2.0, z2 in -2.0f64..2.0, seed in prop::collection::vec(-10.0f64..10.0, 18)) {
            let t2 = random_system(FuzzyKind::T2, &seed);
            let level = table1_levels()[0];
            // A T3 system with the T2 level repeated three times: eq. (26) must average three
            // identical per-level outputs back to the T2 output.
            let mut t3 = t2.clone();
            t3.shape.levels = vec![level; 3];
            let a = t2.eval(&[z1, z2]);
            let b = t3.eval(&[z1, z2]);
            prop_assert!((a - b).abs() <= 1e-12 * (1.0 + a.abs()));
            // And a one-level T3 built through for_kind equals T2 exactly.
            let mut t3_one = t2.clone();
            t3_one.shape = FuzzyShape::for_kind(FuzzyKind::T3, 2, vec![-1.0, 0.0, 1.0], 1.0, 1.0, &[level]);
            prop_assert_eq!(t3_one.eval(&[z1, z2]), a);
        }
    }
}
