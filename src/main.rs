//! The `pathlog` command line: argument parsing and printing only; the work is in the
//! library.

use std::io::Write;

mod cli;
use std::process::ExitCode;

use clap::{Args, CommandFactory, FromArgMatches, Parser, Subcommand, ValueEnum};
use serde::Serialize;

use pathlog::diag::{ParseError, Warning};
use pathlog::event::{Alphabet, EventString};
use pathlog::log::format::{BlockIndexEntry, LogCounts};
use pathlog::log::{
    BlockCodec, ColourCodec, LogError, LogErrorKind, LogMode, LogReader, RenderInfo, ValuePolicy,
};
use pathlog::lpe::{self, CompileOptions, Dialect, LpeSet, LpeSpec, presets};

/// Exit status for malformed input (expression, path, preset name).
const EXIT_BAD_INPUT: u8 = 2;
/// `verify`'s text lists at most this many damaged regions of a salvage (a forged file can
/// have one every 64 bytes); `--json` lists them all.
const MAX_DAMAGED_LINES: usize = 20;

#[derive(Parser)]
#[command(
    name = "pathlog",
    version,
    about = "Post-hoc Light Path Expressions: render once, ask any LPE later",
    long_about = "pathlog makes Light Path Expressions post-hoc. Its path tracer logs every \
light contribution with the event string of its path; any LPE can then be evaluated from \
the log, exactly, without re-rendering.\n\n\
An LPE is a regular expression over events, written camera first: C (camera), R/T/V \
(reflection, transmission, volume) with a scattering type D/G/S/s (diffuse, glossy, \
singular, straight), and a terminator L (light), O (emissive object) or B (background). \
Examples: C<RD>L (direct diffuse), C<R[GS]>.+L (reflections), CR'floor'.+L (indirect \
light seen on the object labelled floor), (C<RD>L)-(C<RD'cube'>L) (a boolean difference).\n\n\
Start with `pathlog presets`, then try (double quotes around paths, since labels use single \
quotes):\n  pathlog check 'C<RD>L' \"C<RD'floor'><L'key'>\" \"C<RG'floor'><L'key'>\"\n  \
pathlog translate 'C<RD>.*L'\n\nThe language: docs/lpe-language.md.",
    after_help = "Exit status: 0 success, 1 failure, 2 malformed input (the message shows the column)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check which event strings an expression matches.
    #[command(
        long_about = "Check which concrete event strings an expression matches.\n\n\
Each PATH is a complete event string in LPE notation, every event fully specified: \
`C<RD'floor''mwhite'><TS><L'key'>` is the camera, a diffuse reflection on object floor with \
material white, a singular transmission, then light key. Inside <…>: the type, the \
scattering type (R/T/V only), then labels: 'x' the object label (the light name on L), \
'mx' a material label (the first is the material, a second the lobe, e.g. 'mcoat'), \
o'x' / m'x' name the namespace explicitly.\n\n\
The labels the paths contain form the alphabet the expression is compiled against, as a \
log's label tables would; a label the expression names that no path has is warned about.\n\n\
Prints one line per path: `match` or `no match`, a tab, the path. Expressions beginning \
with `-` go after `--`: pathlog check -- '-…' PATH.",
        after_help = "Examples:\n  pathlog check 'C<RD>L' \"C<RD'floor'><L'key'>\" \"C<RG'floor'><L'key'>\"\n  \
pathlog check --preset gi \"C<RD'floor'><RD'wall'>B\"\n  \
pathlog check --lights key 'C.*L' \"C<RD><L'key'>\" \"C<RD><L'fill'>\"\n  \
pathlog check --explain 'C<RD>.+L' \"C<RG'floor'><L'key'>\""
    )]
    Check(CheckArgs),
    /// Show how an expression is read: the parenthesised tree, byte patterns and DFA size.
    #[command(
        long_about = "Show how an expression is read: the fully parenthesised tree as parsed \
(so precedence and label binding can be checked), the `(?-u)` byte pattern of each plain \
path expression it contains, and the size of its DFA.\n\n\
Without a log, the alphabet is made of the labels the expression itself names.",
        after_help = "Examples:\n  pathlog translate 'C<RD>(.+L|.*[OB])-(C<RD>.*B)'\n  pathlog translate --preset indirect_object:floor --json"
    )]
    Translate(TranslateArgs),
    /// List every preset: name, expression, what it captures.
    Presets(PresetsArgs),
    /// Describe a log: header, counts, bytes per column, label tables, value warnings.
    #[command(
        long_about = "Describe a path log without decoding its blocks: the render it came from \
(image size, samples per pixel and the sample range in this log, scene path and hash, max \
depth, seed, filter, crop window, other settings), how it is stored (aggregated or samples \
mode, f32 or f16 colours, raw or zstd blocks, the value policy), its counts (pixels, \
entries, contributions, samples, distinct paths, trie nodes, blocks), the bytes of each \
block column (pixels, nodes, colours, samples, f16 escapes) decoded and as stored, the \
bytes per entry before and after compression, the file size, and the label tables.\n\n\
Non-finite (NaN/inf), negative and dropped contributions are counted by the writer; when \
any are present a warning line says so.\n\n\
The file's structure is checked on opening (footer, header, trie, index, block headers); \
block payloads are not. Use `pathlog verify` for that.",
        after_help = "Examples:\n  pathlog info frame.plog\n  pathlog info --labels frame.plog\n  \
pathlog info --json frame.plog | jq .counts\n\n\
Exit status: 0 success, 1 the log cannot be read, 2 malformed command line."
    )]
    Info(InfoArgs),
    /// Check every block of a log: checksums, contents, counts; report what is damaged.
    #[command(
        long_about = "Check a path log completely: the structure (footer, header, trie, index, \
every block header), then every block's payload, decoded in parallel (checksum, pixel and \
node ids, entry order), and the header's counts against what the blocks hold.\n\n\
Prints `ok: N blocks, M entries` and exits 0 if the log is intact. Otherwise lists every \
problem with the block and byte offset where it was found and exits 1. If the log cannot \
even be opened (a truncated file, a damaged index or footer), it is salvaged: the blocks \
that are still intact are listed with their pixel ranges, and the number of pixels lost.\n\n\
A path-space index beside the log (`LOG.pidx`) is checked too, against the log. It is derived \
data: a stale or damaged index is reported as a warning (`index.ok` false in --json) and does \
not change the exit status; rebuild it with `pathlog index` or delete it. In --json, `index` \
is always there: {path, ok, problems} for a checked index, null when none was checked (no \
LOG.pidx, or a log that does not open, which an index cannot be checked against).",
        after_help = "Examples:\n  pathlog verify frame.plog\n  pathlog verify --json frame.plog\n\n\
Exit status: 0 intact, 1 damaged or unreadable, 2 malformed command line."
    )]
    Verify(VerifyArgs),
    #[command(about = "Evaluate expressions from logs into multi-layer EXR images")]
    Eval(cli::eval::EvalArgs),
    #[command(about = "Build a log's path-space index (LOG.pidx), which makes eval faster")]
    Index(cli::index::IndexArgs),
    #[command(
        about = "Show which event strings a pixel's (or region's) light came from, and why an expression took them or not"
    )]
    Explain(cli::eval::ExplainArgs),
    #[command(
        about = "List the distinct event strings of a log with their energy and entry counts"
    )]
    Strings(cli::eval::StringsArgs),
    /// Render a Mitsuba 3 XML scene, logging every contribution with its event string.
    #[cfg(feature = "trace")]
    #[command(
        long_about = "Render a Mitsuba 3 XML scene (the subset in docs/scene-reference.md) with a \
unidirectional path tracer (NEE + MIS, Russian roulette) and write every light contribution \
with the event string of its path to a log, so any light path expression can be evaluated \
later with `pathlog eval` without rendering again.\n\n\
Command-line options override the scene file; -D sets a `<default>` parameter as \
Mitsuba's -D does. The render is deterministic for a seed, whatever --threads is: \
--samples A..B renders exactly that slice of the full render's samples.\n\n\
--reference-lpe accumulates expressions during the render, as an in-render LPE \
accumulator would (DFA stepped per vertex); they are written as extra layers `name.R/G/B` \
of the beauty EXR and are the oracle that `pathlog eval` is checked against.\n\n\
Outputs are checked before rendering: the scene file, the log, its index and the EXR must \
be different files, and --reference-lpe needs --beauty (its layers go there).\n\n\
Ctrl-C (or SIGTERM, SIGHUP) stops the render, or the log's finish; nothing is written (the \
partial log is removed).",
        after_help = "Examples:\n  pathlog render fixtures/cbox.xml --out cbox.plog --beauty cbox.exr --spp 64\n  \
pathlog render fixtures/cbox.xml --no-log --beauty cbox.exr --max-depth 2\n  \
pathlog render fixtures/cbox.xml --out cbox.plog --beauty cbox.exr --reference-lpe 'C<RD>L=direct' --reference-lpe gi\n\n\
Exit status: 0 success, 1 render or write failure or interrupted (Ctrl-C), 2 malformed input."
    )]
    Render(cli::render::RenderArgs),
    /// Render the bundled Cornell box, evaluate every preset, and say what to try next.
    #[cfg(feature = "trace")]
    #[command(
        long_about = "The newcomer's first command: renders the bundled Cornell box (Mitsuba 3's \
own `cornell_box()`, written out as fixtures/cbox.xml), writes its path log and beauty image, \
evaluates every preset from the log into one multi-layer EXR, and prints what it wrote, how \
long each step took, and what to try next.",
        after_help = "Example:\n  cargo run --release -- demo\n  pathlog demo --out-dir /tmp/demo --spp 64"
    )]
    Demo(cli::render::DemoArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum DialectArg {
    /// V-Ray compatible (default): 'mx' is a material label, a label after an atom qualifies it.
    Vray,
    /// OSL/Arnold/RenderMan: one label namespace, a bare label is always its own event.
    Osl,
}

impl From<DialectArg> for Dialect {
    fn from(d: DialectArg) -> Dialect {
        match d {
            DialectArg::Vray => Dialect::VRay,
            DialectArg::Osl => Dialect::Osl,
        }
    }
}

#[derive(Args)]
struct ExprArgs {
    /// Dialect of the expression (a --preset is always its V-Ray text).
    #[arg(long, value_enum, default_value = "vray")]
    dialect: DialectArg,
    /// Light select: only contributions of these lights (comma-separated names) count;
    /// paths ending in O or B are never filtered.
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    lights: Vec<String>,
    /// Use a preset instead of an expression (see `pathlog presets`), e.g. `gi`,
    /// `indirect_object:floor`.
    #[arg(long, value_name = "NAME")]
    preset: Option<String>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct CheckArgs {
    #[command(flatten)]
    expr: ExprArgs,
    /// For each path that does not match, show the event where the expression failed and
    /// what it could accept there.
    #[arg(long)]
    explain: bool,
    /// Read more paths from a file, one per line (blank lines and lines starting with `#`
    /// are skipped).
    #[arg(long, value_name = "FILE")]
    paths_file: Option<std::path::PathBuf>,
    /// The expression (unless --preset is given), then the paths.
    #[arg(value_name = "EXPR PATH", num_args = 0..)]
    args: Vec<String>,
}

#[derive(Args)]
struct TranslateArgs {
    #[command(flatten)]
    expr: ExprArgs,
    /// The expression (unless --preset is given).
    #[arg(value_name = "EXPR")]
    expression: Option<String>,
}

#[derive(Args)]
struct InfoArgs {
    /// The log file.
    #[arg(value_name = "LOG")]
    log: std::path::PathBuf,
    /// List every label name (text mode shows the first 20 of each table).
    #[arg(long)]
    labels: bool,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct VerifyArgs {
    /// The log file.
    #[arg(value_name = "LOG")]
    log: std::path::PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct PresetsArgs {
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// A failure the CLI reports: the message, and whether it was bad input (exit 2).
struct Failure {
    message: String,
    bad_input: bool,
}

impl From<ParseError> for Failure {
    fn from(e: ParseError) -> Self {
        Failure {
            message: format!("error: {e}"),
            bad_input: true,
        }
    }
}

fn bad_input(message: String) -> Failure {
    Failure {
        message: format!("error: {message}"),
        bad_input: true,
    }
}

fn main() -> ExitCode {
    let matches = Cli::command().get_matches();
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    let result = match cli.command {
        Command::Check(a) => run_check(a),
        Command::Translate(a) => run_translate(a),
        Command::Presets(a) => run_presets(a),
        Command::Info(a) => run_info(a),
        Command::Verify(a) => run_verify(a),
        Command::Eval(a) => {
            cli::exit_on_interrupt();
            // Layers follow the command-line order of the expression options.
            let a = match matches.subcommand_matches("eval") {
                Some(m) => a.with_order(m),
                None => a,
            };
            cli::eval::run_eval(a)
        }
        Command::Index(a) => {
            cli::exit_on_interrupt();
            cli::index::run_index(a)
        }
        Command::Explain(a) => cli::eval::run_explain(a),
        Command::Strings(a) => cli::eval::run_strings(a),
        #[cfg(feature = "trace")]
        Command::Render(a) => cli::render::run_render(a),
        #[cfg(feature = "trace")]
        Command::Demo(a) => cli::render::run_demo(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("{}", f.message);
            ExitCode::from(if f.bad_input { EXIT_BAD_INPUT } else { 1 })
        }
    }
}

fn print_warnings(warnings: &[Warning], expr_text: &str) {
    for w in warnings {
        eprintln!("warning: {w}");
        if let Some((s, e)) = w.span {
            eprintln!("  {expr_text}");
            eprintln!(
                "  {}{}",
                " ".repeat(s),
                "^".repeat(e.saturating_sub(s).max(1))
            );
        }
    }
}

/// The expression's text, its name and its dialect: a preset is V-Ray text whatever
/// `--dialect` says, as in eval, strings and explain.
fn expression_text(
    preset: &Option<String>,
    expr: Option<&str>,
    dialect: Dialect,
) -> Result<(String, String, Dialect), Failure> {
    match (preset, expr) {
        (Some(p), _) => {
            let r = presets::resolve(p).map_err(|e| bad_input(e.to_string()))?;
            Ok((r.expr, r.name, Dialect::VRay))
        }
        (None, Some(e)) => Ok((e.to_string(), e.to_string(), dialect)),
        (None, None) => Err(bad_input(
            "no expression given (pass EXPR or --preset NAME)".into(),
        )),
    }
}

#[derive(Serialize)]
struct CheckRow {
    path: String,
    matched: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    explain: Option<ExplainJson>,
}

#[derive(Serialize)]
struct ExplainJson {
    failed_at: Option<usize>,
    failed_event: Option<String>,
    could_accept: Vec<String>,
    matches_nothing: bool,
    excluded_by_light_select: bool,
}

fn run_check(a: CheckArgs) -> Result<(), Failure> {
    let (expr_arg, given) = match (&a.expr.preset, a.args.split_first()) {
        (Some(_), _) => (None, &a.args[..]),
        (None, Some((e, rest))) => (Some(e.as_str()), rest),
        (None, None) => {
            return Err(bad_input(
                "no expression given (pass EXPR or --preset NAME)".into(),
            ));
        }
    };
    let mut path_args: Vec<(String, String)> =
        given.iter().map(|p| (p.clone(), p.clone())).collect();
    if let Some(file) = &a.paths_file {
        let body = std::fs::read_to_string(file).map_err(|e| Failure {
            message: format!("error: cannot read {}: {e}", file.display()),
            bad_input: false,
        })?;
        for (i, line) in body.lines().enumerate() {
            let line = line.trim();
            if !line.is_empty() && !line.starts_with('#') {
                path_args.push((line.to_string(), format!("{}:{}", file.display(), i + 1)));
            }
        }
    }
    if path_args.is_empty() {
        return Err(bad_input(
            "no paths given (pass PATH... or --paths-file FILE)".into(),
        ));
    }
    let (text, name, dialect) = expression_text(&a.expr.preset, expr_arg, a.expr.dialect.into())?;
    let parsed = lpe::parse::parse(&text, dialect)?;
    let mut alphabet = Alphabet::new();
    let mut paths = Vec::new();
    for (p, origin) in &path_args {
        let path = EventString::parse(p, &mut alphabet).map_err(|e| {
            let mut f = Failure::from(e);
            if origin != p {
                f.message = format!("{origin}: {}", f.message);
            }
            f
        })?;
        paths.push(path);
    }
    let spec = LpeSpec {
        name: name.clone(),
        expr: parsed.expr,
        lights: pathlog::eval::spec::light_select(&a.expr.lights),
    };
    let compiled = LpeSet::compile(&[spec], &alphabet, &CompileOptions::default())
        .map_err(|e| bad_input(e.to_string()))?;
    let mut warnings = parsed.warnings;
    warnings.extend(compiled.warnings);
    print_warnings(&warnings, &text);
    let set = compiled.set;
    let explainer = if a.explain {
        Some(
            set.explainer(0, &alphabet)
                .map_err(|e| bad_input(e.to_string()))?,
        )
    } else {
        None
    };
    let mut rows = Vec::new();
    for p in &paths {
        let matched = set.matches_one(0, p.events());
        let explain = if let (Some(explainer), false) = (&explainer, matched) {
            let ex = explainer.explain(p.events());
            Some(ExplainJson {
                failed_event: ex.failed_at.map(|i| {
                    let mut s = String::new();
                    let _ = pathlog::event::write_event(&mut s, &p.events()[i], &alphabet);
                    s
                }),
                failed_at: ex.failed_at,
                could_accept: ex.could_accept,
                matches_nothing: ex.matches_nothing,
                excluded_by_light_select: ex.excluded_by_light_select,
            })
        } else {
            None
        };
        rows.push(CheckRow {
            path: p.display(&alphabet).to_string(),
            matched,
            explain,
        });
    }
    let mut out = std::io::stdout().lock();
    if a.expr.json {
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&rows).expect("serialisable")
        );
        return Ok(());
    }
    for (row, (given, _)) in rows.iter().zip(&path_args) {
        let verdict = if row.matched { "match" } else { "no match" };
        let _ = writeln!(out, "{verdict}\t{given}");
        if let Some(ex) = &row.explain {
            if ex.matches_nothing {
                let _ = writeln!(
                    out,
                    "\tthe expression matches no complete path over these labels"
                );
            } else if ex.excluded_by_light_select {
                let _ = writeln!(
                    out,
                    "\tthe path matches, but its light is not in the light select"
                );
            } else if let (Some(i), Some(ev)) = (ex.failed_at, &ex.failed_event) {
                let accept = if ex.could_accept.is_empty() {
                    "nothing more (the path should have ended before it)".to_string()
                } else {
                    ex.could_accept.join(" ")
                };
                let _ = writeln!(
                    out,
                    "\tfails at event {} `{ev}`; the expression could accept there: {accept}",
                    i + 1
                );
            }
        }
    }
    Ok(())
}

#[derive(Serialize)]
struct TranslateJson {
    expression: String,
    dialect: Dialect,
    tree: String,
    patterns: Vec<String>,
    event_bytes: usize,
    dfas: Vec<lpe::set::DfaStats>,
    dfa_states: usize,
    dfa_memory_bytes: usize,
    warnings: Vec<Warning>,
}

fn run_translate(a: TranslateArgs) -> Result<(), Failure> {
    let (text, name, dialect) = expression_text(
        &a.expr.preset,
        a.expression.as_deref(),
        a.expr.dialect.into(),
    )?;
    let parsed = lpe::parse::parse(&text, dialect)?;
    let mut alphabet = Alphabet::new();
    lpe::add_labels_of(&parsed.expr, &mut alphabet);
    let lights = pathlog::eval::spec::light_select(&a.expr.lights);
    for l in lights.iter().flatten() {
        alphabet.lights.intern(l);
    }
    let tree = lpe::ast::print(&parsed.expr, dialect);
    let spec = LpeSpec {
        name,
        expr: parsed.expr,
        lights,
    };
    let compiled = LpeSet::compile(&[spec], &alphabet, &CompileOptions::default())
        .map_err(|e| bad_input(e.to_string()))?;
    let mut warnings = parsed.warnings;
    warnings.extend(compiled.warnings);
    let set = compiled.set;
    let dfas = set.dfa_stats();
    let report = TranslateJson {
        expression: text.clone(),
        dialect,
        tree,
        patterns: set.patterns_of(0),
        event_bytes: set.encoding().event_len(),
        dfa_states: dfas.iter().map(|d| d.states).sum(),
        dfa_memory_bytes: dfas.iter().map(|d| d.memory_bytes).sum(),
        dfas,
        warnings: warnings.clone(),
    };
    let mut out = std::io::stdout().lock();
    if a.expr.json {
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&report).expect("serialisable")
        );
        return Ok(());
    }
    print_warnings(&warnings, &text);
    let _ = writeln!(out, "expression: {}", report.expression);
    let _ = writeln!(out, "tree:       {}", report.tree);
    let _ = writeln!(
        out,
        "encoding:   {} byte(s) per event (kind{})",
        report.event_bytes,
        if report.event_bytes > 1 {
            ", label slots"
        } else {
            ""
        }
    );
    for (i, p) in report.patterns.iter().enumerate() {
        let _ = writeln!(out, "pattern {}:  {p}", i + 1);
    }
    let _ = writeln!(
        out,
        "dfa:        {} states, {} bytes, {} byte classes",
        report.dfa_states,
        report.dfa_memory_bytes,
        report
            .dfas
            .iter()
            .map(|d| d.byte_classes)
            .max()
            .unwrap_or(0)
    );
    Ok(())
}

#[derive(Serialize)]
struct PresetJson {
    name: String,
    vray_name: &'static str,
    category: &'static str,
    expression: &'static str,
    params: Vec<&'static str>,
    description: &'static str,
}

fn run_presets(a: PresetsArgs) -> Result<(), Failure> {
    let rows: Vec<PresetJson> = presets::all()
        .iter()
        .map(|p| PresetJson {
            name: if p.params.is_empty() {
                p.name.to_string()
            } else {
                format!("{}:{}", p.name, p.params.join(","))
            },
            vray_name: p.vray_name,
            category: p.category,
            expression: p.template,
            params: p.params.to_vec(),
            description: p.description,
        })
        .collect();
    let mut out = std::io::stdout().lock();
    if a.json {
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&rows).expect("serialisable")
        );
        return Ok(());
    }
    let w = rows.iter().map(|r| r.name.len()).max().unwrap_or(0);
    let we = rows.iter().map(|r| r.expression.len()).max().unwrap_or(0);
    let mut category = "";
    for r in &rows {
        if r.category != category {
            category = r.category;
            let _ = writeln!(out, "\n{category}:");
        }
        let _ = writeln!(
            out,
            "  {:w$}  {:we$}  {}",
            r.name, r.expression, r.description
        );
    }
    let _ = writeln!(
        out,
        "\nParameters: X, Y are labels, e.g. `--preset indirect_object:floor`, \
         `--preset indirect_all_but_objects:floor,wall`."
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------
// info and verify

/// Label names shown per table by `info` in text mode without `--labels`.
const INFO_LABELS_SHOWN: usize = 20;

const SEGMENT_NAMES: [&str; 5] = ["pixels", "nodes", "colours", "samples", "escapes"];

fn log_failure(e: &LogError) -> Failure {
    Failure {
        message: format!("error: {e}"),
        bad_input: false,
    }
}

fn mode_name(m: LogMode) -> &'static str {
    match m {
        LogMode::Aggregated => "aggregated",
        LogMode::Samples => "samples",
    }
}

