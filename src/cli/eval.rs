//! `pathlog eval`, `explain`, `strings`.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};
use serde::Serialize;

use pathlog::diag::Warning;
use pathlog::eval::spec::{ExprList, NamedExpr, SpecError};
use pathlog::eval::{
    self, EvalError, EvalOptions, Evaluation, ImagePool, LayerStats, MissingPixels, NodeMatches,
    Normalise, PixelRect, StringSort,
};
use pathlog::event::Alphabet;
use pathlog::image::{self, Compression, ExrOptions, Layer};
use pathlog::log::{LogError, LogErrorKind, LogReader, SalvageReport};
use pathlog::lpe::{CompileOptions, Dialect, LpeSet, LpeSpec};

use super::file_identity;
use crate::{DialectArg, Failure, bad_input};

/// Missing-pixel ranges written into the EXR header at most (the count is always written).
const MAX_RANGES_IN_HEADER: usize = 64;

#[derive(Clone, Copy, ValueEnum)]
pub enum CompressionArg {
    None,
    Rle,
    Zip,
    Piz,
}

impl From<CompressionArg> for Compression {
    fn from(c: CompressionArg) -> Compression {
        match c {
            CompressionArg::None => Compression::None,
            CompressionArg::Rle => Compression::Rle,
            CompressionArg::Zip => Compression::Zip,
            CompressionArg::Piz => Compression::Piz,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SortArg {
    /// Largest luminance energy first.
    Energy,
    /// Most entries first.
    Count,
    /// Fewest events first.
    Length,
}

impl From<SortArg> for StringSort {
    fn from(s: SortArg) -> StringSort {
        match s {
            SortArg::Energy => StringSort::Energy,
            SortArg::Count => StringSort::Count,
            SortArg::Length => StringSort::Length,
        }
    }
}

/// Options shared by the three commands: how a log is opened and pixels are formed.
#[derive(Args)]
pub struct LogOpts {
    /// Evaluate a damaged or unfinished log: only its intact blocks are read and the output
    /// says which pixels are missing. Without it such a log is an error.
    #[arg(long)]
    salvage: bool,
    /// Pixel values are the plain sums of their contributions, not the mean per sample
    /// (sum divided by the pixel's sample count, the default).
    #[arg(long)]
    sum: bool,
}

impl LogOpts {
    fn normalise(&self) -> Normalise {
        if self.sum {
            Normalise::Sum
        } else {
            Normalise::MeanPerSample
        }
    }
}

#[derive(Args)]
#[command(
    long_about = "Evaluate Light Path Expressions from one or more logs into multi-layer EXR \
images, without re-rendering.\n\n\
Every distinct path of a log is matched once (the path trie is walked parent before child), \
then one parallel pass over the log's blocks adds each contribution to every expression it \
matches, per pixel in f64, written as f32 (or f16 with --half). When the log has a \
path-space index (LOG.pidx, made by `render` or `pathlog index`), the pass reads its \
per-pixel sums instead wherever every expression is decided, and the log's entries only for \
the other pixels: the same images, in a fraction of the time (--index). Pixel values are the mean \
per sample (the sum divided by the pixel's sample count), as the renderer's own image; \
--sum writes plain sums.\n\n\
Expressions: --lpe EXPR[=name] (default names lpe1, lpe2, … in order), --preset NAME[=name] \
(named after the preset; `indirect_object:floor` becomes indirect_object_floor), and \
--lpe-file FILE, a TOML file of [[lpe]] entries with `name`, `expr` or `preset`, optional \
`lights = [..]` and `dialect` (a `.json` file with the same fields works too). --lights \
applies to every expression that has no light set of its own. Names must be EXR-layer-safe: \
ASCII letters, digits, `_` and `-`, starting with a letter or `_`; `beauty` is reserved. \
Layers (in the EXR, pathlog.layers and the report) follow the command line: --lpe, --preset \
and --lpe-file in the order given, interleaved, a file's entries in file order.\n\n\
Output: one single-part EXR per log with channels name.R, name.G, name.B per expression (and \
beauty.R/G/B with --beauty, the sum of every contribution). Header string attributes: \
pathlog.log (the source log), pathlog.layers (the layer names in order), and per layer \
pathlog.layer.NAME.expr, .dialect, .lights (`*` = every light) and .source; with --salvage, \
pathlog.missing_pixels.\n\n\
Per expression it reports the share of the beauty's energy (Rec. 709 luminance) it \
captured, the distinct paths of the log it matches, its entries and the non-finite (NaN/inf) \
entries skipped — those never reach an image. Labels and lights the log lacks are warned \
about.\n\n\
Batch: with several logs, --out-dir DIR gets DIR/<log name>.exr for each; a log that fails \
is reported and the others go on; the exit status is 1 if any failed. Logs are evaluated one \
after the other (--jobs threads each); memory holds one log's images, which the next log of the \
same size reuses (faster than fresh memory). A progress bar is shown on stderr when it is a \
terminal (not with --json).",
    after_help = "Examples:\n  pathlog eval frame.plog --preset gi --preset direct_diffuse --out frame_lpe.exr\n  \
pathlog eval frame.plog --lpe \"C<RD>L=direct\" --lpe \"C.*'floor'.*L=floor\" --beauty --out a.exr\n  \
pathlog eval frames/*.plog --lpe-file aovs.toml --out-dir exr/ --jobs 8\n  \
pathlog eval frame.plog --lpe 'C.*L=key' --lights key --half --compression zip --out key.exr\n  \
pathlog eval --json frame.plog --preset gi --out gi.exr | jq '.logs[0].layers'\n\n\
An aovs.toml:\n  [[lpe]]\n  preset = \"gi\"\n  [[lpe]]\n  name = \"key_direct\"\n  expr = \"C<RD>L\"\n  lights = [\"key\"]\n\n\
Exit status: 0 success, 1 a log failed (the others are still written), 2 malformed command \
line, expression, preset or LPE file, 130 interrupted (Ctrl-C, SIGTERM, SIGHUP: the EXR being \
written is removed, the file under its name untouched; EXRs already written are kept)."
)]
pub struct EvalArgs {
    /// The log files.
    #[arg(value_name = "LOG", required = true)]
    logs: Vec<PathBuf>,
    /// An expression, optionally named: `C<RD>L=direct`. Repeatable.
    #[arg(long = "lpe", value_name = "EXPR[=name]", allow_hyphen_values = true)]
    lpes: Vec<String>,
    /// A preset (see `pathlog presets`), optionally named: `gi=indirect`. Repeatable.
    #[arg(long = "preset", value_name = "NAME[=name]")]
    presets: Vec<String>,
    /// A TOML (or .json) file of [[lpe]] entries: name, expr or preset, lights, dialect.
    /// Repeatable.
    #[arg(long = "lpe-file", value_name = "FILE")]
    lpe_files: Vec<PathBuf>,
    /// Light select for every expression without its own: only these lights' contributions
    /// count (comma-separated); paths ending in O or B are never filtered.
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    lights: Vec<String>,
    /// Dialect of --lpe expressions (and of LPE file entries without `dialect`).
    #[arg(long, value_enum, default_value = "vray")]
    dialect: DialectArg,
    /// The EXR to write (one log only). An existing image is replaced, except a beauty
    /// image written by `pathlog render` and the inputs (logs, indexes, LPE files).
    #[arg(long, value_name = "OUT.exr", conflicts_with = "out_dir")]
    out: Option<PathBuf>,
    /// Folder for one EXR per log, named after the log (created if missing): `frame.plog`
    /// gives `DIR/frame.exr` (refused if that is the render's beauty image).
    #[arg(long, value_name = "DIR")]
    out_dir: Option<PathBuf>,
    /// Write half-float channels (values above 65504 become infinite).
    #[arg(long)]
    half: bool,
    /// EXR compression, all lossless. rle (default) writes a 1080p layer in ~0.06–0.08 s;
    /// zip gives files ~25 % smaller, piz about as large as rle, both ~4× slower to write.
    #[arg(long, value_enum, default_value = "rle")]
    compression: CompressionArg,
    /// Also write the beauty layer (beauty.R/G/B): every contribution.
    #[arg(long)]
    beauty: bool,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// Use the log's path-space index (`LOG.pidx`, made by `render` or `pathlog index`):
    /// `auto` uses it when present, valid and expected to be faster (a stale or damaged one
    /// is warned about and ignored; one with more than a quarter as many records as the log has
    /// entries is ignored with a note), `off` never, `require` always and fails without a
    /// valid one. Results are the same either way.
    #[arg(long, value_enum, default_value = "auto", value_name = "MODE")]
    index: IndexMode,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    log: LogOpts,
    /// Where each --lpe, --preset and --lpe-file stood on the command line, in command-line
    /// order (set from the parsed matches by [`EvalArgs::with_order`]).
    #[arg(skip)]
    order: Vec<ExprArg>,
}

/// One expression argument of `eval`: which option, and its place among that option's
/// values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ExprArg {
    Lpe(usize),
    Preset(usize),
    File(usize),
}

