//! The error type of the crate: one line naming the file (or the part) and the problem.

use core::fmt;
use std::path::PathBuf;

use tensor::{BackendError, Shape};

use crate::config::ViewName;

/// Result of a `model` call.
pub type Result<T, E = Error> = core::result::Result<T, E>;

/// Why building or running the network failed. Every message is complete on its own (it names
/// the file or the part of the network and the problem), so `Display` is the whole story; the
/// fields let a caller act on the cause.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A configuration is malformed or inconsistent: `origin` names the file, preset, flag or
    /// part (`None` when `problem` names it).
    Config {
        /// The file, preset, flag or part.
        origin: Option<String>,
        /// What is wrong.
        problem: String,
    },
    /// A weights file is malformed or does not fit the configuration.
    Weights {
        /// The file (or buffer) of the weights.
        origin: Option<String>,
        /// What is wrong.
        problem: String,
    },
    /// A tensor the network reads is not in the weights.
    MissingTensor {
        /// Its `state_dict` key.
        name: String,
    },
    /// The projection tables cannot be built or serialised, or do not fit the configuration.
    Tables {
        /// What is wrong.
        problem: String,
    },
    /// The tables lack a part the configuration needs (a view, a grid level, `J`).
    TablesLack {
        /// The part, e.g. "the polar grid's level 2".
        what: String,
    },
    /// A frame's input does not fit the network (a view it does not read, a missing view).
    Input {
        /// What is wrong.
        problem: String,
    },
    /// A view's input has the wrong number of values.
    InputLength {
        /// The view.
        view: ViewName,
        /// Values given.
        found: usize,
        /// The input's shape `[H, W, 3]`.
        shape: Shape,
    },
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        /// `read` or `write`.
        action: &'static str,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The backend refused an op or failed.
    Backend(BackendError),
}

impl Error {
    /// [`Error::Config`] with an origin.
    pub(crate) fn config(origin: impl fmt::Display, problem: impl Into<String>) -> Self {
        Self::Config {
            origin: Some(origin.to_string()),
            problem: problem.into(),
        }
    }

    /// [`Error::Weights`] with an origin.
    pub(crate) fn weights(origin: impl fmt::Display, problem: impl Into<String>) -> Self {
        Self::Weights {
            origin: Some(origin.to_string()),
            problem: problem.into(),
        }
    }

    /// [`Error::Io`] of reading `path`.
    pub(crate) fn read(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            action: "read",
            source,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Config {
                origin: Some(o),
                problem,
            }
            | Self::Weights {
                origin: Some(o),
                problem,
            } => write!(f, "{o}: {problem}"),
            Self::Config { problem, .. }
            | Self::Weights { problem, .. }
            | Self::Tables { problem }
            | Self::Input { problem } => f.write_str(problem),
            Self::MissingTensor { name } => write!(f, "no tensor `{name}` in the weights"),
            Self::TablesLack { what } => write!(f, "tables lack {what}"),
            Self::InputLength { view, found, shape } => write!(
                f,
                "{} input has {found} values, need {} ({shape})",
                view.as_str(),
                shape.len()
            ),
            Self::Io {
                path,
                action,
                source,
            } => write!(f, "{}: cannot {action}: {source}", path.display()),
            Self::Backend(e) => write!(f, "backend: {e}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            Self::Backend(e) => Some(e),
            _ => None,
        }
    }
}

impl From<BackendError> for Error {
    fn from(e: BackendError) -> Self {
        Self::Backend(e)
    }
}