fn colour_name(c: ColourCodec) -> &'static str {
    match c {
        ColourCodec::F32 => "f32",
        ColourCodec::F16 => "f16",
    }
}

fn codec_name(c: BlockCodec) -> String {
    match c {
        BlockCodec::Raw => "raw".into(),
        BlockCodec::Zstd(level) => format!("zstd level {level}"),
    }
}

fn policy_name(p: ValuePolicy) -> &'static str {
    match p {
        ValuePolicy::Keep => "keep",
        ValuePolicy::DropAndCount => "drop-and-count",
    }
}

fn error_kind_name(k: &LogErrorKind) -> &'static str {
    match k {
        LogErrorKind::Io(_) => "io",
        LogErrorKind::BadMagic { .. } => "bad_magic",
        LogErrorKind::UnknownVersion(_) => "unknown_version",
        LogErrorKind::Truncated { .. } => "truncated",
        LogErrorKind::BadCrc { .. } => "bad_crc",
        LogErrorKind::Inconsistent(_) => "inconsistent",
        LogErrorKind::NodeOutOfRange { .. } => "node_out_of_range",
        LogErrorKind::PixelOutOfRange { .. } => "pixel_out_of_range",
        LogErrorKind::Header(_) => "header",
        LogErrorKind::Decompress(_) => "decompress",
        LogErrorKind::StaleIndex(_) => "stale_index",
        LogErrorKind::Usage(_) => "usage",
        LogErrorKind::Cancelled => "cancelled",
    }
}

