//! Errors a user can cause. Bugs panic; everything reachable from input returns [`Error`].

use std::fmt;

/// Everything that can go wrong in `gvs-core` because of its input.
///
/// Messages name the argument, what was expected and what was given, so the Python layer can pass
/// them through unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An array argument has the wrong number of elements or the wrong layout.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// The argument, e.g. `"theta"`.
        what: String,
        /// The expected shape in words, e.g. `"shape (B, 2, 4)"`.
        expected: String,
        /// What was given.
        got: String,
    },
    /// A scalar or array value outside its domain (non-finite, non-positive step, ...).
    #[error("{what}: expected {expected}, got {got}")]
    Value {
        /// The argument.
        what: String,
        /// The domain in words.
        expected: String,
        /// What was given.
        got: String,
    },
    /// The model description is inconsistent or has unknown keys.
    #[error("invalid model description: {0}")]
    InvalidModel(String),
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for [`Error::Shape`].
    pub fn shape(what: impl Into<String>, expected: impl Into<String>, got: impl fmt::Display) -> Self {
        Error::Shape { what: what.into(), expected: expected.into(), got: got.to_string() }
    }

    /// Shorthand for [`Error::Value`].
    pub fn value(what: impl Into<String>, expected: impl Into<String>, got: impl fmt::Display) -> Self {
        Error::Value { what: what.into(), expected: expected.into(), got: got.to_string() }
    }
}

/// Checks that every entry of `values` is finite; names the first offender by its flat index.
pub fn check_finite(what: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::value(what, "finite values", format!("{} at flat index {i}", values[i]))),
    }
}