impl EvalArgs {
    /// Records the command-line order of the expression options from the matches `self`
    /// was parsed from, so that layers follow it.
    pub fn with_order(mut self, m: &clap::ArgMatches) -> EvalArgs {
        let mut at: Vec<(usize, ExprArg)> = Vec::new();
        for id in ["lpes", "presets", "lpe_files"] {
            let Some(indices) = m.indices_of(id) else {
                continue;
            };
            at.extend(indices.enumerate().map(|(k, i)| {
                let x = match id {
                    "lpes" => ExprArg::Lpe(k),
                    "presets" => ExprArg::Preset(k),
                    _ => ExprArg::File(k),
                };
                (i, x)
            }));
        }
        at.sort_by_key(|&(i, _)| i);
        self.order = at.into_iter().map(|(_, x)| x).collect();
        self
    }

    /// The expression options in command-line order; without recorded positions (built
    /// without [`EvalArgs::with_order`]), every --lpe, then every --preset, then every
    /// --lpe-file.
    fn expr_order(&self) -> Vec<ExprArg> {
        let n = self.lpes.len() + self.presets.len() + self.lpe_files.len();
        if self.order.len() == n {
            return self.order.clone();
        }
        (0..self.lpes.len())
            .map(ExprArg::Lpe)
            .chain((0..self.presets.len()).map(ExprArg::Preset))
            .chain((0..self.lpe_files.len()).map(ExprArg::File))
            .collect()
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum IndexMode {
    /// Use `LOG.pidx` if it is there and was built for this log.
    Auto,
    /// Evaluate from the log alone.
    Off,
    /// Fail unless a valid index is there.
    Require,
}

/// One expression for explain and strings.
#[derive(Args)]
pub struct OneExpr {
    /// The expression.
    #[arg(long = "lpe", value_name = "EXPR", allow_hyphen_values = true)]
    lpe: Option<String>,
    /// A preset instead of an expression.
    #[arg(long, value_name = "NAME", conflicts_with = "lpe")]
    preset: Option<String>,
    /// Light select of the expression (comma-separated light names); needs --lpe or
    /// --preset.
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    lights: Vec<String>,
    /// Dialect of the expression (a --preset is always its V-Ray text).
    #[arg(long, value_enum, default_value = "vray")]
    dialect: DialectArg,
}

impl OneExpr {
    fn given(&self) -> bool {
        self.lpe.is_some() || self.preset.is_some()
    }

    fn list(&self) -> Result<ExprList, Failure> {
        let mut l = ExprList::new();
        let lights = light_select(&self.lights);
        let r = match (&self.lpe, &self.preset) {
            (Some(e), _) => l.add_expr(e, Some("lpe"), self.dialect.into(), lights),
            (None, Some(p)) => l.add_preset(p, None, lights),
            (None, None) => Err(SpecError::Empty),
        };
        r.map_err(spec_failure)?;
        let (specs, _) = l.parse().map_err(spec_failure)?;
        check_compilable(&l.items, &specs)?;
        Ok(l)
    }
}

#[derive(Args)]
#[command(
    long_about = "Show which event strings the light of a pixel, a region or the whole image \
came from, and why an expression took each of them or not.\n\n\
For each distinct string with contributions in the area, by energy: its RGB (mean per \
sample, summed over the area's pixels), luminance energy, share of the area's total, and \
whether the expression matches. For a string that does not match: the event where the \
expression failed (the first event after which no completion can match) and what the \
expression could accept there instead. A summary line gives the energy captured against \
the total and the strings matched against the total; a warning follows when non-finite \
(NaN/inf) entries were skipped (as in eval, they are in no figure; `nonfinite_skipped` in \
--json).\n\n\
--region X0,Y0,X1,Y1 has exclusive ends, like a crop window: 0,0,2,2 is four pixels. \
Paths are printed in LPE notation; pass one to `pathlog check --explain` to explore it.",
    after_help = "Examples:\n  pathlog explain frame.plog --lpe 'C<RD>L' --pixel 120,88\n  \
pathlog explain frame.plog --preset gi --region 0,0,64,64 --top 5\n  \
pathlog explain frame.plog --lpe 'C.*L' --lights key --json\n\n\
Exit status: 0 success, 1 the log cannot be read, 2 malformed command line or expression."
)]
pub struct ExplainArgs {
    /// The log file.
    #[arg(value_name = "LOG")]
    log: PathBuf,
    #[command(flatten)]
    expr: OneExpr,
    /// The pixel X,Y.
    #[arg(long, value_name = "X,Y", conflicts_with = "region")]
    pixel: Option<String>,
    /// The region X0,Y0,X1,Y1 (exclusive ends).
    #[arg(long, value_name = "X0,Y0,X1,Y1")]
    region: Option<String>,
    /// Show at most N strings (the summary counts all).
    #[arg(long, value_name = "N", default_value_t = 20)]
    top: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    opts: LogOpts,
}

