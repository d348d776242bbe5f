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
//! - [`reference`](mod@reference): a direct matcher on the AST (sets of positions, no
//!   automata) that shares no code with the DFAs.

pub mod ast;
pub mod compile;
pub mod parse;
pub mod presets;
pub mod reference;
pub mod set;

pub use ast::{Dialect, PathExpr};
pub use set::{
    CompileError, CompileOptions, Compiled, Cursor, Explainer, Explanation, LpeSet, LpeSpec,
};

use crate::event::Alphabet;

/// Adds every label an expression names to `alphabet`, in the tables its namespace can
/// mean (an unprefixed label goes to both objects and lights). `pathlog translate` uses
/// this to show an expression's patterns without a log.
pub fn add_labels_of(expr: &PathExpr, alphabet: &mut Alphabet) {
    use ast::{LabelClause, LabelNs, Regex};
    fn regex(r: &Regex, a: &mut Alphabet) {
        match r {
            Regex::Event(p) => {
                for t in &p.terms {
                    for c in &t.labels {
                        let (LabelClause::AnyOf(refs) | LabelClause::NoneOf(refs)) = c;
                        for r in refs {
                            match r.ns {
                                LabelNs::ObjectOrLight => {
                                    a.objects.intern(&r.name);
                                    a.lights.intern(&r.name);
                                }
                                LabelNs::Material => {
                                    a.materials.intern(&r.name);
                                }
                                LabelNs::Any => {
                                    a.objects.intern(&r.name);
                                    a.materials.intern(&r.name);
                                    a.lights.intern(&r.name);
                                }
                            }
                        }
                    }
                }
            }
            Regex::Concat(xs) | Regex::Alt(xs) => xs.iter().for_each(|x| regex(x, a)),
            Regex::Repeat { inner, .. } => regex(inner, a),
        }
    }
    match expr {
        PathExpr::Path(r) => regex(r, alphabet),
        PathExpr::Union(xs) | PathExpr::Inter(xs) => {
            xs.iter().for_each(|x| add_labels_of(x, alphabet))
        }
        PathExpr::Diff(a, b) => {
            add_labels_of(a, alphabet);
            add_labels_of(b, alphabet);
        }
        PathExpr::Not(a) => add_labels_of(a, alphabet),
    }
}