/// The value warnings of a log's counts, in words.
fn value_warnings(c: &LogCounts) -> Vec<String> {
    let mut out = Vec::new();
    let plural = |n: u64| {
        if n == 1 {
            "contribution was"
        } else {
            "contributions were"
        }
    };
    if c.nonfinite > 0 {
        out.push(format!("{} {} NaN/inf", c.nonfinite, plural(c.nonfinite)));
    }
    if c.negative > 0 {
        out.push(format!("{} {} negative", c.negative, plural(c.negative)));
    }
    if c.dropped > 0 {
        out.push(format!(
            "{} {} dropped (policy drop-and-count): the log's images leave them out",
            c.dropped,
            plural(c.dropped)
        ));
    }
    out
}

#[derive(Serialize)]
struct CodecJson {
    name: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    level: Option<i32>,
}

#[derive(Serialize)]
struct SegmentJson {
    name: &'static str,
    raw: u64,
    stored: u64,
}

#[derive(Serialize)]
struct LabelTableJson<'a> {
    count: usize,
    names: &'a [String],
}

#[derive(Serialize)]
struct LabelsJson<'a> {
    objects: LabelTableJson<'a>,
    materials: LabelTableJson<'a>,
    lights: LabelTableJson<'a>,
}

#[derive(Serialize)]
struct BytesPerEntryJson {
    raw: Option<f64>,
    stored: Option<f64>,
    file: Option<f64>,
}

