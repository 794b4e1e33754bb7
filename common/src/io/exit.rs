//! Exit codes, the same for every binary: 0 success, 1 a run that failed, 2 bad input or usage
//! (arguments, a scenario, an attack script, `--set`), 130 interrupted (Ctrl-C or SIGTERM).

use crate::io::keys::KeyFileError;
use crate::io::scenario::ScenarioError;
use crate::io::script::AttackError;

/// The exit codes in words, for every binary's `--help`.
pub const HELP: &str = "Exit codes: 0 success; 1 a run that failed (a process died, a check did not pass); 2 bad input or usage (arguments, scenario, attack script, --set; nothing ran); 130 interrupted (Ctrl-C or SIGTERM; records up to the last complete step are kept).";

/// The run (or check) succeeded.
pub const OK: u8 = 0;
/// The run failed: a process died, a check did not pass, an I/O error.
pub const FAILED: u8 = 1;
/// What the user gave is wrong; nothing ran.
pub const BAD_INPUT: u8 = 2;
/// Stopped by a signal; the records up to the last complete step are kept.
pub const INTERRUPTED: u8 = 130;

/// An error in what the user gave (an argument, a file) rather than in the run.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// True if `e` is bad input: a [`BadInput`], a [`ScenarioError`], an [`AttackError`] or a key
/// file the user got wrong ([`KeyFileError::is_bad_input`]).
pub fn is_bad_input(e: &(dyn std::error::Error + 'static)) -> bool {
    e.is::<BadInput>()
        || e.is::<ScenarioError>()
        || e.is::<AttackError>()
        || e.downcast_ref::<KeyFileError>()
            .is_some_and(KeyFileError::is_bad_input)
}

/// The exit code of an error, from its chain of causes (e.g. `anyhow::Error::chain`): bad input
/// anywhere in the chain gives [`BAD_INPUT`], anything else [`FAILED`].
pub fn code_of<'a>(chain: impl IntoIterator<Item = &'a (dyn std::error::Error + 'static)>) -> u8 {
    if chain.into_iter().any(is_bad_input) {
        BAD_INPUT
    } else {
        FAILED
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("reading the scenario")]
    struct Wrapper(#[source] ScenarioError);

    fn code(e: &(dyn std::error::Error + 'static)) -> u8 {
        code_of(std::iter::successors(Some(e), |e| e.source()))
    }

    #[test]
    fn bad_input_is_found_anywhere_in_the_chain() {
        let scenario = crate::io::scenario::Scenario::from_toml_str("", "empty.toml").unwrap_err();
        assert_eq!(code(&Wrapper(scenario)), BAD_INPUT);
        assert_eq!(code(&BadInput("--robot 9".into())), BAD_INPUT);
        assert_eq!(code(&std::io::Error::other("disk full")), FAILED);
    }
}
