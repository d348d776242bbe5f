//! pathlog: post-hoc Light Path Expressions.
//!
//! A renderer writes a log of every light contribution with the event string of its path;
//! any LPE can then be evaluated from the log, exactly, without re-rendering.
//!
//! Modules, in dependency order:
//! - [`tempfile`]: the temporary files every output (log, index, EXR) is written under
//!   before its rename, and their clean-up on a signal;
//! - [`event`]: the shared vocabulary (events, scattering types, labels, alphabets);
//! - [`lpe`]: parse, compile to DFAs, boolean operations, presets, a reference matcher;
//! - [`log`]: the path-log format (writer and reader), knows nothing of LPEs;
//! - [`eval`]: re-binning a log into images, explain, batch; uses `lpe` and `log`;
//! - `trace` (the `trace` feature, on by default): the path tracer, writes through `log`'s
//!   public writer API.
//!
//! The library never prints or exits; only the `pathlog` binary does.
#![deny(
    clippy::print_stdout,
    clippy::print_stderr,
    clippy::exit,
    clippy::dbg_macro
)]

pub mod diag;
pub mod eval;
pub mod event;
pub mod image;
pub mod log;
pub mod lpe;
pub mod tempfile;
#[cfg(feature = "trace")]
pub mod trace;
