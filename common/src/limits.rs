//! What the testbed accepts from a user, and the one checked conversion of each kind of value.
//!
//! Every number that becomes a [`Duration`], a count or a probability goes through one function
//! here, both where a scenario or a flag is validated and where the value is used, so that
//! nothing the validator accepts can panic later (`Duration::from_secs_f64(1e20)` does, and so
//! does adding a huge duration to an `Instant`). The limits are documented in docs/usage.md
//! (section Limits) and checked before the input is parsed into memory where they bound its
//! size.

use std::time::Duration;

/// Largest scenario, attack script or hosts file read (bytes): a 1000-robot custom adjacency
/// is about 3 MB (3.1 MB parsed in 0.6 s and 0.24 GB, measured; a TOML table takes about 80
/// bytes of memory per byte of numbers). Larger files are refused before they are parsed.
pub const MAX_SOURCE_BYTES: u64 = 4 << 20;

/// Most robots in a scenario (`run.initial_states`, `graph.adjacency`, `--robots`).
pub const MAX_ROBOTS: usize = 1000;

/// Most steps in a run (`run.duration_s / run.ts_s`).
pub const MAX_STEPS: u64 = 10_000_000;

/// Most rows (steps x robots) of an in-process run, which keeps its rows in memory (about
/// 150 bytes each: 1e8 rows are 15 GB). Over processes the rows are streamed to disk.
pub const MAX_IN_PROCESS_ROWS: u64 = 100_000_000;

/// Longest wall-clock wait or period a user may give (s): a day. Anything that becomes a
/// [`Duration`] (deadlines, timeouts, the sample period of a real-time run, a link's delay) is
/// at most this, so it fits a `Duration` and can be added to any `Instant`.
pub const MAX_SECONDS: f64 = 86_400.0;

/// A number of seconds in `[0, MAX_SECONDS]` as a [`Duration`]; the error says what was wrong
/// with `v` (NaN spelled `NaN`).
pub fn seconds(v: f64) -> Result<Duration, String> {
    if !(0.0..=MAX_SECONDS).contains(&v) {
        return Err(format!(
            "must be a number of seconds in [0, {MAX_SECONDS}], got {v}"
        ));
    }
    Ok(Duration::from_secs_f64(v))
}

/// [`seconds`] for a value that was validated by it: an invalid one (a scenario built in code
/// without validation) becomes the longest accepted duration instead of a panic.
pub fn validated_seconds(v: f64) -> Duration {
    seconds(v).unwrap_or(Duration::from_secs(MAX_SECONDS as u64))
}

/// As [`seconds`], but also greater than 0.
pub fn positive_seconds(v: f64) -> Result<Duration, String> {
    match seconds(v) {
        Ok(d) if !d.is_zero() => Ok(d),
        _ => Err(format!(
            "must be a number of seconds in (0, {MAX_SECONDS}], got {v}"
        )),
    }
}

/// A command-line value in seconds (`2.5`), for clap's `value_parser`.
pub fn parse_seconds(arg: &str) -> Result<Duration, String> {
    let v: f64 = arg
        .trim()
        .parse()
        .map_err(|_| format!("`{arg}` is not a number of seconds"))?;
    seconds(v)
}

/// [`parse_seconds`] for a flag kept as a number of seconds.
pub fn parse_seconds_f64(arg: &str) -> Result<f64, String> {
    parse_seconds(arg).map(|d| d.as_secs_f64())
}

/// A probability in `[0, 1]`.
pub fn probability(v: f64) -> Result<f64, String> {
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("must be a probability in [0, 1], got {v}"))
    }
}

/// The number of steps `duration_s / ts_s` rounds to, if it is in `1..=MAX_STEPS`.
pub fn steps(duration_s: f64, ts_s: f64) -> Result<u64, String> {
    let n = (duration_s / ts_s).round();
    if !(1.0..=MAX_STEPS as f64).contains(&n) {
        return Err(format!(
            "run.duration_s / run.ts_s must be 1 to {MAX_STEPS} steps, got {n}"
        ));
    }
    Ok(n as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_refuse_what_a_duration_or_an_instant_cannot_hold() {
        assert_eq!(seconds(2.5), Ok(Duration::from_millis(2500)));
        assert_eq!(seconds(0.0), Ok(Duration::ZERO));
        assert_eq!(seconds(5e-324), Ok(Duration::ZERO));
        assert!(positive_seconds(0.0).is_err());
        assert!(positive_seconds(5e-324).is_err());
        for v in [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -1.0,
            1e20,
            1e300,
        ] {
            let e = seconds(v).unwrap_err();
            assert!(e.contains(&format!("got {v}")), "{e}");
        }
        assert!(seconds(f64::NAN).unwrap_err().contains("got NaN"));
        // The largest accepted value can be added to now.
        let _ = std::time::Instant::now() + seconds(MAX_SECONDS).unwrap();
        assert_eq!(parse_seconds(" 1.5 "), Ok(Duration::from_millis(1500)));
        for bad in ["nan", "inf", "1e300", "-1", "soon"] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn probabilities_and_steps_are_bounded() {
        assert_eq!(probability(0.3), Ok(0.3));
        for v in [f64::NAN, -0.1, 1.1, f64::INFINITY] {
            assert!(probability(v).is_err(), "{v}");
        }
        assert_eq!(steps(20.0, 0.05), Ok(400));
        assert!(steps(0.01, 0.05).is_err());
        assert!(steps(1e300, 0.05).is_err());
        assert!(steps(20.0, 5e-324).is_err());
        assert!(steps(f64::NAN, 0.05).is_err());
    }
}