#[derive(Args)]
#[command(
    long_about = "List the distinct event strings of a log with their total energy (Rec. 709 \
luminance of the summed mean-per-sample RGB), share and entry counts; with --lpe or \
--preset only the strings the expression matches (with the captured share). Non-finite \
(NaN/inf) entries are in no figure: a warning line counts them when there are any \
(`nonfinite_skipped` in --json).",
    after_help = "Examples:\n  pathlog strings frame.plog --top 10\n  \
pathlog strings frame.plog --lpe 'C<RD>.+L' --sort count\n  \
pathlog strings frame.plog --sort length --json\n\n\
Exit status: 0 success, 1 the log cannot be read, 2 malformed command line or expression."
)]
pub struct StringsArgs {
    /// The log file.
    #[arg(value_name = "LOG")]
    log: PathBuf,
    #[command(flatten)]
    expr: OneExpr,
    /// Show at most N strings (default: all).
    #[arg(long, value_name = "N")]
    top: Option<usize>,
    /// Order of the rows.
    #[arg(long, value_enum, default_value = "energy")]
    sort: SortArg,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    opts: LogOpts,
}

fn spec_failure(e: SpecError) -> Failure {
    bad_input(e.to_string())
}

fn failure(message: String) -> Failure {
    Failure {
        message: format!("error: {message}"),
        bad_input: false,
    }
}

fn eval_failure(e: &EvalError) -> Failure {
    failure(e.to_string())
}

fn print_warnings(warnings: &[Warning]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
}

/// Opens a log strictly; with `salvage`, falls back to salvaging it, and checks the blocks
/// of a log that opens strictly (a damaged block is found only when read).
fn open_log(path: &Path, salvage: bool) -> Result<(LogReader, Option<SalvageReport>), LogError> {
    match LogReader::open(path) {
        Ok(r) if salvage => Ok(r.salvage_blocks()),
        Ok(r) => Ok((r, None)),
        Err(e) if salvage => match LogReader::open_salvage(path) {
            Ok((r, rep)) => Ok((r, Some(rep))),
            Err(_) => Err(e),
        },
        Err(e) => Err(e),
    }
}

const SALVAGE_HINT: &str =
    "(if the log is damaged or unfinished, --salvage evaluates its intact blocks)";

fn open_failure(path: &Path, e: &LogError, salvage: bool) -> String {
    // A file that cannot be read at all (missing, a folder, no permission) is not damaged;
    // one that is no log at all (an EXR, an empty file) has nothing to salvage; nor has a
    // log whose header is lost. The hint is given only where salvage would read something.
    if salvage
        || matches!(e.kind, LogErrorKind::Io(_))
        || e.kind.is_wrong_file()
        || LogReader::open_salvage(path).is_err()
    {
        e.to_string()
    } else {
        format!("{e}\n{SALVAGE_HINT}")
    }
}

/// An evaluation's error; a damaged block of the log (found only when read: a checksum
/// mismatch, a block that does not decode) gets the `--salvage` hint, as a log that does
/// not open does. An index's damage gets none: salvage reads logs, not indexes.
fn pass_failure(e: &EvalError, reader: &LogReader, salvage: bool) -> String {
    match e {
        EvalError::Log(le)
            if !salvage
                && le.block.is_some()
                && le.path.as_deref() == Some(&*reader.path().display().to_string())
                && !matches!(
                    le.kind,
                    LogErrorKind::Io(_)
                        | LogErrorKind::Usage(_)
                        | LogErrorKind::Cancelled
                        | LogErrorKind::StaleIndex(_)
                ) =>
        {
            format!("{e}\n{SALVAGE_HINT}")
        }
        _ => e.to_string(),
    }
}

/// The failure of explain and strings when the log cannot be opened (with `json`, also
/// printed as a JSON object).
fn open_error(log: &Path, e: &LogError, salvage: bool, json: bool) -> Failure {
    let message = open_failure(log, e, salvage);
    if json {
        super::print_json_open_error("log", log, &message);
    }
    failure(message)
}

fn parse_pair(s: &str, what: &str) -> Result<Vec<u32>, Failure> {
    s.split(',')
        .map(|p| {
            p.trim().parse::<u32>().map_err(|e| match e.kind() {
                std::num::IntErrorKind::PosOverflow => bad_input(format!(
                    "{what} `{s}`: `{p}` is too large (at most {})",
                    u32::MAX
                )),
                _ => bad_input(format!(
                    "{what} `{s}`: `{p}` is not a non-negative whole number"
                )),
            })
        })
        .collect()
}

