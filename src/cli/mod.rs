//! Subcommands of the `pathlog` binary that live in their own files.
//!
//! Each file parses its arguments with clap and prints; the work is done by the library.

pub mod eval;
pub mod index;
#[cfg(feature = "trace")]
pub mod render;
