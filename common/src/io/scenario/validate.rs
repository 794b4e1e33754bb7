//! Every value's check, section by section: the first failure, with the path of its field
//! (composed from the section's name) and what is wrong.

use std::fmt;

use super::{HostsSection, Scenario, Topology};
use crate::limits;
use crate::math::graph::GraphError;

/// A dotted field path with optional index, e.g. `fuzzy.levels[1]`.
#[derive(Debug, Clone)]
pub(super) struct Field {
    pub(super) keys: Vec<&'static str>,
    pub(super) index: Option<usize>,
}

impl Field {
    /// A top-level field (`name`).
    fn top(key: &'static str) -> Self {
        Self {
            keys: vec![key],
            index: None,
        }
    }
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.keys.join("."))?;
        if let Some(i) = self.index {
            write!(f, "[{i}]")?;
        }
        Ok(())
    }
}

/// A section of the file: its name starts the paths of its fields.
#[derive(Debug, Clone, Copy)]
pub(super) struct Section(pub(super) &'static str);

impl Section {
    /// The section's field `key`.
    pub(super) fn field(self, key: &'static str) -> Field {
        Field {
            keys: vec![self.0, key],
            index: None,
        }
    }

    /// Entry `i` of the section's list `key`.
    pub(super) fn item(self, key: &'static str, i: usize) -> Field {
        Field {
            index: Some(i),
            ..self.field(key)
        }
    }
}

pub(super) const RUN: Section = Section("run");
pub(super) const PLANT: Section = Section("plant");
pub(super) const GRAPH: Section = Section("graph");
pub(super) const DELAY: Section = Section("delay");
pub(super) const FUZZY: Section = Section("fuzzy");
pub(super) const CONTROL: Section = Section("control");
pub(super) const MPC: Section = Section("mpc");
pub(super) const SMC: Section = Section("smc");
pub(super) const RUNTIME: Section = Section("runtime");
pub(super) const SECURITY: Section = Section("security");
pub(super) const NOMINAL: Section = Section("nominal");
pub(super) const HOSTS: Section = Section("hosts");

/// The first failed check: the field and what is wrong.
pub(super) type Check = Result<(), (Field, String)>;

/// `Ok` if `ok`, else the field and the reason.
pub(super) fn ensure(ok: bool, f: Field, reason: impl Into<String>) -> Check {
    if ok {
        Ok(())
    } else {
        Err((f, reason.into()))
    }
}

fn positive(v: f64, f: Field) -> Check {
    ensure(
        v.is_finite() && v > 0.0,
        f,
        format!("must be a finite number > 0, got {v}"),
    )
}

fn finite(v: f64, f: Field) -> Check {
    ensure(v.is_finite(), f, format!("must be finite, got {v}"))
}

impl Scenario {
    /// Checks every value, section by section; the error names the field.
    pub(super) fn validate(&self) -> Check {
        self.validate_name_and_run()?;
        self.validate_plant()?;
        self.validate_graph()?;
        self.validate_fuzzy()?;
        self.validate_mpc()?;
        self.validate_smc()?;
        self.validate_security()?;
        self.validate_nominal()?;
        self.hosts.validate(self.robots())?;
        Ok(())
    }

    /// Checks `name` and `[run]`.
    fn validate_name_and_run(&self) -> Check {
        // The name becomes the run directory's name: it must not leave the run root.
        ensure(
            self.name.len() <= 64
                && !self.name.starts_with('.')
                && self
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
            Field::top("name"),
            format!(
                "{:?}: at most 64 letters, digits, '-', '_' or '.', not starting with '.' \
                 (it names the run directory)",
                self.name
            ),
        )?;
        let r = &self.run;
        // A real-time run ticks every Ts of wall clock: it must be a duration.
        limits::positive_seconds(r.ts_s).map_err(|e| (RUN.field("ts_s"), e))?;
        positive(r.duration_s, RUN.field("duration_s"))?;
        limits::steps(r.duration_s, r.ts_s).map_err(|e| (RUN.field("duration_s"), e))?;
        ensure(
            !r.initial_states.is_empty(),
            RUN.field("initial_states"),
            "at least one robot is needed",
        )?;
        ensure(
            r.initial_states.len() <= limits::MAX_ROBOTS,
            RUN.field("initial_states"),
            format!("at most {} robots", limits::MAX_ROBOTS),
        )?;
        for (i, s) in r.initial_states.iter().enumerate() {
            ensure(
                s.iter().all(|v| v.is_finite()),
                RUN.item("initial_states", i),
                "must be finite",
            )?;
        }
        Ok(())
    }

    /// Checks `[plant]`.
    fn validate_plant(&self) -> Check {
        let p = &self.plant;
        for (v, name) in [
            (p.cubic, "cubic"),
            (p.stiffness, "stiffness"),
            (p.damping, "damping"),
            (p.delayed_position, "delayed_position"),
            (p.delayed_position_sq, "delayed_position_sq"),
            (p.delayed_velocity, "delayed_velocity"),
            (p.forcing_amplitude, "forcing_amplitude"),
            (p.forcing_freq_rad_s, "forcing_freq_rad_s"),
        ] {
            finite(v, PLANT.field(name))?;
        }
        positive(p.k_true, PLANT.field("k_true"))?;
        for (k, v) in p.sensor_noise.iter().enumerate() {
            ensure(
                v.is_finite() && *v >= 0.0,
                PLANT.item("sensor_noise", k),
                "must be finite and >= 0",
            )?;
        }
        positive(p.v_limit, PLANT.field("v_limit"))?;
        Ok(())
    }

    /// Checks `[graph]` and `[delay]`.
    fn validate_graph(&self) -> Check {
        // Checked whatever the topology: a value given is a value meant.
        limits::probability(self.graph.p).map_err(|e| (GRAPH.field("p"), e))?;
        let w = self.robots();
        if self.graph.topology == Topology::Custom {
            let adj = &self.graph.adjacency;
            ensure(
                adj.len() == w,
                GRAPH.field("adjacency"),
                format!(
                    "has {} rows but there are {w} robots (run.initial_states)",
                    adj.len()
                ),
            )?;
        }
        self.graph().map_err(|e| {
            let f = match e {
                GraphError::NotSquare { row, .. } | GraphError::NotBinary { row, .. } => {
                    GRAPH.item("adjacency", row)
                }
                GraphError::SelfLoop(row) => GRAPH.item("adjacency", row),
                GraphError::TooSmall { .. } | GraphError::Parameter { .. } => {
                    GRAPH.field("topology")
                }
                GraphError::Empty => GRAPH.field("adjacency"),
            };
            (f, e.to_string())
        })?;

        let d = self.delay.samples;
        ensure(
            (1..=10_000).contains(&d),
            DELAY.field("samples"),
            format!("must be in 1..=10000, got {d}"),
        )?;
        Ok(())
    }

    /// Checks `[fuzzy]`.
    fn validate_fuzzy(&self) -> Check {
        let f = &self.fuzzy;
        ensure(
            f.centres.len() >= 2,
            FUZZY.field("centres"),
            "at least two sets are needed",
        )?;
        ensure(
            f.centres.len() <= 7,
            FUZZY.field("centres"),
            "at most 7 sets per input",
        )?;
        ensure(
            f.centres.iter().all(|c| c.is_finite()),
            FUZZY.field("centres"),
            "must be finite",
        )?;
        ensure(
            f.centres.windows(2).all(|w| w[0] < w[1]),
            FUZZY.field("centres"),
            "must be strictly increasing",
        )?;
        positive(f.width_left, FUZZY.field("width_left"))?;
        positive(f.width_right, FUZZY.field("width_right"))?;
        ensure(
            !f.levels.is_empty(),
            FUZZY.field("levels"),
            "at least one level is needed",
        )?;
        for (i, l) in f.levels.iter().enumerate() {
            ensure(
                l[0] > 0.0 && l[1] <= 1.0,
                FUZZY.item("levels", i),
                format!("exponents must satisfy 0 < r_lower and r_upper <= 1, got {l:?}"),
            )?;
            ensure(
                l[0] < l[1],
                FUZZY.item("levels", i),
                format!("r_lower ({}) must be < r_upper ({})", l[0], l[1]),
            )?;
        }
        for (i, s) in f.input_scale.iter().enumerate() {
            positive(*s, FUZZY.item("input_scale", i))?;
        }
        ensure(
            f.rate > 0.0 && f.rate < 2.0,
            FUZZY.field("rate"),
            format!("must be in (0, 2), got {}", f.rate),
        )?;
        ensure(
            f.k_weight.is_finite() && f.k_weight >= 0.0,
            FUZZY.field("k_weight"),
            "must be finite and >= 0",
        )?;
        positive(f.k_min_ts, FUZZY.field("k_min_ts"))?;
        ensure(
            f.k_min_ts <= f.k_init_ts && f.k_init_ts <= f.k_max_ts && f.k_max_ts.is_finite(),
            FUZZY.field("k_init_ts"),
            format!(
                "need k_min_ts <= k_init_ts <= k_max_ts, got {} {} {}",
                f.k_min_ts, f.k_init_ts, f.k_max_ts
            ),
        )?;
        positive(f.h_bound, FUZZY.field("h_bound"))?;
        ensure(
            f.spread.is_finite() && f.spread >= 0.0,
            FUZZY.field("spread"),
            "must be finite and >= 0",
        )?;
        Ok(())
    }

    /// Checks `control.eta` and `[mpc]`.
    fn validate_mpc(&self) -> Check {
        // Beyond these bounds Theorem 5.1's matrices lose the precision its solvers need (at
        // |eta| = 1e6, or v_max = 5e-324, no controller can be built; 1e3 and 1e-6 still run,
        // on the fallback gain).
        for (i, e) in self.control.eta.iter().enumerate() {
            ensure(
                e.abs() <= 1e3,
                CONTROL.item("eta", i),
                format!("must be in [-1000, 1000], got {e}"),
            )?;
        }

        let w = self.robots();
        let m = &self.mpc;
        for (i, v) in m.y_d.iter().enumerate() {
            positive(*v, MPC.item("y_d", i))?;
        }
        positive(m.y_v, MPC.field("y_v"))?;
        for (i, v) in m.disturbance.iter().enumerate() {
            ensure(
                v.is_finite() && (1e-12..=1e8).contains(v),
                MPC.item("disturbance", i),
                format!("must be in [1e-12, 1e8], got {v}"),
            )?;
        }
        ensure(
            (1e-6..=1e8).contains(&m.v_max),
            MPC.field("v_max"),
            format!("must be in [1e-6, 1e8], got {}", m.v_max),
        )?;
        ensure(
            m.x_e.len() == w,
            MPC.field("x_e"),
            format!(
                "has {} entries but there are {w} robots (run.initial_states)",
                m.x_e.len()
            ),
        )?;
        for (i, x) in m.x_e.iter().enumerate() {
            ensure(
                x.is_finite() && *x >= 0.0,
                MPC.item("x_e", i),
                format!("must be finite and >= 0, got {x}"),
            )?;
        }
        ensure(
            !m.gamma_scales.is_empty(),
            MPC.field("gamma_scales"),
            "at least one vertex is needed",
        )?;
        for (i, g) in m.gamma_scales.iter().enumerate() {
            positive(*g, MPC.item("gamma_scales", i))?;
        }
        ensure(
            !m.alpha_e_scales.is_empty(),
            MPC.field("alpha_e_scales"),
            "at least one vertex is needed",
        )?;
        for (i, a) in m.alpha_e_scales.iter().enumerate() {
            ensure(
                a.is_finite() && *a >= 0.0,
                MPC.item("alpha_e_scales", i),
                "must be finite and >= 0",
            )?;
        }
        ensure(
            m.gamma_scales.len() * m.alpha_e_scales.len() <= 64,
            MPC.field("gamma_scales"),
            "at most 64 polytope vertices",
        )?;
        ensure(
            m.margin.is_finite() && m.margin >= 0.0,
            MPC.field("margin"),
            "must be finite and >= 0",
        )?;
        if let Some(h) = m.history {
            ensure(h <= 10_000, MPC.field("history"), "at most 10000")?;
        }
        self.validate_resolve()
    }

    /// Checks the re-solve policies' fields of `[mpc]` (triggered and offline).
    fn validate_resolve(&self) -> Check {
        let m = &self.mpc;
        ensure(
            m.shrink > 0.0 && m.shrink < 1.0,
            MPC.field("shrink"),
            format!("must be in (0, 1), got {}", m.shrink),
        )?;
        ensure(m.max_age >= 1, MPC.field("max_age"), "must be >= 1")?;
        ensure(m.retry_every >= 1, MPC.field("retry_every"), "must be >= 1")?;
        ensure(
            (1..=1000).contains(&m.offline_levels),
            MPC.field("offline_levels"),
            format!("must be in 1..=1000, got {}", m.offline_levels),
        )?;
        ensure(
            m.offline_ratio > 0.0 && m.offline_ratio < 1.0,
            MPC.field("offline_ratio"),
            format!("must be in (0, 1), got {}", m.offline_ratio),
        )?;
        ensure(
            m.offline_outer.is_finite() && m.offline_outer > 0.0,
            MPC.field("offline_outer"),
            format!("must be finite and > 0, got {}", m.offline_outer),
        )?;
        Ok(())
    }

    /// Checks `[smc]` and `[runtime]`.
    fn validate_smc(&self) -> Check {
        let r = &self.run;
        let s = &self.smc;
        positive(s.slope, SMC.field("slope"))?;
        ensure(
            s.reaching_rate >= 0.0 && s.reaching_rate * r.ts_s < 1.0,
            SMC.field("reaching_rate"),
            format!(
                "need 0 <= reaching_rate * ts_s < 1, got {}",
                s.reaching_rate * r.ts_s
            ),
        )?;
        ensure(
            s.switching_gain.is_finite() && s.switching_gain >= 0.0,
            SMC.field("switching_gain"),
            "must be >= 0",
        )?;
        positive(s.boundary, SMC.field("boundary"))?;

        let rt = &self.runtime;
        limits::positive_seconds(rt.step_deadline_s)
            .map_err(|e| (RUNTIME.field("step_deadline_s"), e))?;
        limits::positive_seconds(rt.join_timeout_s)
            .map_err(|e| (RUNTIME.field("join_timeout_s"), e))?;
        Ok(())
    }

    /// Checks `[security]` (and the initial states against its state bound).
    fn validate_security(&self) -> Check {
        let r = &self.run;
        let sec = &self.security;
        for i in 0..2 {
            positive(sec.state_bound[i], SECURITY.item("state_bound", i))?;
            positive(sec.rate_bound[i], SECURITY.item("rate_bound", i))?;
        }
        // The state bound is physical (whether or not the plausibility test uses it): a robot
        // cannot start beyond it, and states near f64's range would overflow the records.
        for (i, a) in r.initial_states.iter().enumerate() {
            ensure(
                a[0].abs() <= sec.state_bound[0] && a[1].abs() <= sec.state_bound[1],
                RUN.item("initial_states", i),
                format!(
                    "[{}, {}] is beyond security.state_bound [{}, {}]",
                    a[0], a[1], sec.state_bound[0], sec.state_bound[1]
                ),
            )?;
        }
        positive(sec.kinematic_tol, SECURITY.field("kinematic_tol"))?;
        positive(sec.velocity_tol, SECURITY.field("velocity_tol"))?;
        ensure(
            sec.invariant_factor.is_finite() && sec.invariant_factor >= 0.0,
            SECURITY.field("invariant_factor"),
            "must be finite and >= 0 (0 switches the test off)",
        )?;
        ensure(
            sec.warmup_s.is_finite() && sec.warmup_s >= 0.0,
            SECURITY.field("warmup_s"),
            "must be finite and >= 0",
        )?;
        ensure(
            sec.predict_max <= 10_000,
            SECURITY.field("predict_max"),
            "at most 10000 steps",
        )?;
        ensure(
            sec.reconstruct_max <= 10_000,
            SECURITY.field("reconstruct_max"),
            "at most 10000 steps",
        )?;
        if sec.resilient {
            ensure(sec.trim >= 1, SECURITY.field("trim"), "must be >= 1")?;
            ensure(
                sec.trim <= 64,
                SECURITY.field("trim"),
                "at most 64 (W-MSR trims 2F neighbours)",
            )?;
        }
        if sec.resilient && sec.require_robust {
            if let Ok(g) = self.graph() {
                if let Err(why) = g.resilience_check(sec.trim) {
                    return Err((SECURITY.field("resilient"), why));
                }
            }
        }
        Ok(())
    }

    /// Checks `[nominal]` (and, with `control.certify_gain`, the polytope against its tolerance).
    fn validate_nominal(&self) -> Check {
        let n = &self.nominal;
        finite(n.stiffness, NOMINAL.field("stiffness"))?;
        finite(n.damping, NOMINAL.field("damping"))?;
        positive(n.input_gain, NOMINAL.field("input_gain"))?;
        ensure(
            (0.0..1.0).contains(&n.input_gain_tolerance),
            NOMINAL.field("input_gain_tolerance"),
            "must be in [0, 1)",
        )?;
        if self.control.certify_gain {
            let (lo, hi) = self.certified_gain_range();
            let (g_lo, g_hi) = self.gamma_range();
            ensure(
                lo <= hi,
                MPC.field("gamma_scales"),
                format!(
                    "control.certify_gain: the polytope [{g_lo}, {g_hi}] cannot hold an input gain \
                     known to +-{:.0}% (it needs max/min >= (1 + tol)/(1 - tol))",
                    100.0 * n.input_gain_tolerance
                ),
            )?;
        }
        Ok(())
    }
}

impl HostsSection {
    /// Checks the groups against `robots` robots: each robot once, no empty host but host 0.
    pub(super) fn validate(&self, robots: usize) -> Check {
        let mut seen = vec![false; robots];
        for (k, g) in self.groups.iter().enumerate() {
            ensure(
                k == 0 || !g.is_empty(),
                HOSTS.item("groups", k),
                "a host other than the coordinator's (0) needs robots",
            )?;
            for &r in g {
                ensure(
                    (1..=robots).contains(&r),
                    HOSTS.item("groups", k),
                    format!("robot {r} is not in 1..={robots}"),
                )?;
                ensure(
                    !std::mem::replace(&mut seen[r - 1], true),
                    HOSTS.item("groups", k),
                    format!("robot {r} is in two groups"),
                )?;
            }
        }
        if let Some(r) = seen.iter().position(|s| !s) {
            ensure(
                self.groups.is_empty(),
                HOSTS.field("groups"),
                format!("robot {} is in no group", r + 1),
            )?;
        }
        Ok(())
    }
}