fn dialect_name(d: Dialect) -> &'static str {
    match d {
        Dialect::VRay => "vray",
        Dialect::Osl => "osl",
    }
}

/// An expression shortened for quoting in a message.
fn quoted_expr(text: &str) -> String {
    const MAX: usize = 60;
    match text.char_indices().nth(MAX) {
        None => text.to_string(),
        Some((i, _)) => format!("{}…", &text[..i]),
    }
}

/// Compiles each expression over its own labels before any log is read, so that one too
/// large for any log is the usage error (exit 2) it is, quoted, not one failure per log.
fn check_compilable(items: &[NamedExpr], specs: &[LpeSpec]) -> Result<(), Failure> {
    let opts = CompileOptions {
        lint: false,
        ..CompileOptions::default()
    };
    for (item, spec) in items.iter().zip(specs) {
        let mut alphabet = Alphabet::new();
        pathlog::lpe::add_labels_of(&spec.expr, &mut alphabet);
        for l in spec.lights.iter().flatten() {
            alphabet.lights.intern(l);
        }
        let quoted = LpeSpec {
            name: quoted_expr(&item.text),
            ..spec.clone()
        };
        if let Err(e) = LpeSet::compile(std::slice::from_ref(&quoted), &alphabet, &opts) {
            return Err(bad_input(e.to_string()));
        }
    }
    Ok(())
}

fn compile_one(
    reader: &LogReader,
    list: &ExprList,
) -> Result<(Vec<LpeSpec>, eval::Prepared), Failure> {
    let (specs, mut warnings) = list.parse().map_err(spec_failure)?;
    let log = reader.path().display().to_string();
    let prepared = eval::compile_for(&specs, reader.alphabet(), &log).map_err(|e| match e {
        EvalError::Compile { .. } => bad_input(e.to_string()),
        other => eval_failure(&other),
    })?;
    // explain and strings take one expression the user did not name (its internal name
    // is `lpe`): its warnings name it by its text, as `check` does; a preset by its name.
    warnings.extend(prepared.warnings.iter().cloned().map(|mut w| {
        if let Some(x) = list.items.iter().find(|x| {
            w.expression.as_deref() == Some(&*x.name)
                && matches!(x.source, pathlog::eval::ExprSource::Expr(_))
        }) {
            w.expression = Some(x.text.clone());
        }
        w
    }));
    print_warnings(&warnings);
    Ok((specs, prepared))
}

// ---------------------------------------------------------------------------------------
// eval

#[derive(Serialize)]
struct LayerJson<'a> {
    name: &'a str,
    expression: &'a str,
    source: &'a pathlog::eval::ExprSource,
    dialect: &'static str,
    lights: Option<&'a [String]>,
    #[serde(flatten)]
    stats: &'a LayerStats,
}

#[derive(Serialize)]
struct LogJson<'a> {
    log: String,
    ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    out: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    width: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    height: Option<u32>,
    layers: Vec<LayerJson<'a>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    beauty: Option<LayerStats>,
    entries: u64,
    nonfinite_skipped: u64,
    pixels_without_samples: u64,
    salvaged: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    missing_pixels: Option<MissingPixels>,
    /// The path-space index used (null: evaluated from the log alone).
    index: Option<pathlog::eval::IndexUse>,
    warnings: Vec<String>,
    seconds: f64,
    /// Of `seconds`: opening the log (and its index) and compiling, the evaluation itself,
    /// and writing the EXR.
    open_seconds: f64,
    eval_seconds: f64,
    write_seconds: f64,
}

#[derive(Serialize)]
struct EvalJson<'a> {
    logs: Vec<LogJson<'a>>,
    ok: usize,
    failed: usize,
}

/// What one log produced.
struct LogOutcome {
    out: PathBuf,
    eval: Evaluation,
    warnings: Vec<Warning>,
    /// Notes on the index (a stale one ignored, …).
    notes: Vec<String>,
    seconds: f64,
    open_seconds: f64,
    eval_seconds: f64,
    write_seconds: f64,
}

/// A usage error when an image would be written over one of the inputs (a log, its index,
/// an LPE file) or over a beauty image `pathlog render` wrote, whose reference layers only a
/// new render could make again.
fn refuse_overwriting_inputs(
    logs: &[PathBuf],
    lpe_files: &[PathBuf],
    outs: &[PathBuf],
) -> Result<(), Failure> {
    let mut inputs = Vec::new();
    for log in logs {
        let sidecar = pathlog::log::index::sidecar_path(log);
        for (input, what) in [(log, "the log"), (&sidecar, "the index of log")] {
            if let Some(id) = file_identity(input) {
                inputs.push((id, what, log));
            }
        }
    }
    for f in lpe_files {
        if let Some(id) = file_identity(f) {
            inputs.push((id, "the LPE file", f));
        }
    }
    for out in outs {
        let Some(id) = file_identity(out) else {
            continue;
        };
        if let Some((_, what, input)) = inputs.iter().find(|(i, _, _)| *i == id) {
            return Err(bad_input(format!(
                "the image {} would overwrite {what} {}: choose another --out or --out-dir",
                out.display(),
                input.display()
            )));
        }
        // Only a render's beauty carries `pathlog.scene`; an unreadable file is replaced.
        if let Ok(attrs) = pathlog::image::read_exr_attributes(out)
            && let Some(scene) = attrs.get("pathlog.scene")
        {
            return Err(bad_input(format!(
                "{} is the beauty image `pathlog render` wrote for {scene}; an evaluation \
                 would replace it and its reference layers: choose another --out or \
                 --out-dir (or delete it first)",
                out.display()
            )));
        }
    }
    Ok(())
}

use pathlog::eval::spec::light_select;

