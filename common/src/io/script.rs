//! Attack scripts: TOML files of `[[event]]` tables, read against the catalogue of kinds.
//!
//! ```toml
//! [[event]]
//! kind = "sensor_bias"   # one of KINDS
//! robot = 2              # 1-based, as in the paper
//! from = "8s"            # a time with unit ("8s", "250ms") or a step number (160)
//! to = "12s"             # optional: open-ended without it
//! bias = [2.0, 0.0]
//! ```
//!
//! [`CATALOGUE`] is the one place a kind is declared: its name and how its model
//! ([`crate::security::attack`]) is built from the event's fields. Each builder asks for the
//! fields it needs, and the asking checks them; a field no builder asked for is an error. Every
//! error names the event, the field and the line.

use thiserror::Error;

use crate::io::source::{self, SourceError};

use crate::io::tomlspan::{line_of, Seg};
use crate::math::graph::Graph;
use crate::security::attack::{
    Attack, AttackEvent, AttackScript, MessageAttack, PlantAttack, Window, MAX_LAG,
};
use crate::RobotId;

/// Errors loading a script.
#[derive(Debug, Error)]
pub enum AttackError {
    /// The file could not be read, or is not TOML of the right shape.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// A value that parses but is not valid.
    #[error("{origin}{}: event[{event}].{field}: {reason}", .line.map(|l| format!(":{l}")).unwrap_or_default())]
    Invalid {
        /// File name.
        origin: String,
        /// Line, when known.
        line: Option<usize>,
        /// 0-based event index.
        event: usize,
        /// Field name.
        field: String,
        /// What is wrong.
        reason: String,
    },
}

/// A field of an event and what is wrong with it.
type FieldError = (String, String);

/// How a kind's model is built from its event's fields.
pub type Build = fn(&mut Fields<'_>) -> Result<Attack, FieldError>;

fn plant(a: PlantAttack) -> Result<Attack, FieldError> {
    Ok(Attack::Plant(a))
}

fn message(a: MessageAttack) -> Result<Attack, FieldError> {
    Ok(Attack::Message(a))
}

/// Every kind a script can name, and how it is built: the one place a new kind is declared.
/// Message kinds (`Attack::Message`) also take `receiver`, one edge instead of every out-edge.
pub const CATALOGUE: [(&str, Build); 17] = [
    ("sensor_bias", |f| {
        plant(PlantAttack::SensorBias {
            bias: f.pair("bias")?,
        })
    }),
    ("sensor_ramp", |f| {
        plant(PlantAttack::SensorRamp {
            slope: f.pair("slope")?,
        })
    }),
    ("sensor_scale", |f| {
        plant(PlantAttack::SensorScale {
            factor: f.finite("factor")?,
        })
    }),
    ("sensor_noise", |f| {
        plant(PlantAttack::SensorNoise {
            std: f.pair("std")?,
            seed: f.seed()?,
        })
    }),
    ("sensor_dos", |f| {
        let probability = f.probability("probability")?;
        plant(PlantAttack::SensorDos {
            probability,
            seed: f.seed()?,
        })
    }),
    ("actuator_bias", |f| {
        plant(PlantAttack::ActuatorBias {
            bias: f.finite("bias")?,
        })
    }),
    ("actuator_sine", |f| {
        let amplitude = f.finite("amplitude")?;
        plant(PlantAttack::ActuatorSine {
            amplitude,
            freq_rad_s: f.finite("freq_rad_s")?,
        })
    }),
    ("actuator_noise", |f| {
        plant(PlantAttack::ActuatorNoise {
            std: f.finite("std")?,
            seed: f.seed()?,
        })
    }),
    ("link_dos", |f| {
        let probability = f.probability("probability")?;
        message(MessageAttack::LinkDos {
            probability,
            seed: f.seed()?,
        })
    }),
    ("spoof", |f| {
        message(MessageAttack::Spoof {
            state: f.pair("state")?,
        })
    }),
    // The outsider can only replay what it has seen: samples of steps before this one.
    ("replay", |f| {
        message(MessageAttack::Replay { lag: f.lag(2)? })
    }),
    ("insider_offset", |f| {
        message(MessageAttack::InsiderOffset {
            offset: f.pair("offset")?,
        })
    }),
    ("insider_random", |f| {
        message(MessageAttack::InsiderRandom {
            std: f.pair("std")?,
            seed: f.seed()?,
        })
    }),
    ("insider_replay", |f| {
        message(MessageAttack::InsiderReplay { lag: f.lag(1)? })
    }),
    ("insider_nan", |_| message(MessageAttack::InsiderNan)),
    ("insider_inf", |_| message(MessageAttack::InsiderInf)),
    ("insider_equivocate", |f| {
        message(MessageAttack::InsiderEquivocate {
            offset: f.pair("offset")?,
        })
    }),
];

/// The kinds a script can name, in the catalogue's order.
pub const KINDS: [&str; CATALOGUE.len()] = {
    let mut names = [""; CATALOGUE.len()];
    let mut i = 0;
    while i < CATALOGUE.len() {
        names[i] = CATALOGUE[i].0;
        i += 1;
    }
    names
};

/// The fields of one event as a builder sees them: each `get` checks the field and notes that
/// it was used.
#[derive(Debug)]
pub struct Fields<'a> {
    kind: &'a str,
    table: &'a toml::Table,
    used: Vec<&'static str>,
}

