//! "Did you mean": the known name closest to a mistyped one, for every place a user types a
//! name the testbed knows (scenario and script fields, `--set` keys, enum values, attack kinds).
//! Closeness is Jaro similarity above 0.7, clap's rule for its subcommands.

/// The candidate closest to `word`, if one is close enough.
pub fn closest<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    candidates
        .into_iter()
        .filter(|c| *c != word)
        .map(|c| (strsim::jaro(word, c), c))
        .filter(|(score, _)| *score > 0.7)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c)
}

/// ` (did you mean `c`?)` for the closest candidate, or nothing.
pub fn did_you_mean<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str>) -> String {
    closest(word, candidates).map_or(String::new(), |c| format!(" (did you mean `{c}`?)"))
}

/// A serde message that names an unknown field or variant and the expected ones (`unknown
/// field `duraton_s`, expected one of `ts_s`, `duration_s``), with the closest expected one
/// added to its line; any other message as it was.
pub fn amend_serde_message(message: &str) -> String {
    message
        .lines()
        .map(|line| {
            let Some(rest) = line
                .find("unknown field `")
                .or_else(|| line.find("unknown variant `"))
                .map(|at| &line[at..])
            else {
                return line.to_string();
            };
            let quoted: Vec<&str> = rest.split('`').skip(1).step_by(2).collect();
            match quoted.split_first() {
                Some((word, expected)) => {
                    format!("{line}{}", did_you_mean(word, expected.iter().copied()))
                }
                None => line.to_string(),
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_typo_finds_its_name_and_nonsense_finds_none() {
        let kinds = ["sensor_bias", "sensor_ramp", "actuator_bias", "spoof"];
        assert_eq!(closest("sensor_bais", kinds), Some("sensor_bias"));
        assert_eq!(closest("actuatr_bias", kinds), Some("actuator_bias"));
        assert_eq!(closest("zzz", kinds), None);
        assert_eq!(did_you_mean("zzz", kinds), "");
        assert_eq!(did_you_mean("spof", kinds), " (did you mean `spoof`?)");
    }

    #[test]
    fn serde_messages_gain_the_closest_expected_name() {
        let m = "unknown field `duraton_s`, expected one of `ts_s`, `duration_s`, `initial_states`\nin `run`";
        assert_eq!(
            amend_serde_message(m),
            "unknown field `duraton_s`, expected one of `ts_s`, `duration_s`, `initial_states` (did you mean `duration_s`?)\nin `run`"
        );
        let v = "unknown variant `ofline`, expected one of `every_step`, `triggered`, `offline`";
        assert!(amend_serde_message(v).ends_with("(did you mean `offline`?)"));
        let two = "unknown variant `lockstp`, expected `lockstep` or `realtime`";
        assert!(amend_serde_message(two).ends_with("(did you mean `lockstep`?)"));
        assert_eq!(
            amend_serde_message("invalid type: string"),
            "invalid type: string"
        );
    }
}
