//! Evaluator benchmark (issue 5). Not yet written.

fn main() {}
