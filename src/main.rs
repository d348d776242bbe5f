//! The `pathlog` command line: argument parsing and printing only; the work is in the
//! library.

use std::io::Write;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
use serde::Serialize;

use pathlog::diag::{ParseError, Warning};
use pathlog::event::{Alphabet, EventString};
use pathlog::lpe::{self, CompileOptions, Dialect, LpeSet, LpeSpec, presets};

/// Exit status for malformed input (expression, path, preset name).
const EXIT_BAD_INPUT: u8 = 2;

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
    /// Dialect of the expression.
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
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Check(a) => run_check(a),
        Command::Translate(a) => run_translate(a),
        Command::Presets(a) => run_presets(a),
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

/// The expression text and its display name: a preset or the given text.
fn expression_text(
    preset: &Option<String>,
    expr: Option<&str>,
) -> Result<(String, String), Failure> {
    match (preset, expr) {
        (Some(p), _) => {
            let r = presets::resolve(p).map_err(|e| bad_input(e.to_string()))?;
            Ok((r.expr, r.name))
        }
        (None, Some(e)) => Ok((e.to_string(), e.to_string())),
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
    let (text, name) = expression_text(&a.expr.preset, expr_arg)?;
    let dialect: Dialect = a.expr.dialect.into();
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
        lights: (!a.expr.lights.is_empty()).then(|| a.expr.lights.clone()),
    };
    let compiled = LpeSet::compile(&[spec], &alphabet, &CompileOptions::default())
        .map_err(|e| bad_input(e.to_string()))?;
    let mut warnings = parsed.warnings;
    warnings.extend(compiled.warnings);
    print_warnings(&warnings, &text);
    let set = compiled.set;
    let mut rows = Vec::new();
    for p in &paths {
        let matched = set.matches_one(0, p.events());
        let explain = if a.explain && !matched {
            let ex = set
                .explain(0, p.events(), &alphabet)
                .map_err(|e| bad_input(e.to_string()))?;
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
    let (text, name) = expression_text(&a.expr.preset, a.expression.as_deref())?;
    let dialect: Dialect = a.expr.dialect.into();
    let parsed = lpe::parse::parse(&text, dialect)?;
    let mut alphabet = Alphabet::new();
    lpe::add_labels_of(&parsed.expr, &mut alphabet);
    for l in &a.expr.lights {
        alphabet.lights.intern(l);
    }
    let tree = lpe::ast::print(&parsed.expr, dialect);
    let spec = LpeSpec {
        name,
        expr: parsed.expr,
        lights: (!a.expr.lights.is_empty()).then(|| a.expr.lights.clone()),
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