pub fn run_eval(a: EvalArgs) -> Result<(), Failure> {
    let dialect: Dialect = a.dialect.into();
    let lights = light_select(&a.lights);
    let mut list = ExprList::new();
    // Layers follow the command line: --lpe, --preset and --lpe-file interleaved as given.
    for x in a.expr_order() {
        match x {
            ExprArg::Lpe(k) => list.add_expr_arg(&a.lpes[k], dialect, lights.clone()),
            ExprArg::Preset(k) => list.add_preset_arg(&a.presets[k], lights.clone()),
            ExprArg::File(k) => {
                let f = &a.lpe_files[k];
                let file = pathlog::eval::LpeFile::read(f).map_err(spec_failure)?;
                list.add_file(&file, &f.display().to_string(), dialect, &lights)
            }
        }
        .map_err(spec_failure)?;
    }
    if list.items.is_empty() {
        // `pathlog eval frame.plog 'C.*L'`: the expression was taken for a second log.
        if let Some(text) = a
            .logs
            .iter()
            .filter(|l| !l.exists())
            .filter_map(|l| l.to_str())
            .find(|t| pathlog::lpe::parse::parse(t, dialect).is_ok())
        {
            return Err(bad_input(format!(
                "no expressions given: `{text}` is no file but reads as an expression; \
                 expressions are given with --lpe: --lpe '{text}'"
            )));
        }
    }
    let (specs, parse_warnings) = list.parse().map_err(spec_failure)?;
    check_compilable(&list.items, &specs)?;
    if let Some(0) = a.jobs {
        return Err(bad_input("--jobs must be at least 1".into()));
    }

    // Where each log's image goes.
    let outs: Vec<PathBuf> = match (&a.out, &a.out_dir) {
        (Some(o), None) => {
            if a.logs.len() != 1 {
                return Err(bad_input(format!(
                    "--out names one image but {} logs were given: use --out-dir DIR",
                    a.logs.len()
                )));
            }
            vec![o.clone()]
        }
        (None, Some(d)) => {
            std::fs::create_dir_all(d)
                .map_err(|e| failure(format!("cannot create {}: {e}", d.display())))?;
            let mut outs: Vec<PathBuf> = Vec::new();
            for l in &a.logs {
                let stem = l
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "log".into());
                let o = d.join(format!("{stem}.exr"));
                if outs.contains(&o) {
                    return Err(bad_input(format!(
                        "two logs would both be written to {} (rename one)",
                        o.display()
                    )));
                }
                outs.push(o);
            }
            outs
        }
        _ => return Err(bad_input("give --out OUT.exr or --out-dir DIR".into())),
    };
    refuse_overwriting_inputs(&a.logs, &a.lpe_files, &outs)?;
    print_warnings(&parse_warnings);

    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(j) = a.jobs {
        builder = builder.num_threads(j);
    }
    let pool = builder
        .build()
        .map_err(|e| failure(format!("cannot start worker threads: {e}")))?;

    let show_bar = !a.json && std::io::stderr().is_terminal() && a.logs.len() > 1;
    let bar = if show_bar {
        let b = indicatif::ProgressBar::new(a.logs.len() as u64);
        if let Ok(style) = indicatif::ProgressStyle::default_bar()
            .template("{bar:40} {pos}/{len} logs, {elapsed} elapsed, eta {eta} {msg}")
        {
            b.set_style(style);
        }
        b
    } else {
        indicatif::ProgressBar::hidden()
    };

    let opts = ExrOptions {
        half: a.half,
        compression: a.compression.into(),
    };
    let mut results: Vec<Result<LogOutcome, String>> = Vec::with_capacity(a.logs.len());
    let images = ImagePool::new();
    for (log, out) in a.logs.iter().zip(&outs) {
        bar.set_message(log.display().to_string());
        let r = pool.install(|| eval_one(log, out, &list.items, &specs, &a, &opts, &images));
        if !a.json {
            bar.suspend(|| report_text(log, &r, &list.items, a.beauty));
        }
        results.push(r);
        bar.inc(1);
    }
    bar.finish_and_clear();

    let failed = results.iter().filter(|r| r.is_err()).count();
    if a.json {
        let logs = a
            .logs
            .iter()
            .zip(&results)
            .map(|(log, r)| log_json(log, r, &list.items))
            .collect();
        let report = EvalJson {
            logs,
            ok: results.len() - failed,
            failed,
        };
        let mut out = std::io::stdout().lock();
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&report).expect("serialisable")
        );
    }
    if failed > 0 {
        return Err(Failure {
            message: format!(
                "error: {failed} of {} logs failed ({} written)",
                results.len(),
                results.len() - failed
            ),
            bad_input: false,
        });
    }
    Ok(())
}