#[derive(Serialize)]
struct InfoJson<'a> {
    path: String,
    file_size: u64,
    format_version: u32,
    render: &'a RenderInfo,
    mode: &'static str,
    colour: &'static str,
    codec: CodecJson,
    policy: &'static str,
    counts: &'a LogCounts,
    segments: Vec<SegmentJson>,
    total_raw: u64,
    total_stored: u64,
    bytes_per_entry: BytesPerEntryJson,
    f16_escapes: u64,
    labels: LabelsJson<'a>,
    /// The path-space index next to the log (null when there is none).
    index: Option<IndexInfoJson>,
    warnings: Vec<String>,
}

#[derive(Serialize)]
struct IndexInfoJson {
    path: String,
    /// Whether it was built for this log and reads back (stale or damaged: `error` says).
    valid: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    depth: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    records: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    bytes: Option<u64>,
}

/// The index beside `log`, if there is one, opened against `reader`.
fn index_info(log: &std::path::Path, reader: &LogReader) -> Option<IndexInfoJson> {
    let path = pathlog::log::index::sidecar_path(log);
    if !path.exists() {
        return None;
    }
    let shown = path.display().to_string();
    Some(
        match pathlog::log::index::IndexReader::open(&path, reader) {
            Ok(ix) => IndexInfoJson {
                path: shown,
                valid: true,
                error: None,
                depth: Some(ix.header().depth),
                records: Some(ix.header().records),
                bytes: Some(ix.file_len()),
            },
            Err(e) => IndexInfoJson {
                path: shown,
                valid: false,
                error: Some(e.to_string()),
                depth: None,
                records: None,
                bytes: None,
            },
        },
    )
}

