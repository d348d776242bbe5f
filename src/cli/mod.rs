//! Subcommands of the `pathlog` binary that live in their own files.
//!
//! Each file parses its arguments with clap and prints; the work is done by the library.

pub mod eval;
pub mod index;
#[cfg(feature = "trace")]
pub mod render;

/// Exit status after an interrupt (Ctrl-C, SIGTERM, SIGHUP): 128 + SIGINT, as shells report.
pub const EXIT_INTERRUPTED: i32 = 130;

/// Removes every temporary file of the process (the outputs being written; those already
/// renamed to their final names are complete and stay), says so and exits with
/// [`EXIT_INTERRUPTED`]. No other thread can create or rename a temporary meanwhile.
pub fn exit_interrupted() -> ! {
    let _closed = pathlog::tempfile::remove_all();
    eprintln!(
        "interrupted: the files being written were removed (nothing partial is left; \
         files already complete are kept)"
    );
    std::process::exit(EXIT_INTERRUPTED);
}

/// For the commands that write files without a cancel flag of their own (`eval`, `index`):
/// Ctrl-C (or SIGTERM, SIGHUP) exits at once through [`exit_interrupted`], leaving no partial
/// file and the previous file under an output's name, if any, untouched.
pub fn exit_on_interrupt() {
    // Fails only if a handler is installed already (one per process).
    let _ = ctrlc::set_handler(|| exit_interrupted());
}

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

/// Where `p` is on disk, for comparing paths: canonical if it exists, else its canonical
/// folder joined with its file name (an output need not exist yet); `None` if its folder
/// does not exist either.
pub fn file_identity(p: &std::path::Path) -> Option<std::path::PathBuf> {
    if let Ok(c) = p.canonicalize() {
        return Some(c);
    }
    let name = p.file_name()?;
    let parent = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    parent.canonicalize().ok().map(|d| d.join(name))
}