fn eval_one(
    log: &Path,
    out: &Path,
    items: &[NamedExpr],
    specs: &[LpeSpec],
    a: &EvalArgs,
    opts: &ExrOptions,
    images: &ImagePool,
) -> Result<LogOutcome, String> {
    let t0 = Instant::now();
    let (reader, _salvage) =
        open_log(log, a.log.salvage).map_err(|e| open_failure(log, &e, a.log.salvage))?;
    let log_name = log.display().to_string();
    let prepared =
        eval::compile_for(specs, reader.alphabet(), &log_name).map_err(|e| e.to_string())?;
    let eval_opts = EvalOptions {
        allow_salvaged: a.log.salvage,
        normalise: a.log.normalise(),
        beauty_image: a.beauty,
        images: Some(images.clone()),
    };
    let mut notes = Vec::new();
    let sidecar = pathlog::log::index::sidecar_path(log);
    let index = match a.index {
        IndexMode::Off => None,
        _ if reader.is_salvaged() => {
            if a.index == IndexMode::Require {
                return Err(format!(
                    "{log_name}: the log was salvaged; its index (if any) cannot be used"
                ));
            }
            None
        }
        IndexMode::Auto if !sidecar.exists() => None,
        mode => match pathlog::log::index::IndexReader::open(&sidecar, &reader) {
            Ok(ix) if mode == IndexMode::Auto && !ix.is_useful() => {
                notes.push(format!(
                    "{}: {} records for {} log entries, no faster than the log: evaluated \
                     from the log alone (--index require uses it anyway)",
                    sidecar.display(),
                    ix.header().records,
                    ix.header().entries + ix.header().nonfinite
                ));
                None
            }
            Ok(ix) => Some(ix),
            Err(e) if mode == IndexMode::Require => {
                return Err(format!("{e} (--index require)"));
            }
            Err(e) => {
                notes.push(format!("{e}; evaluated from the log alone"));
                None
            }
        },
    };
    let open_seconds = t0.elapsed().as_secs_f64();
    let t_eval = Instant::now();
    let mut ev = match &index {
        Some(ix) => {
            let matches = NodeMatches::build(&prepared.set, reader.trie());
            match eval::evaluate_indexed(&reader, ix, &prepared.set, &matches, &eval_opts) {
                // A damaged index block is found only when read: the index is derived data,
                // so `auto` evaluates from the log alone (docs/log-format.md §10).
                Err(EvalError::Log(e))
                    if a.index == IndexMode::Auto
                        && e.path.as_deref() == Some(&*ix.path().display().to_string()) =>
                {
                    notes.push(format!("{e}; evaluated from the log alone"));
                    eval::evaluate(&reader, &prepared.set, &eval_opts)
                }
                r => r,
            }
        }
        None => eval::evaluate(&reader, &prepared.set, &eval_opts),
    }
    .map_err(|e| pass_failure(&e, &reader, a.log.salvage))?;
    let eval_seconds = t_eval.elapsed().as_secs_f64();
    let t_write = Instant::now();

    let mut layers: Vec<Layer<'_>> = ev
        .layers
        .iter()
        .map(|l| Layer {
            name: Some(&l.name),
            pixels: &l.pixels,
        })
        .collect();
    if a.beauty {
        layers.push(Layer {
            name: Some("beauty"),
            pixels: &ev.beauty.pixels,
        });
    }
    let mut attrs: Vec<(String, String)> = vec![
        ("pathlog.log".into(), log_name.clone()),
        (
            "pathlog.software".into(),
            format!("pathlog {}", env!("CARGO_PKG_VERSION")),
        ),
        (
            "pathlog.normalise".into(),
            match eval_opts.normalise {
                Normalise::MeanPerSample => "mean_per_sample".into(),
                Normalise::Sum => "sum".into(),
            },
        ),
        (
            "pathlog.layers".into(),
            layers
                .iter()
                .filter_map(|l| l.name)
                .collect::<Vec<_>>()
                .join(","),
        ),
    ];
    for x in items {
        let key = |k: &str| format!("pathlog.layer.{}.{k}", x.name);
        attrs.push((key("expr"), x.text.clone()));
        attrs.push((key("dialect"), dialect_name(x.dialect).into()));
        attrs.push((
            key("lights"),
            x.lights
                .as_ref()
                .filter(|l| !l.is_empty())
                .map_or_else(|| "*".to_string(), |l| l.join(",")),
        ));
        attrs.push((
            key("source"),
            match &x.source {
                pathlog::eval::ExprSource::Expr(_) => "expr".into(),
                pathlog::eval::ExprSource::Preset(p) => format!("preset {p}"),
            },
        ));
    }
    if ev.salvaged {
        let mut s = format!("{}", ev.missing.count);
        for (lo, hi) in ev.missing.ranges.iter().take(MAX_RANGES_IN_HEADER) {
            s.push_str(&format!(" {lo}-{hi}"));
        }
        if ev.missing.ranges.len() > MAX_RANGES_IN_HEADER {
            s.push_str(" …");
        }
        attrs.push(("pathlog.missing_pixels".into(), s));
    }
    image::write_exr(out, ev.width, ev.height, &layers, &attrs, opts)
        .map_err(|e| format!("{e} (evaluated from {log_name})"))?;
    drop(layers);
    // The next log reuses the images (its pages are mapped already); the report keeps
    // only the figures, so a batch holds one log's images at a time.
    images.recycle(&mut ev);
    Ok(LogOutcome {
        out: out.to_path_buf(),
        eval: ev,
        warnings: prepared.warnings,
        notes,
        seconds: t0.elapsed().as_secs_f64(),
        open_seconds,
        eval_seconds,
        write_seconds: t_write.elapsed().as_secs_f64(),
    })
}

fn report_text(log: &Path, r: &Result<LogOutcome, String>, items: &[NamedExpr], beauty: bool) {
    let o = match r {
        Err(e) => {
            eprintln!("error: {e}");
            return;
        }
        Ok(o) => o,
    };
    for w in &o.warnings {
        eprintln!("warning: {}: {w}", log.display());
    }
    for n in &o.notes {
        eprintln!("warning: {n}");
    }
    let ev = &o.eval;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(
        out,
        "wrote {} ({} × {}, {} layer{}{}) from {} in {:.3} s",
        o.out.display(),
        ev.width,
        ev.height,
        ev.layers.len(),
        if ev.layers.len() == 1 { "" } else { "s" },
        if beauty { " + beauty" } else { "" },
        log.display(),
        o.seconds
    );
    if let Some(ix) = &ev.index {
        let _ = writeln!(
            out,
            "  index {} (depth {}): {} of {} pixels from its sums, {} from the log",
            ix.path,
            ix.depth,
            ix.pixels_from_index,
            ix.pixels_from_index + ix.pixels_from_log,
            ix.pixels_from_log
        );
    }
    let w = ev
        .layers
        .iter()
        .map(|l| l.name.len())
        .max()
        .unwrap_or(0)
        .max(5);
    let _ = writeln!(
        out,
        "  {:w$}  {:>8}  {:>8}  {:>10}  {:>9}  expression",
        "layer", "share", "paths", "entries", "nonfinite"
    );
    for (l, x) in ev.layers.iter().zip(items) {
        let s = &l.stats;
        let lights = match &x.lights {
            Some(v) if !v.is_empty() => format!("  [lights {}]", v.join(",")),
            _ => String::new(),
        };
        let _ = writeln!(
            out,
            "  {:w$}  {:>7.3}%  {:>8}  {:>10}  {:>9}  {}{lights}",
            l.name,
            s.energy_share * 100.0,
            s.paths_matched,
            s.entries,
            s.nonfinite_skipped,
            x.text
        );
    }
    if ev.nonfinite_skipped > 0 {
        let _ = writeln!(
            out,
            "  warning: {} non-finite (NaN/inf) entries were skipped; no image contains them",
            ev.nonfinite_skipped
        );
    }
    if ev.pixels_without_samples > 0 {
        let _ = writeln!(
            out,
            "  warning: {} pixels have contributions but a sample count of 0 (written as sums)",
            ev.pixels_without_samples
        );
    }
    if ev.salvaged || ev.missing.count > 0 {
        let _ = writeln!(
            out,
            "  {}",
            missing_line(&ev.missing, "black in every layer")
        );
    }
}

