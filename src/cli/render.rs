//! `pathlog render`, `pathlog demo`.

use clap::Args;

use crate::Failure;

#[derive(Args)]
pub struct RenderArgs {}

#[derive(Args)]
pub struct DemoArgs {}

pub fn run_render(_a: RenderArgs) -> Result<(), Failure> {
    Err(crate::bad_input("render: not implemented yet".into()))
}

pub fn run_demo(_a: DemoArgs) -> Result<(), Failure> {
    Err(crate::bad_input("demo: not implemented yet".into()))
}
