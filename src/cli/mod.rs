//! Subcommands of the `pathlog` binary that live in their own files.
//!
//! Each file parses its arguments with clap and prints; the work is done by the library.

pub mod eval;

/// With `--json`, a command whose log cannot be opened still prints one JSON object on
/// stdout: `{KEY: LOG, "ok": false, "error": MESSAGE}` (KEY is the command's own name for the
/// log, `log` or `path`), as `eval` and `index` do per log; the message also goes to stderr.
pub fn print_json_open_error(key: &str, log: &std::path::Path, message: &str) {
    use std::io::Write;
    let mut j = serde_json::Map::new();
    j.insert(key.into(), log.display().to_string().into());
    j.insert("ok".into(), false.into());
    j.insert("error".into(), message.into());
    let _ = writeln!(
        std::io::stdout().lock(),
        "{}",
        serde_json::to_string_pretty(&j).expect("serialisable")
    );
}
pub mod index;
#[cfg(feature = "trace")]
pub mod render;

/// Whether `a` and `b` name the same file, existing or not: each is resolved through its
/// folder (symbolic links and `..` included), so `x.plog` and `./dir/../x.plog` are one.
/// Paths whose folder does not exist are compared as given.
#[cfg(feature = "trace")]
pub fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    fn resolved(p: &std::path::Path) -> std::path::PathBuf {
        if let Ok(c) = std::fs::canonicalize(p) {
            return c;
        }
        let dir = match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => std::path::Path::new("."),
        };
        match (std::fs::canonicalize(dir), p.file_name()) {
            (Ok(d), Some(n)) => d.join(n),
            _ => p.to_path_buf(),
        }
    }
    resolved(a) == resolved(b)
}
