//! The wire's one error type.

use thiserror::Error;

/// Errors of the IPC layer.
#[derive(Debug, Error)]
pub enum ProtocolError {
    /// The signal handlers could not be installed.
    #[error("installing the signal handlers")]
    Signals {
        /// Cause.
        source: std::io::Error,
    },
    /// No coordinator published a header in time.
    #[error("joining: no coordinator header after {timeout_s} s on prefix {prefix}")]
    NoHeader {
        /// How long the participant waited.
        timeout_s: f64,
        /// The run's prefix.
        prefix: String,
    },
    /// A byte that names no variant of the enum it stands for.
    #[error("{byte} is no {what}")]
    UnknownByte {
        /// The enum.
        what: &'static str,
        /// The byte.
        byte: u8,
    },
    /// A prefix or name that iceoryx2 does not accept.
    #[error("invalid name `{0}`")]
    Name(String),
    /// An iceoryx2 call failed.
    #[error("{what}")]
    Ipc {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

pub(crate) fn ipc_err<E: std::error::Error + Send + Sync + 'static>(
    what: impl Into<String>,
) -> impl FnOnce(E) -> ProtocolError {
    let what = what.into();
    move |e| ProtocolError::Ipc {
        what,
        source: Box::new(e),
    }
}
