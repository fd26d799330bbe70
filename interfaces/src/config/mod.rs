//! Configuration files: the scenario (one experiment) in TOML, parsed into typed structs and
//! validated with errors that name the file, the field and the allowed range.

mod faults;
mod scenario;
mod validate;

pub use scenario::*;
pub use validate::{ConfigError, FieldError};