/// `missing: N pixels (WHY); pixel ids a..=b, …` (the first 8 ranges).
/// The note of explain and strings (as eval's) when non-finite entries were skipped.
fn nonfinite_line(out: &mut impl Write, skipped: u64) {
    if skipped > 0 {
        let _ = writeln!(
            out,
            "warning: {skipped} non-finite (NaN/inf) entr{} skipped; no figure above \
             contains {}",
            if skipped == 1 { "y was" } else { "ies were" },
            if skipped == 1 { "it" } else { "them" }
        );
    }
}

fn missing_line(missing: &MissingPixels, why: &str) -> String {
    let ranges: Vec<String> = missing
        .ranges
        .iter()
        .take(8)
        .map(|(lo, hi)| format!("{lo}..={hi}"))
        .collect();
    format!(
        "missing: {} pixels ({why}){}{}",
        missing.count,
        if ranges.is_empty() {
            String::new()
        } else {
            format!("; pixel ids {}", ranges.join(", "))
        },
        if missing.ranges.len() > 8 {
            ", …"
        } else {
            ""
        }
    )
}

/// The pixels a salvaged log lost (`None` for a log read whole).
fn salvage_missing(reader: &LogReader) -> Option<MissingPixels> {
    reader.is_salvaged().then(|| eval::missing_pixels(reader))
}