fn per_entry(bytes: u64, entries: u64) -> Option<f64> {
    (entries > 0).then(|| bytes as f64 / entries as f64)
}

fn run_info(a: InfoArgs) -> Result<(), Failure> {
    let reader = LogReader::open(&a.log).map_err(|e| {
        let mut f = log_failure(&e);
        if !e.kind.is_wrong_file() {
            f.message
                .push_str("\n(run `pathlog verify` on it for a full report)");
        }
        if a.json {
            let message = f.message.trim_start_matches("error: ");
            cli::print_json_open_error("path", &a.log, message);
        }
        f
    })?;
    let h = reader.header();
    let info = &h.info;
    let c = &h.counts;
    let sizes = reader.segment_sizes();
    let total_raw: u64 = sizes.raw.iter().sum();
    let total_stored: u64 = sizes.stored.iter().sum();
    let escapes: u64 = reader
        .block_headers()
        .iter()
        .map(|b| u64::from(b.n_escapes))
        .sum();
    let warnings = value_warnings(c);
    let index = index_info(&a.log, &reader);
    let mut out = std::io::stdout().lock();
    if a.json {
        let labels = &h.labels;
        fn table(names: &[String]) -> LabelTableJson<'_> {
            LabelTableJson {
                count: names.len(),
                names,
            }
        }
        let report = InfoJson {
            path: a.log.display().to_string(),
            file_size: reader.file_len(),
            format_version: pathlog::log::format::VERSION,
            render: info,
            mode: mode_name(h.mode),
            colour: colour_name(h.colour),
            codec: match h.codec {
                BlockCodec::Raw => CodecJson {
                    name: "raw",
                    level: None,
                },
                BlockCodec::Zstd(l) => CodecJson {
                    name: "zstd",
                    level: Some(l),
                },
            },
            policy: policy_name(h.policy),
            counts: c,
            segments: SEGMENT_NAMES
                .iter()
                .enumerate()
                .map(|(i, &name)| SegmentJson {
                    name,
                    raw: sizes.raw[i],
                    stored: sizes.stored[i],
                })
                .collect(),
            total_raw,
            total_stored,
            bytes_per_entry: BytesPerEntryJson {
                raw: per_entry(total_raw, c.entries),
                stored: per_entry(total_stored, c.entries),
                file: per_entry(reader.file_len(), c.entries),
            },
            f16_escapes: escapes,
            labels: LabelsJson {
                objects: table(&labels.objects),
                materials: table(&labels.materials),
                lights: table(&labels.lights),
            },
            index,
            warnings,
        };
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&report).expect("serialisable")
        );
        return Ok(());
    }
    let _ = writeln!(out, "log:        {}", a.log.display());
    let _ = writeln!(
        out,
        "file:       {} bytes, format version {}",
        reader.file_len(),
        pathlog::log::format::VERSION
    );
    let crop = match info.crop {
        Some((x0, y0, x1, y1)) => format!(", crop ({x0}, {y0})–({x1}, {y1}) (exclusive ends)"),
        None => String::new(),
    };
    let _ = writeln!(out, "image:      {} × {}{crop}", info.width, info.height);
    let _ = writeln!(
        out,
        "samples:    {} per pixel; this log holds sample indices [{}, {})",
        info.spp, info.sample_range.0, info.sample_range.1
    );
    let _ = writeln!(
        out,
        "scene:      {}{}",
        if info.scene_path.is_empty() {
            "(not given)"
        } else {
            &info.scene_path
        },
        if info.scene_hash.is_empty() {
            String::new()
        } else {
            format!(" (hash {})", info.scene_hash)
        }
    );
    let depth = if info.max_depth < 0 {
        "unbounded".to_string()
    } else {
        info.max_depth.to_string()
    };
    let _ = writeln!(
        out,
        "settings:   max depth {depth}, seed {}, filter {}",
        info.seed,
        if info.filter.is_empty() {
            "(not given)"
        } else {
            &info.filter
        }
    );
    for (k, v) in &info.extra {
        let _ = writeln!(out, "            {k} = {v}");
    }
    if !info.software.is_empty() {
        let _ = writeln!(out, "written by: {}", info.software);
    }
    let _ = writeln!(
        out,
        "storage:    {} mode, {} colours{}, {} blocks, value policy {}",
        mode_name(h.mode),
        colour_name(h.colour),
        if h.colour == ColourCodec::F16 {
            format!(" ({escapes} entries escaped as exact f32)")
        } else {
            String::new()
        },
        codec_name(h.codec),
        policy_name(h.policy)
    );
    match &index {
        Some(IndexInfoJson {
            path,
            valid: true,
            depth: Some(d),
            records: Some(r),
            bytes: Some(b),
            ..
        }) => {
            let _ = writeln!(
                out,
                "index:      {path} (depth {d}, {r} records, {b} bytes)"
            );
        }
        Some(IndexInfoJson { error, .. }) => {
            let _ = writeln!(
                out,
                "index:      not usable: {}",
                error.as_deref().unwrap_or("unknown")
            );
        }
        None => {}
    }
    let _ = writeln!(out, "counts:");
    for (name, v) in [
        ("pixels", c.pixels),
        ("entries", c.entries),
        ("contributions", c.contributions),
        ("samples", c.samples),
        ("distinct paths", c.distinct_paths),
        ("trie nodes", c.trie_nodes),
        ("blocks", c.blocks),
        ("non-finite", c.nonfinite),
        ("negative", c.negative),
        ("dropped", c.dropped),
    ] {
        let _ = writeln!(out, "  {name:<15} {v:>14}");
    }
    let _ = writeln!(
        out,
        "{:<12} {:>14} {:>14} {:>7}",
        "bytes:", "decoded", "stored", "ratio"
    );
    let ratio = |raw: u64, stored: u64| {
        if stored == 0 {
            "-".to_string()
        } else {
            format!("{:.2}", raw as f64 / stored as f64)
        }
    };
    for (i, name) in SEGMENT_NAMES.iter().enumerate() {
        let _ = writeln!(
            out,
            "  {name:<10} {:>14} {:>14} {:>7}",
            sizes.raw[i],
            sizes.stored[i],
            ratio(sizes.raw[i], sizes.stored[i])
        );
    }
    let _ = writeln!(
        out,
        "  {:<10} {total_raw:>14} {total_stored:>14} {:>7}",
        "total",
        ratio(total_raw, total_stored)
    );
    let fmt_per = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2}"));
    let _ = writeln!(
        out,
        "bytes per entry: {} decoded, {} stored ({} for the whole file)",
        fmt_per(per_entry(total_raw, c.entries)),
        fmt_per(per_entry(total_stored, c.entries)),
        fmt_per(per_entry(reader.file_len(), c.entries))
    );
    let _ = writeln!(out, "labels:");
    for (kind, names) in [
        ("objects", &h.labels.objects),
        ("materials", &h.labels.materials),
        ("lights", &h.labels.lights),
    ] {
        let shown = if a.labels {
            names.len()
        } else {
            names.len().min(INFO_LABELS_SHOWN)
        };
        let mut line = names[..shown].join(", ");
        if shown < names.len() {
            line.push_str(&format!(
                ", … ({} more; --labels lists all)",
                names.len() - shown
            ));
        }
        let _ = writeln!(out, "  {kind} ({}): {line}", names.len());
    }
    for w in &warnings {
        let _ = writeln!(out, "warning: {w}");
    }
    Ok(())
}

