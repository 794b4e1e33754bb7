//! A scenario's numbers as data: every float field by its place, and the `--set` argument that
//! gives it another value. What the property tests of the validation walk (every float field
//! fed NaN, the infinities, zero, a negative, 1e300 and 5e-324), and what a sweep over fields
//! needs.

use crate::io::scenario::Scenario;

/// The values that break programs, which the property tests feed every float field: NaN, the
/// infinities, zero, a negative, a number near the top of `f64` and the smallest subnormal.
pub const HOSTILE: [f64; 7] = [
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -1.0,
    1e300,
    5e-324,
];

/// One float of a scenario: the field it is in (`run.initial_states`), its place inside that
/// field's value (`[0, 1]`: first robot, velocity) and its value.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatField {
    /// The field's dotted key, as `--set` takes it.
    pub key: String,
    /// Indices into the field's (nested) array; empty for a plain number.
    pub index: Vec<usize>,
    /// The value in the scenario.
    pub value: f64,
}

impl FloatField {
    /// The float's full name, as validation errors write it: `run.initial_states[0][1]`.
    pub fn name(&self) -> String {
        let mut s = self.key.clone();
        for i in &self.index {
            s.push_str(&format!("[{i}]"));
        }
        s
    }

    /// The `--set KEY=VALUE` argument that gives this float the value `v` in `s` (the whole
    /// field is written, with only this number changed).
    pub fn set(&self, s: &Scenario, v: f64) -> String {
        let mut value = field_value(s, &self.key).unwrap_or(toml::Value::Float(v));
        replace_at(&mut value, &self.index, v);
        format!("{}={value}", self.key)
    }
}

/// Replaces the number at `index` in `value` by `x`.
fn replace_at(value: &mut toml::Value, index: &[usize], x: f64) {
    match (index.split_first(), value) {
        (None, at) => *at = toml::Value::Float(x),
        (Some((&i, rest)), toml::Value::Array(items)) if i < items.len() => {
            replace_at(&mut items[i], rest, x)
        }
        _ => {}
    }
}

/// The value of the field `key` (`section.field`) of `s` as TOML.
fn field_value(s: &Scenario, key: &str) -> Option<toml::Value> {
    let table: toml::Table = toml::from_str(&s.to_toml()).ok()?;
    let mut v = toml::Value::Table(table);
    for k in key.split('.') {
        v = v.as_table()?.get(k)?.clone();
    }
    Some(v)
}

/// Every float field of `s` (nested arrays by index), in the order of its TOML.
pub fn float_fields(s: &Scenario) -> Vec<FloatField> {
    let Ok(table) = toml::from_str::<toml::Table>(&s.to_toml()) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    walk_table(&table, "", &mut out);
    out
}

fn walk_table(t: &toml::Table, prefix: &str, out: &mut Vec<FloatField>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(inner) => walk_table(inner, &key, out),
            other => walk_value(other, &key, &mut Vec::new(), out),
        }
    }
}

fn walk_value(v: &toml::Value, key: &str, index: &mut Vec<usize>, out: &mut Vec<FloatField>) {
    match v {
        toml::Value::Float(x) => out.push(FloatField {
            key: key.to_string(),
            index: index.clone(),
            value: *x,
        }),
        toml::Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                index.push(i);
                walk_value(item, key, index, out);
                index.pop();
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_float_of_the_paper_scenario_is_found_and_set_alone() {
        let s = Scenario::paper();
        let fields = float_fields(&s);
        let names: Vec<String> = fields.iter().map(FloatField::name).collect();
        for expected in [
            "run.ts_s",
            "run.initial_states[3][1]",
            "fuzzy.levels[2][0]",
            "mpc.x_e[3]",
            "runtime.step_deadline_s",
            "graph.p",
            "plant.forcing_amplitude",
        ] {
            assert!(
                names.iter().any(|n| n == expected),
                "{expected} in {names:?}"
            );
        }
        // Integers are not floats.
        assert!(!names.iter().any(|n| n.starts_with("delay.samples")));
        let f = fields
            .iter()
            .find(|f| f.name() == "run.initial_states[1][0]")
            .unwrap();
        assert_eq!(f.value, -0.8);
        let arg = f.set(&s, 0.25);
        let changed = Scenario::paper_with(std::slice::from_ref(&arg)).unwrap();
        assert_eq!(changed.run.initial_states[1], [0.25, 0.5], "{arg}");
        assert_eq!(changed.run.initial_states[0], s.run.initial_states[0]);
        assert_eq!(
            f.set(&s, f64::NAN),
            format!("run.initial_states=[[1.0, 0.0], [nan, 0.5], [0.6, -0.4], [-1.0, 0.3]]")
        );
    }
}
