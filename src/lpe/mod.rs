//! Light Path Expressions: parse, compile to DFAs over a log's alphabet, boolean
//! operations, presets, and an independent reference matcher for testing.
//!
//! Layers (each usable on its own):
//! - [`ast`]: the syntax tree and a printer that round-trips;
//! - [`parse`]: text → [`ast::PathExpr`], with errors that point at the column;
//! - [`compile`]: AST → `regex_syntax::hir::Hir` over the byte encoding of events;
//! - [`set`]: many expressions → multi-pattern dense DFAs with size-limit fallback,
//!   boolean combination, light select, stepping, explain;
//! - [`presets`]: V-Ray's presets by name;
//! - [`reference`]: a backtracking matcher on the AST that shares no code with the DFAs.

pub mod ast;
pub mod compile;
pub mod parse;
pub mod presets;
pub mod reference;
pub mod set;

pub use ast::{Dialect, PathExpr};
pub use set::{CompileError, CompileOptions, Compiled, Cursor, Explanation, LpeSet, LpeSpec};