#[derive(Serialize)]
struct ProblemJson {
    block: Option<u32>,
    offset: u64,
    kind: &'static str,
    message: String,
}

impl From<&LogError> for ProblemJson {
    fn from(e: &LogError) -> Self {
        ProblemJson {
            block: e.block,
            offset: e.offset,
            kind: error_kind_name(&e.kind),
            message: e.kind.to_string(),
        }
    }
}

#[derive(Serialize)]
struct DamageJson {
    offset: u64,
    why: String,
}

#[derive(Serialize)]
struct SalvageJson {
    intact_blocks: usize,
    blocks: Vec<BlockIndexEntry>,
    damaged: Vec<DamageJson>,
    footer_ok: bool,
    missing_pixels: u64,
    pixels: u64,
}

#[derive(Serialize)]
struct VerifyJson {
    path: String,
    ok: bool,
    blocks_checked: usize,
    entries: u64,
    problems: Vec<ProblemJson>,
    open_error: Option<ProblemJson>,
    salvage: Option<SalvageJson>,
    salvage_error: Option<ProblemJson>,
    /// The path-space index next to the log: always present, `null` when none was checked
    /// (there is no `LOG.pidx`, or the log does not open strictly, so it cannot be checked
    /// against it).
    index: Option<IndexVerifyJson>,
}

