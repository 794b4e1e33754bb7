//! Reading a scenario: the TOML source, the required sections, `--set` overrides (TOML values,
//! or bare words as strings), size limits before the table is expanded, and errors located by
//! file, line and field.

use std::path::Path;

use super::validate::{ensure, Check, Field, GRAPH, MPC, RUN};
use super::{Scenario, ScenarioError, PAPER_TOML, REQUIRED_SECTIONS};
use crate::io::source;
use crate::limits;

impl Scenario {
    /// The bundled paper scenario (same as [`Scenario::default`]).
    pub fn paper() -> Self {
        Self::from_toml_str(PAPER_TOML, "scenarios/paper.toml")
            .expect("the bundled scenario is valid")
    }

    /// Parses and validates a scenario; `origin` names the source in errors.
    pub fn from_toml_str(src: &str, origin: &str) -> Result<Self, ScenarioError> {
        Self::load_source(src, origin, &[])
    }

    /// Reads, overrides (`key=value`, TOML syntax for the value; bare words are strings) and
    /// validates a scenario file.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ScenarioError> {
        let src = source::read(path)?;
        Self::load_source(&src, &path.display().to_string(), overrides)
    }

    /// The bundled paper scenario with overrides.
    pub fn paper_with(overrides: &[String]) -> Result<Self, ScenarioError> {
        Self::load_source(PAPER_TOML, "scenarios/paper.toml", overrides)
    }

    fn load_source(src: &str, origin: &str, overrides: &[String]) -> Result<Self, ScenarioError> {
        let mut table: toml::Table = source::parse_toml(src, origin)?;
        // Every other section has documented defaults, but a file without these two is almost
        // surely not a scenario (an empty file would silently run the paper's robots).
        for section in REQUIRED_SECTIONS {
            if !table.contains_key(section) {
                return Err(ScenarioError::Invalid {
                    origin: origin.into(),
                    line: None,
                    field: section.into(),
                    reason: format!(
                        "missing section [{section}]: a scenario states at least {} \
                         (scenarios/paper.toml shows every field)",
                        REQUIRED_SECTIONS.map(|s| format!("[{s}]")).join(" and ")
                    ),
                });
            }
        }
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        check_sizes(&table).map_err(|(f, reason)| ScenarioError::Invalid {
            origin: origin.into(),
            line: line_of(src, &f),
            field: f.to_string(),
            reason,
        })?;
        let scenario: Scenario = if overrides.is_empty() {
            source::parse_toml(src, origin)?
        } else {
            source::from_table(table, &format!("{origin} with --set"))?
        };
        scenario.validate().map_err(|(f, reason)| {
            let overridden = overrides.iter().any(|o| {
                let key = o.split('=').next().unwrap_or("").trim();
                f.keys.join(".").starts_with(key) || key.starts_with(&f.keys.join("."))
            });
            if overridden {
                ScenarioError::Invalid {
                    origin: "--set".into(),
                    line: None,
                    field: f.to_string(),
                    reason,
                }
            } else {
                ScenarioError::Invalid {
                    origin: origin.into(),
                    line: line_of(src, &f),
                    field: f.to_string(),
                    reason,
                }
            }
        })?;
        Ok(scenario)
    }
}

/// before the scenario is built from the table (a huge adjacency would be expanded into the
/// graph's matrices first).
fn check_sizes(table: &toml::Table) -> Check {
    let list = |section: &str, key: &str| {
        table
            .get(section)
            .and_then(|s| s.get(key))
            .and_then(toml::Value::as_array)
    };
    let most = limits::MAX_ROBOTS;
    for (section, key) in [(RUN, "initial_states"), (GRAPH, "adjacency"), (MPC, "x_e")] {
        let Some(items) = list(section.0, key) else {
            continue;
        };
        ensure(
            items.len() <= most,
            section.field(key),
            format!("{} entries: at most {most} robots", items.len()),
        )?;
        if let Some(i) = items
            .iter()
            .position(|row| row.as_array().is_some_and(|r| r.len() > most))
        {
            return Err((section.item(key, i), format!("at most {most} robots")));
        }
    }
    Ok(())
}

/// Sets `key.path = value` in a TOML table; the value is parsed as TOML, or taken as a string.
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ScenarioError> {
    let err = |reason: &str| ScenarioError::Override {
        arg: arg.to_string(),
        reason: reason.to_string(),
    };
    if arg.contains(['\n', '\r']) {
        return Err(err("a line break in a value would smuggle in more TOML"));
    }
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| err("expected KEY=VALUE"))?;
    let keys: Vec<&str> = key.trim().split('.').collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err(err("empty key segment"));
    }
    let raw = raw.trim();
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .or_else(|| special_float(raw).map(toml::Value::Float))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let (last, parents) = keys.split_last().expect("split yields at least one key");
    let mut t = table;
    for k in parents {
        let entry = t
            .entry(k.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry
            .as_table_mut()
            .ok_or_else(|| err(&format!("`{k}` is not a table")))?;
    }
    t.insert(last.to_string(), value);
    Ok(())
}

/// NaN and the infinities as people write them (`NaN`, `Inf`, `-Infinity`; TOML itself spells
/// only `nan` and `inf`), so that the validator can say what is wrong with the number instead
/// of the field getting the string "NaN".
fn special_float(raw: &str) -> Option<f64> {
    let lower = raw.to_ascii_lowercase();
    let (sign, word) = match lower.strip_prefix('-') {
        Some(w) => (-1.0, w),
        None => (1.0, lower.strip_prefix('+').unwrap_or(&lower)),
    };
    match word {
        "nan" => Some(f64::NAN),
        "inf" | "infinity" => Some(sign * f64::INFINITY),
        _ => None,
    }
}

/// The 1-based line of a field in the source, via toml's spans.
fn line_of(src: &str, f: &Field) -> Option<usize> {
    use crate::io::tomlspan::Seg;
    let mut path: Vec<Seg<'_>> = f.keys.iter().map(|k| Seg::Key(k)).collect();
    path.extend(f.index.map(Seg::Index));
    crate::io::tomlspan::line_of(src, &path)
}
