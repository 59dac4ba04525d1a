//! The error type of the crate: one line naming the file (or the part) and the problem.

use core::fmt;

use tensor::BackendError;

/// Result of a `model` call.
pub type Result<T, E = Error> = core::result::Result<T, E>;

/// Why building or running the network failed. Every message is complete on its own (it names
/// the file or the part of the network and the problem), so `Display` is the whole story.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A configuration file or preset is unreadable, malformed or inconsistent.
    Config(String),
    /// A weights file is unreadable, malformed, or does not fit the configuration.
    Weights(String),
    /// The projection tables cannot be built or written (camera, grid, file).
    Tables(String),
    /// A frame's input does not fit the network (length, missing view).
    Input(String),
    /// The backend refused an op or failed.
    Backend(BackendError),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Config(m) | Self::Weights(m) | Self::Tables(m) | Self::Input(m) => f.write_str(m),
            Self::Backend(e) => write!(f, "backend: {e}"),
        }
    }
}

impl std::error::Error for Error {}

impl From<BackendError> for Error {
    fn from(e: BackendError) -> Self {
        Self::Backend(e)
    }
}
