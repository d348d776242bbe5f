//! `pathlog eval`, `explain`, `strings`.

use clap::Args;

use crate::Failure;

#[derive(Args)]
pub struct EvalArgs {}

#[derive(Args)]
pub struct ExplainArgs {}

#[derive(Args)]
pub struct StringsArgs {}

pub fn run_eval(_a: EvalArgs) -> Result<(), Failure> {
    Err(crate::bad_input("eval: not implemented yet".into()))
}

pub fn run_explain(_a: ExplainArgs) -> Result<(), Failure> {
    Err(crate::bad_input("explain: not implemented yet".into()))
}

pub fn run_strings(_a: StringsArgs) -> Result<(), Failure> {
    Err(crate::bad_input("strings: not implemented yet".into()))
}
