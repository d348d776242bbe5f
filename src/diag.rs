//! Diagnostics shared by every text front end: parse errors with a caret under the column,
//! and warnings that do not stop evaluation.

use std::fmt;

/// A malformed expression or event string.
///
/// `start..end` are **character** offsets into `input` (not bytes), so the caret lines up
/// under the offending column when printed in a terminal.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError {
    /// What was being parsed: `"expression"`, `"path"`, ...
    pub what: &'static str,
    /// The whole input text.
    pub input: String,
    /// First character of the offending span.
    pub start: usize,
    /// One past the last character of the span (`start == end` points between characters).
    pub end: usize,
    /// What went wrong and what was expected there.
    pub message: String,
}

impl ParseError {
    pub fn new(
        what: &'static str,
        input: &str,
        start: usize,
        end: usize,
        message: impl Into<String>,
    ) -> Self {
        ParseError {
            what,
            input: input.to_string(),
            start,
            end,
            message: message.into(),
        }
    }

    /// The 1-based column of the error, as printed.
    pub fn column(&self) -> usize {
        self.start + 1
    }
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Tabs and other control characters would shift the caret: show them as spaces.
        let shown: String = self
            .input
            .chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect();
        let width = self.end.saturating_sub(self.start).max(1);
        writeln!(
            f,
            "malformed {} at column {}: {}",
            self.what,
            self.column(),
            self.message
        )?;
        writeln!(f, "  {shown}")?;
        write!(f, "  {}{}", " ".repeat(self.start), "^".repeat(width))
    }
}

impl std::error::Error for ParseError {}

/// Something the user could reasonably misread: evaluation goes on, the CLI prints it.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Warning {
    /// Character offsets of the part of the expression the warning is about, if any.
    pub span: Option<(usize, usize)>,
    pub message: String,
    /// The name of the expression the warning is about, when it comes from compiling a set
    /// of expressions (several may be evaluated together). Printed first:
    /// ``expression `name`: column 4: …``.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expression: Option<String>,
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(name) = &self.expression {
            write!(f, "expression `{name}`: ")?;
        }
        match self.span {
            Some((s, _)) => write!(f, "column {}: {}", s + 1, self.message),
            None => write!(f, "{}", self.message),
        }
    }
}