fn log_json<'a>(
    log: &Path,
    r: &'a Result<LogOutcome, String>,
    items: &'a [NamedExpr],
) -> LogJson<'a> {
    match r {
        Err(e) => LogJson {
            log: log.display().to_string(),
            ok: false,
            out: None,
            error: Some(e.clone()),
            width: None,
            height: None,
            layers: Vec::new(),
            beauty: None,
            entries: 0,
            nonfinite_skipped: 0,
            pixels_without_samples: 0,
            salvaged: false,
            missing_pixels: None,
            index: None,
            warnings: Vec::new(),
            seconds: 0.0,
            open_seconds: 0.0,
            eval_seconds: 0.0,
            write_seconds: 0.0,
        },
        Ok(o) => {
            let ev = &o.eval;
            LogJson {
                log: log.display().to_string(),
                ok: true,
                out: Some(o.out.display().to_string()),
                error: None,
                width: Some(ev.width),
                height: Some(ev.height),
                layers: ev
                    .layers
                    .iter()
                    .zip(items)
                    .map(|(l, x)| LayerJson {
                        name: &l.name,
                        expression: &x.text,
                        source: &x.source,
                        dialect: dialect_name(x.dialect),
                        lights: x.lights.as_deref(),
                        stats: &l.stats,
                    })
                    .collect(),
                // The beauty's figures are always known, written as a layer or not.
                beauty: Some(ev.beauty.stats.clone()),
                entries: ev.entries,
                nonfinite_skipped: ev.nonfinite_skipped,
                pixels_without_samples: ev.pixels_without_samples,
                salvaged: ev.salvaged,
                missing_pixels: (ev.salvaged || ev.missing.count > 0).then(|| ev.missing.clone()),
                index: ev.index.clone(),
                warnings: o
                    .warnings
                    .iter()
                    .map(|w| w.to_string())
                    .chain(o.notes.iter().cloned())
                    .collect(),
                seconds: o.seconds,
                open_seconds: o.open_seconds,
                eval_seconds: o.eval_seconds,
                write_seconds: o.write_seconds,
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// explain

pub fn run_explain(a: ExplainArgs) -> Result<(), Failure> {
    if !a.expr.given() {
        return Err(bad_input(
            "no expression given (pass --lpe EXPR or --preset NAME)".into(),
        ));
    }
    let list = a.expr.list()?;
    let area = match (&a.pixel, &a.region) {
        (Some(p), _) => match parse_pair(p, "--pixel")?[..] {
            [x, y] => Some(PixelRect::pixel(x, y)),
            _ => return Err(bad_input(format!("--pixel `{p}`: write X,Y"))),
        },
        (None, Some(r)) => match parse_pair(r, "--region")?[..] {
            [x0, y0, x1, y1] => Some(PixelRect { x0, y0, x1, y1 }),
            _ => return Err(bad_input(format!("--region `{r}`: write X0,Y0,X1,Y1"))),
        },
        (None, None) => None,
    };
    let (reader, _) = open_log(&a.log, a.opts.salvage)
        .map_err(|e| open_error(&a.log, &e, a.opts.salvage, a.json))?;
    let (_, prepared) = compile_one(&reader, &list)?;
    let ex = eval::explain_area(
        &reader,
        &prepared.set,
        0,
        area,
        Some(a.top),
        a.opts.normalise(),
    )
    .map_err(|e| match e {
        EvalError::Usage { .. } => bad_input(e.to_string()),
        other => failure(pass_failure(&other, &reader, a.opts.salvage)),
    })?;
    let missing = salvage_missing(&reader);
    let mut out = std::io::stdout().lock();
    if a.json {
        #[derive(Serialize)]
        struct ExplainJson<'a> {
            log: String,
            expression: &'a str,
            lights: Option<&'a [String]>,
            salvaged: bool,
            #[serde(skip_serializing_if = "Option::is_none")]
            missing_pixels: Option<&'a MissingPixels>,
            #[serde(flatten)]
            explanation: &'a eval::AreaExplanation,
        }
        let item = &list.items[0];
        let j = ExplainJson {
            log: a.log.display().to_string(),
            expression: &item.text,
            lights: item.lights.as_deref(),
            salvaged: missing.is_some(),
            missing_pixels: missing.as_ref(),
            explanation: &ex,
        };
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&j).expect("serialisable")
        );
        return Ok(());
    }
    let r = ex.area;
    let what = if r.x1 - r.x0 == 1 && r.y1 - r.y0 == 1 {
        format!("pixel ({}, {})", r.x0, r.y0)
    } else {
        format!(
            "region x {}..{}, y {}..{} (exclusive ends)",
            r.x0, r.x1, r.y0, r.y1
        )
    };
    let _ = writeln!(
        out,
        "`{}` over {what} of {}: {} pixel{} in the log",
        list.items[0].text,
        a.log.display(),
        ex.pixels,
        if ex.pixels == 1 { "" } else { "s" }
    );
    if ex.strings == 0 {
        let _ = writeln!(out, "no contributions in this area");
    } else {
        let _ = writeln!(
            out,
            "  {:>7}  {:>11}  {:>35}  {:8}  path",
            "share", "energy", "rgb", "matched"
        );
    }
    for row in &ex.rows {
        let rgb = format!("{:.4e} {:.4e} {:.4e}", row.rgb[0], row.rgb[1], row.rgb[2]);
        let _ = writeln!(
            out,
            "  {:>6.2}%  {:>11.4e}  {:>35}  {:8}  {}",
            row.share * 100.0,
            row.energy,
            rgb,
            if row.matched { "yes" } else { "no" },
            row.path
        );
        if !row.matched {
            if row.excluded_by_light_select {
                let _ = writeln!(
                    out,
                    "           the path matches, but its light is not in the light select"
                );
            } else if let (Some(i), Some(ev)) = (row.failed_at, &row.failed_event) {
                let accept = if row.could_accept.is_empty() {
                    "nothing more (the path should have ended before it)".to_string()
                } else {
                    row.could_accept.join(" ")
                };
                let _ = writeln!(
                    out,
                    "           fails at event {} `{ev}`; the expression could accept there: \
                     {accept}",
                    i + 1
                );
            } else if ex.matches_nothing {
                let _ = writeln!(
                    out,
                    "           the expression matches no complete path over this log's labels"
                );
            }
        }
    }
    if (ex.rows.len() as u64) < ex.strings {
        let _ = writeln!(
            out,
            "  … {} more strings (--top N shows more)",
            ex.strings - ex.rows.len() as u64
        );
    }
    let share = if ex.total_energy != 0.0 {
        ex.captured_energy / ex.total_energy * 100.0
    } else {
        0.0
    };
    let _ = writeln!(
        out,
        "captured {share:.2}% of the energy ({:.4e} of {:.4e}); {} of {} strings matched",
        ex.captured_energy, ex.total_energy, ex.strings_matched, ex.strings
    );
    nonfinite_line(&mut out, ex.nonfinite_skipped);
    if let Some(m) = &missing {
        let _ = writeln!(out, "{}", missing_line(m, "not in the figures above"));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// strings

pub fn run_strings(a: StringsArgs) -> Result<(), Failure> {
    if !a.expr.given() && !a.expr.lights.is_empty() {
        return Err(bad_input(
            "--lights is the light select of an expression: give --lpe or --preset too \
             (e.g. --lpe 'C.*L' for every path ending at those lights)"
                .into(),
        ));
    }
    let list = if a.expr.given() {
        Some(a.expr.list()?)
    } else {
        None
    };
    let (reader, _) = open_log(&a.log, a.opts.salvage)
        .map_err(|e| open_error(&a.log, &e, a.opts.salvage, a.json))?;
    let prepared = match &list {
        Some(l) => Some(compile_one(&reader, l)?.1),
        None => None,
    };
    let matches = prepared
        .as_ref()
        .map(|p| NodeMatches::build(&p.set, reader.trie()));
    let totals = eval::node_totals(&reader, None, a.opts.normalise())
        .map_err(|e| failure(pass_failure(&e, &reader, a.opts.salvage)))?;
    let report = eval::strings(
        &reader,
        &totals,
        matches.as_ref().map(|m| (m, 0)),
        a.sort.into(),
        a.top,
    );
    let missing = salvage_missing(&reader);
    let mut out = std::io::stdout().lock();
    if a.json {
        #[derive(Serialize)]
        struct StringsJson<'a> {
            log: String,
            #[serde(skip_serializing_if = "Option::is_none")]
            expression: Option<&'a str>,
            salvaged: bool,
            #[serde(skip_serializing_if = "Option::is_none")]
            missing_pixels: Option<&'a MissingPixels>,
            #[serde(flatten)]
            report: &'a eval::StringsReport,
        }
        let j = StringsJson {
            log: a.log.display().to_string(),
            expression: list.as_ref().map(|l| l.items[0].text.as_str()),
            salvaged: missing.is_some(),
            missing_pixels: missing.as_ref(),
            report: &report,
        };
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&j).expect("serialisable")
        );
        return Ok(());
    }
    let _ = writeln!(
        out,
        "  {:>7}  {:>11}  {:>9}  {:>3}  path",
        "share", "energy", "entries", "len"
    );
    for row in &report.rows {
        let _ = writeln!(
            out,
            "  {:>6.2}%  {:>11.4e}  {:>9}  {:>3}  {}",
            row.share * 100.0,
            row.energy,
            row.entries,
            row.length,
            row.path
        );
    }
    let shown = report.rows.len() as u64;
    match (report.matched_strings, report.matched_energy) {
        (Some(ms), Some(me)) => {
            let share = if report.energy != 0.0 {
                me / report.energy * 100.0
            } else {
                0.0
            };
            let _ = writeln!(
                out,
                "{ms} of {} strings match ({share:.2}% of the energy); {shown} shown",
                report.strings
            );
        }
        _ => {
            let _ = writeln!(
                out,
                "{} distinct strings, {} entries; {shown} shown",
                report.strings, report.entries
            );
        }
    }
    nonfinite_line(&mut out, report.nonfinite_skipped);
    if let Some(m) = &missing {
        let _ = writeln!(out, "{}", missing_line(m, "not in the figures above"));
    }
    Ok(())
}