impl<'a> Fields<'a> {
    fn new(kind: &'a str, table: &'a toml::Table) -> Self {
        Self {
            kind,
            table,
            used: vec!["kind", "robot", "from", "to"],
        }
    }

    fn optional(&mut self, name: &'static str) -> Option<&'a toml::Value> {
        self.used.push(name);
        self.table.get(name)
    }

    fn required(&mut self, name: &'static str) -> Result<&'a toml::Value, FieldError> {
        let kind = self.kind;
        let given = self.table.keys().map(String::as_str);
        let typo = crate::io::suggest::closest(name, given)
            .filter(|k| !self.used.contains(k))
            .map_or(String::new(), |k| format!(" (`{k}` given: a typo?)"));
        self.optional(name)
            .ok_or_else(|| (name.into(), format!("`{kind}` needs `{name}`{typo}")))
    }

    /// A finite number (an integer is taken as a number).
    pub fn finite(&mut self, name: &'static str) -> Result<f64, FieldError> {
        let v = self.required(name)?;
        let x = number(v).ok_or_else(|| (name.to_string(), "expected a number".to_string()))?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err((name.into(), format!("must be finite, got {x}")))
        }
    }

    /// `[position, velocity]`: exactly two finite numbers.
    pub fn pair(&mut self, name: &'static str) -> Result<[f64; 2], FieldError> {
        let v = self.required(name)?;
        let p = v
            .as_array()
            .filter(|a| a.len() == 2)
            .and_then(|a| Some([number(&a[0])?, number(&a[1])?]))
            .ok_or_else(|| {
                (
                    name.to_string(),
                    "expected [position, velocity], two numbers".to_string(),
                )
            })?;
        if p.iter().all(|x| x.is_finite()) {
            Ok(p)
        } else {
            Err((
                name.into(),
                format!("must be finite, got [{}, {}]", p[0], p[1]),
            ))
        }
    }

    /// A probability in [0, 1].
    pub fn probability(&mut self, name: &'static str) -> Result<f64, FieldError> {
        let p = self.finite(name)?;
        if (0.0..=1.0).contains(&p) {
            Ok(p)
        } else {
            Err((name.into(), format!("must be in [0, 1], got {p}")))
        }
    }

    /// The random generator's seed (default 0).
    pub fn seed(&mut self) -> Result<u64, FieldError> {
        match self.optional("seed") {
            None => Ok(0),
            Some(v) => v
                .as_integer()
                .and_then(|s| u64::try_from(s).ok())
                .ok_or_else(|| ("seed".into(), "expected an integer >= 0".into())),
        }
    }

    /// A replay lag in steps, `min..=MAX_LAG`.
    pub fn lag(&mut self, min: u32) -> Result<u32, FieldError> {
        let v = self.required("lag")?;
        match v.as_integer() {
            Some(l) if l >= min as i64 && l <= MAX_LAG as i64 => Ok(l as u32),
            _ => Err((
                "lag".into(),
                format!("must be in {min}..={MAX_LAG} steps, got {v}"),
            )),
        }
    }

    /// The first field present that nothing asked for: almost certainly a mistake.
    fn unused(&self) -> Result<(), FieldError> {
        match self.table.keys().find(|k| !self.used.contains(&k.as_str())) {
            Some(k) => Err((
                k.clone(),
                format!(
                    "`{}` does not use `{k}`{}",
                    self.kind,
                    crate::io::suggest::did_you_mean(k, self.used.iter().copied())
                ),
            )),
            None => Ok(()),
        }
    }
}

fn number(v: &toml::Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

/// Parses a time as scripts and the one-shot attacker write it: a step number (`160`) or a time
/// with unit (`"8s"`, `"8.5 s"`, `"250ms"`), into a step for sample period `ts_s`.
pub fn parse_time(text: &str, ts_s: f64) -> Result<u64, String> {
    if let Ok(u) = text.trim().parse::<u64>() {
        return Ok(u);
    }
    let t = text.trim();
    let (num, scale) = if let Some(n) = t.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = t.strip_suffix('s') {
        (n, 1.0)
    } else {
        return Err(format!(
            "`{t}`: a time needs a unit (s or ms), or give a step number"
        ));
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("`{t}` is not a time"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("`{t}`: times must be >= 0"));
    }
    Ok((v * scale / ts_s).round() as u64)
}

/// A time field: a step number, or a string with a unit (a string of digits alone is refused:
/// it reads as a time without its unit).
fn time_field(v: &toml::Value, ts_s: f64) -> Result<u64, String> {
    match v {
        toml::Value::Integer(u) => u64::try_from(*u).map_err(|_| "steps must be >= 0".into()),
        toml::Value::String(t) if t.trim().parse::<u64>().is_ok() => Err(format!(
            "`{t}`: a time needs a unit (s or ms), or give a step number"
        )),
        toml::Value::String(t) => parse_time(t, ts_s),
        _ => Err("expected a step number or a time with unit (\"8s\", \"250ms\")".into()),
    }
}

/// What every event has, whatever its kind: its robot and its window.
fn robot_and_window(
    e: &toml::Table,
    robots: usize,
    ts_s: f64,
    steps: u64,
) -> Result<(RobotId, Window), FieldError> {
    let robot = match e.get("robot").map(|v| v.as_integer()) {
        Some(Some(r)) if r >= 1 && (r as usize) <= robots => RobotId::from_index(r as usize - 1),
        Some(Some(r)) => {
            return Err((
                "robot".into(),
                format!("robot {r} does not exist (1..={robots})"),
            ))
        }
        Some(None) => return Err(("robot".into(), "expected a robot number".into())),
        None => return Err(("robot".into(), "missing".into())),
    };
    let time = |name: &str| {
        e.get(name)
            .map(|v| time_field(v, ts_s))
            .transpose()
            .map_err(|r| (name.to_string(), r))
    };
    let from = time("from")?.unwrap_or(0);
    let to = time("to")?;
    if from >= steps {
        return Err((
            "from".into(),
            format!(
                "the window starts at step {from}, after the run's last step ({})",
                steps.saturating_sub(1)
            ),
        ));
    }
    if let Some(t) = to.filter(|&t| t <= from) {
        return Err((
            "to".into(),
            format!("the window ends (step {t}) before it starts (step {from})"),
        ));
    }
    Ok((robot, Window { from, to }))
}

/// A message attack's edge: `receiver` (an out-neighbour of `robot` on `graph`), or every
/// out-edge; the sender must send to someone.
fn receiver(
    f: &mut Fields<'_>,
    robot: RobotId,
    graph: &Graph,
) -> Result<Option<RobotId>, FieldError> {
    let sends_to_nobody = || {
        (
            "robot".to_string(),
            format!("robot {} sends to nobody in this graph", robot.number()),
        )
    };
    let Some(v) = f.optional("receiver") else {
        return if graph.out_neighbours(robot).is_empty() {
            Err(sends_to_nobody())
        } else {
            Ok(None)
        };
    };
    let r = v.as_integer().ok_or_else(|| {
        (
            "receiver".to_string(),
            "expected a robot number".to_string(),
        )
    })?;
    if r < 1 || r as usize > graph.robots() {
        return Err(("receiver".into(), format!("robot {r} does not exist")));
    }
    let to = RobotId::from_index(r as usize - 1);
    if !graph.hears(to, robot) {
        return Err((
            "receiver".into(),
            format!(
                "robot {r} does not hear robot {} (no such edge in the graph)",
                robot.number()
            ),
        ));
    }
    Ok(Some(to))
}

/// One event, checked: its kind from the catalogue, its robot, window and fields.
fn event(e: &toml::Table, graph: &Graph, ts_s: f64, steps: u64) -> Result<AttackEvent, FieldError> {
    let (robot, window) = robot_and_window(e, graph.robots(), ts_s, steps)?;
    let kind = match e.get("kind") {
        Some(toml::Value::String(k)) => k.as_str(),
        Some(_) => return Err(("kind".into(), "expected a kind's name".into())),
        None => return Err(("kind".into(), "missing".into())),
    };
    let Some((_, build)) = CATALOGUE.iter().find(|(name, _)| *name == kind) else {
        return Err((
            "kind".into(),
            format!(
                "unknown kind `{kind}`{}; one of {}",
                crate::io::suggest::did_you_mean(kind, KINDS.iter().copied()),
                KINDS.join(", ")
            ),
        ));
    };
    let mut fields = Fields::new(kind, e);
    let attack = build(&mut fields)?;
    let receiver = match attack {
        Attack::Message(_) => receiver(&mut fields, robot, graph)?,
        Attack::Plant(_) => None,
    };
    fields.unused()?;
    Ok(AttackEvent {
        robot,
        receiver,
        window,
        attack,
    })
}

/// The script as written: a list of tables.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScript {
    #[serde(default)]
    event: Vec<toml::Table>,
}

impl AttackScript {
    /// Reads and validates a script for a run of `steps` steps on `graph` with sample period
    /// `ts_s`.
    pub fn load(
        path: &std::path::Path,
        graph: &Graph,
        ts_s: f64,
        steps: u64,
    ) -> Result<Self, AttackError> {
        let src = source::read(path)?;
        Self::parse(&src, &path.display().to_string(), graph, ts_s, steps)
    }