#[derive(Serialize)]
struct IndexVerifyJson {
    path: String,
    ok: bool,
    problems: Vec<ProblemJson>,
}

/// One problem as a line: where, then what (the file is named once, above).
fn problem_line(e: &LogError) -> String {
    match e.block {
        Some(b) => format!("block {b} at byte {}: {}", e.offset, e.kind),
        // Not a log at all: what it starts with says it all, without a byte position.
        None if e.kind.is_wrong_file() => e.kind.to_string(),
        None if matches!(e.kind, LogErrorKind::Io(_)) && e.offset == 0 => e.kind.to_string(),
        None => format!("at byte {}: {}", e.offset, e.kind),
    }
}

/// Where a damaged log can still be read (`verify` has no `--salvage` of its own).
const SALVAGE_HINT: &str = "(eval, explain and strings with --salvage read its intact blocks)";

fn run_verify(a: VerifyArgs) -> Result<(), Failure> {
    let shown = a.log.display().to_string();
    let mut report = VerifyJson {
        path: shown.clone(),
        ok: false,
        blocks_checked: 0,
        entries: 0,
        problems: Vec::new(),
        open_error: None,
        salvage: None,
        salvage_error: None,
        index: None,
    };
    let mut text = Vec::new();
    match LogReader::open(&a.log) {
        Ok(reader) => {
            let v = reader.verify();
            report.ok = v.ok;
            report.blocks_checked = v.blocks_checked;
            report.entries = v.entries;
            report.problems = v.problems.iter().map(ProblemJson::from).collect();
            if v.ok {
                text.push(format!(
                    "ok: {} blocks, {} entries",
                    v.blocks_checked, v.entries
                ));
            } else {
                text.push(format!(
                    "FAILED: {shown}: {} problem{} in {} blocks",
                    v.problems.len(),
                    if v.problems.len() == 1 { "" } else { "s" },
                    v.blocks_checked
                ));
                for p in &v.problems {
                    text.push(format!("  {}", problem_line(p)));
                }
                if v.problems.iter().any(|p| p.block.is_some()) {
                    text.push(SALVAGE_HINT.into());
                }
            }
            let ix_path = pathlog::log::index::sidecar_path(&a.log);
            if ix_path.exists() {
                let ix_shown = ix_path.display().to_string();
                let problems = match pathlog::log::index::IndexReader::open(&ix_path, &reader) {
                    Ok(ix) => ix.verify(&reader),
                    Err(e) => vec![e],
                };
                if problems.is_empty() {
                    text.push(format!("index ok: {ix_shown}"));
                } else {
                    // The index is derived data: a stale or damaged one is a warning, the
                    // log's verdict (and the exit status) is the log's own.
                    text.push(format!(
                        "warning: index {ix_shown}: {} problem{} (eval ignores it; rebuild it \
                         with `pathlog index` or delete it)",
                        problems.len(),
                        if problems.len() == 1 { "" } else { "s" }
                    ));
                    for p in &problems {
                        text.push(format!("  {}", problem_line(p)));
                    }
                }
                report.index = Some(IndexVerifyJson {
                    path: ix_shown,
                    ok: problems.is_empty(),
                    problems: problems.iter().map(ProblemJson::from).collect(),
                });
            }
        }
        Err(e) => {
            if matches!(e.kind, LogErrorKind::Io(_)) {
                if a.json {
                    cli::print_json_open_error("path", &a.log, &e.to_string());
                }
                return Err(log_failure(&e));
            }
            report.open_error = Some(ProblemJson::from(&e));
            text.push(format!("FAILED: {shown}: {}", problem_line(&e)));
            // A file that is no log at all has nothing to salvage: no attempt, no noise.
            let salvaged = if e.kind.is_wrong_file() {
                None
            } else {
                Some(LogReader::open_salvage(&a.log))
            };
            match salvaged {
                None => {}
                Some(Ok((reader, s))) => {
                    let pixels = reader.header().counts.pixels;
                    text.push(format!(
                        "salvage: {} intact block{}, footer and index {}",
                        s.intact_blocks,
                        if s.intact_blocks == 1 { "" } else { "s" },
                        if s.footer_ok {
                            "intact"
                        } else {
                            "missing or damaged"
                        }
                    ));
                    for (b, h) in reader.blocks().iter().zip(reader.block_headers()) {
                        text.push(format!(
                            "  intact: block {} at byte {}: pixels {}..={} ({} pixels, {} \
                             entries)",
                            h.index, b.offset, b.first_pixel, b.last_pixel, b.n_pixels, b.n_entries
                        ));
                    }
                    for (off, why) in s.damaged.iter().take(MAX_DAMAGED_LINES) {
                        text.push(format!("  damaged: at byte {off}: {why}"));
                    }
                    if let Some(rest) = s.damaged.get(MAX_DAMAGED_LINES..) {
                        if let (Some(first), Some(last)) = (rest.first(), rest.last()) {
                            text.push(format!(
                                "  … {} more damaged regions, bytes {}..={} (--json lists \
                                 them all)",
                                rest.len(),
                                first.0,
                                last.0
                            ));
                        }
                    }
                    text.push(format!("missing pixels: {} of {pixels}", s.missing_pixels));
                    text.push(SALVAGE_HINT.into());
                    report.blocks_checked = s.intact_blocks + s.damaged.len();
                    report.entries = reader.blocks().iter().map(|b| b.n_entries).sum();
                    report.salvage = Some(SalvageJson {
                        intact_blocks: s.intact_blocks,
                        blocks: reader.blocks().to_vec(),
                        damaged: s
                            .damaged
                            .iter()
                            .map(|(offset, why)| DamageJson {
                                offset: *offset,
                                why: why.clone(),
                            })
                            .collect(),
                        footer_ok: s.footer_ok,
                        missing_pixels: s.missing_pixels,
                        pixels,
                    });
                }
                Some(Err(e)) => {
                    text.push(format!("salvage impossible: {}", problem_line(&e)));
                    report.salvage_error = Some(ProblemJson::from(&e));
                }
            }
        }
    }
    let mut out = std::io::stdout().lock();
    if a.json {
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&report).expect("serialisable")
        );
    } else {
        for line in &text {
            let _ = writeln!(out, "{line}");
        }
    }
    let not_a_log = matches!(&report.open_error, Some(p) if p.kind == "bad_magic");
    if report.ok {
        Ok(())
    } else {
        Err(Failure {
            message: if not_a_log {
                format!("error: {shown} is not a pathlog log")
            } else {
                format!("error: {shown} is damaged")
            },
            bad_input: false,
        })
    }
}