    /// Parses and validates a script; `origin` names the source in errors. Every window must
    /// start before the run's last step (an event that can never act is a mistake, not a no-op).
    pub fn parse(
        src: &str,
        origin: &str,
        graph: &Graph,
        ts_s: f64,
        steps: u64,
    ) -> Result<Self, AttackError> {
        let raw: RawScript = source::parse_toml(src, origin)?;
        let events = raw
            .event
            .iter()
            .enumerate()
            .map(|(i, e)| {
                event(e, graph, ts_s, steps).map_err(|(field, reason)| AttackError::Invalid {
                    origin: origin.into(),
                    line: line_of(src, &[Seg::Key("event"), Seg::Index(i), Seg::Key(&field)]),
                    event: i,
                    field,
                    reason,
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { events })
    }
}

/// The example scripts of `attacks/`, built in as the paper scenario is (`launch run --attack
/// NAME` finds one by name from any directory): `(name, text)`, by name.
pub const BUNDLED: [(&str, &str); 19] = [
    (
        "actuator_bias",
        include_str!("../../../attacks/actuator_bias.toml"),
    ),
    (
        "actuator_noise",
        include_str!("../../../attacks/actuator_noise.toml"),
    ),
    (
        "actuator_sine",
        include_str!("../../../attacks/actuator_sine.toml"),
    ),
    (
        "actuator_sine_slow",
        include_str!("../../../attacks/actuator_sine_slow.toml"),
    ),
    ("combined", include_str!("../../../attacks/combined.toml")),
    (
        "insider_equivocate",
        include_str!("../../../attacks/insider_equivocate.toml"),
    ),
    (
        "insider_inf",
        include_str!("../../../attacks/insider_inf.toml"),
    ),
    (
        "insider_nan",
        include_str!("../../../attacks/insider_nan.toml"),
    ),
    (
        "insider_offset",
        include_str!("../../../attacks/insider_offset.toml"),
    ),
    (
        "insider_random",
        include_str!("../../../attacks/insider_random.toml"),
    ),
    (
        "insider_replay",
        include_str!("../../../attacks/insider_replay.toml"),
    ),
    ("link_dos", include_str!("../../../attacks/link_dos.toml")),
    ("replay", include_str!("../../../attacks/replay.toml")),
    (
        "sensor_bias",
        include_str!("../../../attacks/sensor_bias.toml"),
    ),
    (
        "sensor_dos",
        include_str!("../../../attacks/sensor_dos.toml"),
    ),
    (
        "sensor_noise",
        include_str!("../../../attacks/sensor_noise.toml"),
    ),
    (
        "sensor_ramp",
        include_str!("../../../attacks/sensor_ramp.toml"),
    ),
    (
        "sensor_scale",
        include_str!("../../../attacks/sensor_scale.toml"),
    ),
    ("spoof", include_str!("../../../attacks/spoof.toml")),
];

/// The bundled script called `name` (the file name without `.toml`).
pub fn bundled(name: &str) -> Option<&'static str> {
    BUNDLED
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::security::attack::{AttackPlan, PlantEffect};

    const TS: f64 = 0.05;
    /// The paper run's steps (20 s).
    const STEPS: u64 = 400;

    /// Every kind of the catalogue builds from a full set of fields, and its model carries the
    /// same name (the serde tag that `AttackEvent::kind` reads).
    #[test]
    fn the_catalogue_names_its_models() {
        let fields = |scalar: bool| {
            let one = if scalar { "1.0" } else { "[1.0, 0.5]" };
            format!(
                "bias = {one}\nslope = [1.0, 0.5]\nfactor = 2.0\nstd = {one}\nprobability = 0.5\n\
                 amplitude = 1.0\nfreq_rad_s = 2.0\nstate = [1.0, 0.5]\noffset = [1.0, 0.5]\nlag = 3\nseed = 4\n"
            )
        };
        for (name, build) in CATALOGUE {
            let built = [false, true].iter().find_map(|&scalar| {
                let table: toml::Table = toml::from_str(&fields(scalar)).unwrap();
                build(&mut Fields::new(name, &table)).ok()
            });
            let attack = built.unwrap_or_else(|| panic!("{name} does not build"));
            let e = AttackEvent {
                robot: RobotId(3),
                receiver: None,
                window: Window { from: 0, to: None },
                attack,
            };
            assert_eq!(e.kind(), name);
            // And the plan carries it out: within its first 20 steps it acts, and only on
            // its robot (the plant effects of the others stay neutral, every tampered or
            // forged sample names it as the sender).
            let script = AttackScript { events: vec![e] };
            let mut plan = AttackPlan::new(&script, &Graph::paper(), TS);
            let mut acted = false;
            for u in 0..20 {
                let a = plan.step(u);
                let neutral = PlantEffect::default();
                for (l, p) in a.plant.iter().enumerate() {
                    assert!(l == 3 || *p == neutral, "{name} acts on robot {l}");
                }
                assert!(
                    a.tamper.iter().all(|(from, _, _)| *from == RobotId(3)),
                    "{name}"
                );
                assert!(
                    a.forgeries.iter().all(|(from, _, _)| *from == RobotId(3)),
                    "{name}"
                );
                acted |= a.plant[3] != neutral || !a.tamper.is_empty() || !a.forgeries.is_empty();
            }
            assert!(acted, "{name} never acts");
        }
        assert_eq!(KINDS.len(), 17);
        assert_eq!(KINDS[0], "sensor_bias");
    }

    #[test]
    fn message_events_are_checked_against_the_graph() {
        let head = "[[event]]\nkind = \"insider_offset\"\noffset = [1.0, 0.0]\n";
        // Robot 2 does not hear robot 1 (robot 1 hears robots 2, 3 and 4).
        let (line, _, f, r) = invalid(&format!("{head}robot = 1\nreceiver = 2\n"));
        assert_eq!((line, f.as_str()), (Some(5), "receiver"));
        assert!(r.contains("does not hear"), "{r}");
        // Robot 1 sends to nobody in the paper's graph.
        let (_, _, f, r) = invalid(&format!("{head}robot = 1\n"));
        assert_eq!(f, "robot");
        assert!(r.contains("sends to nobody"), "{r}");
        let (_, _, f, r) = invalid("[[event]]\nkind = \"replay\"\nrobot = 4\nlag = 1\n");
        assert_eq!(f, "lag");
        assert!(r.contains("2..=100"), "{r}");
        let (_, _, f, _) = invalid(
            "[[event]]\nkind = \"spoof\"\nrobot = 4\nstate = [1.0, 0.0]\nbias = [1.0, 0.0]\n",
        );
        assert_eq!(f, "bias");
        let ok = AttackScript::parse(
            "[[event]]\nkind = \"insider_nan\"\nrobot = 4\nreceiver = 3\nfrom = \"1s\"\n",
            "ok.toml",
            &Graph::paper(),
            TS,
            STEPS,
        )
        .unwrap();
        assert_eq!(ok.events[0].receiver, Some(RobotId(2)));
        assert_eq!(ok.events[0].kind(), "insider_nan");
    }

    #[test]
    fn times_parse_as_steps_or_with_units() {
        assert_eq!(parse_time("160", TS), Ok(160));
        assert_eq!(parse_time("8s", TS), Ok(160));
        assert_eq!(parse_time("250ms", TS), Ok(5));
        assert!(
            parse_time("8", TS).is_ok()
                && parse_time("8 min", TS).is_err()
                && parse_time("-1s", TS).is_err()
        );
    }

    #[test]
    fn script_parses_times_in_seconds_and_steps() {
        let src = r#"
[[event]]
kind = "sensor_bias"
robot = 2
from = "8s"
to = "12s"
bias = [2.0, 0.0]

[[event]]
kind = "actuator_sine"
robot = 4
from = 100
amplitude = 40.0
freq_rad_s = 3.0

[[event]]
kind = "sensor_dos"
robot = 1
from = "250ms"
to = "1 s"
probability = 0.5
seed = 9
"#;
        let s = AttackScript::parse(src, "a.toml", &Graph::paper(), TS, STEPS).unwrap();
        assert_eq!(s.events.len(), 3);
        assert_eq!(s.events[0].robot, RobotId(1));
        assert_eq!(
            s.events[0].window,
            Window {
                from: 160,
                to: Some(240)
            }
        );
        assert_eq!(
            s.events[1].window,
            Window {
                from: 100,
                to: None
            }
        );
        assert_eq!(
            s.events[2].window,
            Window {
                from: 5,
                to: Some(20)
            }
        );
        assert_eq!(
            s.events[2].attack,
            Attack::Plant(PlantAttack::SensorDos {
                probability: 0.5,
                seed: 9
            })
        );
        assert_eq!(s.events.iter().filter(|e| e.robot == RobotId(3)).count(), 1);
    }

    fn invalid(src: &str) -> (Option<usize>, usize, String, String) {
        match AttackScript::parse(src, "bad.toml", &Graph::paper(), TS, STEPS) {
            Err(AttackError::Invalid {
                line,
                event,
                field,
                reason,
                ..
            }) => (line, event, field, reason),
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn malformed_scripts_name_event_field_and_line() {
        let head = "[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0, 0.0]\n";
        let (line, ev, f, r) = invalid(&format!(
            "{head}\n[[event]]\nkind = \"sensor_bias\"\nrobot = 7\nbias = [1.0, 0.0]\n"
        ));
        assert_eq!((line, ev, f.as_str()), (Some(8), 1, "robot"));
        assert!(r.contains("does not exist"), "{r}");
        let (line, _, f, r) = invalid("[[event]]\nkind = \"sensor_blas\"\nrobot = 1\n");
        assert_eq!((line, f.as_str()), (Some(2), "kind"));
        assert!(r.contains("sensor_bias"), "{r}");
        let (_, _, f, r) = invalid("[[event]]\nkind = \"sensor_bias\"\nrobot = 1\n");
        assert_eq!(f, "bias");
        assert!(r.contains("needs"), "{r}");
        let (line, _, f, _) =
            invalid("[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0]\n");
        assert_eq!((line, f.as_str()), (Some(4), "bias"));
        let (_, _, f, r) = invalid(
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0, 0.0]\nfactor = 2.0\n",
        );
        assert_eq!(f, "factor");
        assert!(r.contains("does not use"), "{r}");
        let (_, _, f, _) = invalid(
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0, 0.0]\nfrom = \"5\"\n",
        );
        assert_eq!(f, "from");
        let (_, _, f, _) =
            invalid("[[event]]\nkind = \"sensor_dos\"\nrobot = 1\nprobability = 1.5\n");
        assert_eq!(f, "probability");
        let (_, _, f, _) = invalid(
            "[[event]]\nkind = \"sensor_bias\"\nrobot = 1\nbias = [1.0, 0.0]\nfrom = 10\nto = 5\n",
        );
        assert_eq!(f, "to");
        let (_, _, f, _) = invalid("[[event]]\nkind = \"actuator_bias\"\nrobot = 1\nbias = nan\n");
        assert_eq!(f, "bias");
        // Pairs take exactly two finite numbers; a third is not dropped.
        for (kind, field, rest) in [
            ("sensor_ramp", "slope", "slope = [nan, 0.0]"),
            ("sensor_ramp", "slope", "slope = [inf, 0.0]"),
            ("sensor_ramp", "slope", "slope = [0.5, 0.0, 1.0]"),
            ("sensor_bias", "bias", "bias = [2.0, 0.0, 1.0]"),
            ("sensor_noise", "std", "std = [0.2]"),
        ] {
            let (line, _, f, r) = invalid(&format!(
                "[[event]]\nkind = \"{kind}\"\nrobot = 1\n{rest}\n"
            ));
            assert_eq!((line, f.as_str()), (Some(4), field), "{rest}: {r}");
        }
        for (kind, field, rest) in [
            ("spoof", "state", "state = [1.0, 0.0, 2.0]"),
            ("insider_offset", "offset", "offset = [1.5, -inf]"),
            ("insider_random", "std", "std = [1.0, 1.0, 1.0]"),
        ] {
            let (_, _, f, r) = invalid(&format!(
                "[[event]]\nkind = \"{kind}\"\nrobot = 4\n{rest}\n"
            ));
            assert_eq!(f, field, "{rest}: {r}");
        }
        // A window that starts after the run's end can never act.
        let (_, _, f, r) = invalid(&format!("{head}from = {STEPS}\n"));
        assert_eq!(f, "from");
        assert!(r.contains("after the run's last step (399)"), "{r}");
        assert!(AttackScript::parse(
            &format!("{head}from = {}\n", STEPS - 1),
            "ok.toml",
            &Graph::paper(),
            TS,
            STEPS
        )
        .is_ok());
        // A misspelt field is named with its line; bad syntax comes from toml with the line.
        let (line, _, f, r) = invalid(&format!("{head}bais = 1\n"));
        assert_eq!((line, f.as_str()), (Some(5), "bais"), "{r}");
        let e = AttackScript::parse("[[event]\n", "bad.toml", &Graph::paper(), TS, STEPS)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1"), "{e}");
    }

    #[test]
    fn every_example_script_is_bundled_as_it_is() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../attacks");
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter_map(|f| f.strip_suffix(".toml").map(str::to_string))
            .collect();
        files.sort();
        let names: Vec<&str> = BUNDLED.iter().map(|(n, _)| *n).collect();
        assert_eq!(names, files);
        for (name, text) in BUNDLED {
            let on_disk = std::fs::read_to_string(dir.join(format!("{name}.toml"))).unwrap();
            assert_eq!(text, on_disk, "{name}");
        }
        assert!(bundled("combined").is_some() && bundled("nothing").is_none());
    }
}
