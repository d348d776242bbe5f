//! `pathlog render`, `pathlog demo`.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use clap::{Args, ValueEnum};
use serde::Serialize;

use pathlog::eval::spec::{ExprList, SpecError, split_name};
use pathlog::image::{Compression, ExrOptions, Layer, write_exr};
use pathlog::log::format::{BlockCodec, ColourCodec, LogMode, ValuePolicy};
use pathlog::log::{RenderInfo, WriterOptions};
use pathlog::lpe::{Dialect, presets};
use pathlog::trace::render::{RenderError, RenderOptions, RenderOutput, compile_reference, render};
use pathlog::trace::scene::load_scene;
use pathlog::trace::world::World;

use crate::{Failure, bad_input};

#[derive(Clone, Copy, ValueEnum)]
pub enum LogModeArg {
    /// Per pixel, one entry per distinct path (lossless for every LPE).
    Aggregated,
    /// Every contribution with its sample index.
    Samples,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ColourArg {
    /// Exact f32 colours.
    F32,
    /// Half floats with an exact-f32 escape list for values f16 cannot hold.
    F16,
}

#[derive(Args)]
pub struct RenderArgs {
    /// The scene file (Mitsuba 3 XML).
    pub scene: PathBuf,
    /// The log to write (required unless --no-log).
    #[arg(long, short = 'o', value_name = "LOG")]
    pub out: Option<PathBuf>,
    /// Also write the beauty image (and the reference layers) to this EXR.
    #[arg(long, value_name = "EXR")]
    pub beauty: Option<PathBuf>,
    /// Samples per pixel (overrides the scene's sampler).
    #[arg(long)]
    pub spp: Option<u32>,
    /// Render only the samples A..B (indices, B exclusive) of the --spp samples per pixel.
    #[arg(long, value_name = "A..B", value_parser = parse_range)]
    pub samples: Option<(u32, u32)>,
    /// Longest path (Mitsuba's meaning: 1 = emitters seen directly, 2 = direct lighting,
    /// -1 = unbounded up to 1024).
    #[arg(long, allow_hyphen_values = true)]
    pub max_depth: Option<i32>,
    /// Random seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// What the log stores per pixel.
    #[arg(long, value_enum, default_value = "aggregated")]
    pub log_mode: LogModeArg,
    /// How the log stores colours.
    #[arg(long, value_enum, default_value = "f32")]
    pub codec: ColourArg,
    /// zstd level for the log's blocks and trie (default: raw, read in place).
    #[arg(long, value_name = "LEVEL")]
    pub zstd: Option<i32>,
    /// Leave non-finite and negative contributions out of the log (they are counted).
    #[arg(long)]
    pub drop_invalid: bool,
    /// Render without writing a log.
    #[arg(long)]
    pub no_log: bool,
    /// Do not build the log's path-space index. By default, after writing the log, render
    /// builds LOG.pidx (the default prefix depth; see `pathlog index`), which `pathlog eval`
    /// then reads: about 1–2 % of the render's time, 1–10 % of the log's size. With
    /// --no-index, an index left from an earlier log of the same name is removed.
    #[arg(long, conflicts_with = "no_log")]
    pub no_index: bool,
    /// Accumulate this expression (or preset) during the render into layer `name` of the
    /// beauty EXR; repeatable.
    #[arg(long, value_name = "EXPR[=name]")]
    pub reference_lpe: Vec<String>,
    /// Image width (overrides the film).
    #[arg(long)]
    pub width: Option<u32>,
    /// Image height (overrides the film).
    #[arg(long)]
    pub height: Option<u32>,
    /// Set a scene parameter: -D name=value.
    #[arg(short = 'D', value_name = "NAME=VALUE", value_parser = parse_define)]
    pub define: Vec<(String, String)>,
    /// Print a JSON summary on stdout instead of text.
    #[arg(long)]
    pub json: bool,
}

fn parse_range(s: &str) -> Result<(u32, u32), String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("`{s}`: expected A..B, e.g. 0..16"))?;
    let a: u32 = a
        .trim()
        .parse()
        .map_err(|_| format!("`{a}` is not a sample index"))?;
    let b: u32 = b
        .trim()
        .parse()
        .map_err(|_| format!("`{b}` is not a sample index"))?;
    if a >= b {
        return Err(format!("`{s}`: the range is empty"));
    }
    Ok((a, b))
}

fn parse_define(s: &str) -> Result<(String, String), String> {
    let (n, v) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected name=value"))?;
    if n.is_empty() || !n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return Err(format!("`{n}` is not a parameter name"));
    }
    Ok((n.to_string(), v.to_string()))
}

/// `EXPR[=name]` or `PRESET[=name]` (a preset when the text names one) into `list`.
fn add_reference(list: &mut ExprList, arg: &str) -> Result<(), Failure> {
    let (text, name) = split_name(arg);
    let text = text.trim();
    let looks_like_preset = text.chars().next().is_some_and(|c| c.is_ascii_lowercase())
        && text
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | ':' | ',' | '-'));
    // A known preset name (before any `:arguments`) is a preset, so a wrong argument count
    // gets the preset's own message rather than an expression's parse error.
    let base = text.split_once(':').map_or(text, |(n, _)| n).trim();
    let r = if looks_like_preset && presets::find(base).is_some() {
        list.add_preset(text, name, None)
    } else {
        list.add_expr(text, name, Dialect::VRay, None)
    };
    r.map_err(|e| bad_input(format!("--reference-lpe {arg}: {e}")))
}

/// A path in JSON as its display text (a path that is not UTF-8 fails serde's own
/// serialisation, which used to leave `--json` output empty).
fn lossy<S: serde::Serializer>(p: &Path, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&p.to_string_lossy())
}

fn lossy_opt<S: serde::Serializer>(p: &Option<PathBuf>, s: S) -> Result<S::Ok, S::Error> {
    match p {
        Some(p) => lossy(p, s),
        None => s.serialize_none(),
    }
}

#[derive(Serialize)]
struct LogJson {
    #[serde(serialize_with = "lossy")]
    path: PathBuf,
    bytes: u64,
    entries: u64,
    contributions: u64,
    distinct_paths: u64,
    trie_nodes: u64,
    bytes_per_entry: f64,
    /// Seconds of the log's finish by phase (they add up to `log_finish_seconds`, but for
    /// the few microseconds around them).
    finish_phases: pathlog::log::FinishTimes,
}

#[derive(Serialize)]
struct RenderJson {
    #[serde(serialize_with = "lossy")]
    scene: PathBuf,
    width: u32,
    height: u32,
    spp: u32,
    sample_range: (u32, u32),
    max_depth: i32,
    seed: u64,
    threads: usize,
    samples: u64,
    render_seconds: f64,
    /// The part of `render_seconds` spent finishing the log.
    log_finish_seconds: f64,
    samples_per_second: f64,
    rays: u64,
    shadow_rays: u64,
    contributions: u64,
    mean: [f64; 3],
    log: Option<LogJson>,
    #[serde(serialize_with = "lossy_opt")]
    beauty: Option<PathBuf>,
    reference_layers: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    index: Option<IndexJson>,
}

#[derive(Serialize)]
struct IndexJson {
    #[serde(serialize_with = "lossy")]
    path: PathBuf,
    bytes: u64,
    depth: u32,
    records: u64,
    seconds: f64,
}

/// Builds the index of the log `log` (at the default depth), timed.
fn build_log_index(log: &std::path::Path) -> Result<IndexJson, Failure> {
    let fail = |m: String| Failure {
        message: format!("error: {m}"),
        bad_input: false,
    };
    let t = Instant::now();
    let reader = pathlog::log::LogReader::open(log).map_err(|e| fail(e.to_string()))?;
    let path = pathlog::log::index::sidecar_path(log);
    let depth = pathlog::log::index::DEFAULT_DEPTH;
    let s = pathlog::log::index::build_index(&reader, depth, &path, &|_| {})
        .map_err(|e| fail(e.to_string()))?;
    Ok(IndexJson {
        path: s.path,
        bytes: s.file_len,
        depth,
        records: s.header.records,
        seconds: t.elapsed().as_secs_f64(),
    })
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Ctrl-C (or SIGTERM, SIGHUP) stops the render at the next tile, or its log's finish at the
/// next block, and removes the partial log. A second one exits at once (status 130), after
/// removing every temporary file of the process (the log's, its spill file, an index's or
/// EXR's being written: nothing is ever under a final name before it is complete).
fn install_ctrlc() {
    let _ = ctrlc::set_handler(|| {
        if INTERRUPTED.swap(true, Ordering::SeqCst) {
            super::exit_interrupted();
        }
    });
}

fn progress_bar(total: u64, hidden: bool) -> indicatif::ProgressBar {
    if hidden || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {percent:>3}% {human_pos}/{human_len} samples, {per_sec}, ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

fn mean(img: &[[f32; 3]]) -> [f64; 3] {
    let mut m = [0f64; 3];
    for p in img {
        for c in 0..3 {
            m[c] += f64::from(p[c]);
        }
    }
    m.map(|v| v / img.len().max(1) as f64)
}

/// A content hash of everything the scene was read from: the scene file, each included file
/// that defines an element, and each mesh file (in a fixed order; a file that cannot be read
/// leaves the hash empty). Overrides (`-D`) are in the header's `extra`.
fn scene_hash(desc: &pathlog::trace::scene::SceneDesc) -> String {
    use pathlog::trace::scene::ShapeKind;
    let mut files = vec![desc.source.clone()];
    let mut seen: std::collections::BTreeSet<PathBuf> = files.iter().cloned().collect();
    let located = std::iter::once(&desc.sensor.at.file)
        .chain(desc.bsdfs.iter().map(|b| &b.at.file))
        .chain(desc.shapes.iter().map(|s| &s.at.file))
        .chain(desc.emitters.iter().map(|e| &e.at.file));
    let meshes = desc.shapes.iter().filter_map(|s| match &s.kind {
        ShapeKind::Obj { path } | ShapeKind::Ply { path } => Some(path),
        _ => None,
    });
    for f in located.chain(meshes) {
        if seen.insert(f.clone()) {
            files.push(f.clone());
        }
    }
    let mut h = crc32fast::Hasher::new();
    for f in &files {
        match std::fs::read(f) {
            Ok(b) => {
                h.update(&(b.len() as u64).to_le_bytes());
                h.update(&b);
            }
            Err(_) => return String::new(),
        }
    }
    format!("crc32:{:08x}", h.finalize())
}

/// Refuses, before anything is rendered, outputs that would be lost or would destroy an
/// input: reference layers without a beauty EXR to hold them, a beauty EXR in a missing
/// folder or at a folder's path, and any two of the scene file, the log, its index and the
/// EXR being one file.
fn check_outputs(a: &RenderArgs) -> Result<(), Failure> {
    // Two paths are one file if they resolve to one (an output need not exist yet).
    let same_file = |x: &Path, y: &Path| match (super::file_identity(x), super::file_identity(y)) {
        (Some(i), Some(j)) => i == j,
        _ => x == y,
    };
    if !a.reference_lpe.is_empty() && a.beauty.is_none() {
        return Err(bad_input(
            "render: --reference-lpe accumulates layers of the beauty EXR: give --beauty FILE"
                .into(),
        ));
    }
    if let Some(b) = &a.beauty {
        if b.is_dir() {
            return Err(bad_input(format!(
                "render: --beauty {}: is a folder",
                b.display()
            )));
        }
        let dir = match b.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        if !dir.is_dir() {
            return Err(bad_input(format!(
                "render: --beauty {}: the folder {} does not exist",
                b.display(),
                dir.display()
            )));
        }
    }
    let mut outputs: Vec<(&str, PathBuf)> = Vec::new();
    if let Some(o) = &a.out {
        outputs.push(("the log (--out)", o.clone()));
        if !a.no_index {
            outputs.push(("the log's index", pathlog::log::index::sidecar_path(o)));
        }
    }
    if let Some(b) = &a.beauty {
        outputs.push(("the beauty EXR (--beauty)", b.clone()));
    }
    for (i, (what, path)) in outputs.iter().enumerate() {
        if same_file(path, &a.scene) {
            return Err(bad_input(format!(
                "render: {what} {} is the scene file",
                path.display()
            )));
        }
        for (other, q) in &outputs[..i] {
            if same_file(path, q) {
                return Err(bad_input(format!(
                    "render: {what} and {other} are one file, {}",
                    path.display()
                )));
            }
        }
    }
    Ok(())
}

/// The parts of a render the CLI and the demo share.
pub struct Rendered {
    pub out: RenderOutput,
    pub reference_names: Vec<String>,
    /// The settings rendered with (scene file overridden by the command line).
    pub spp: u32,
    pub sample_range: (u32, u32),
    pub max_depth: i32,
}

/// Loads, renders, and writes the beauty EXR; prints nothing but warnings and the bar.
pub fn render_scene(a: &RenderArgs) -> Result<Rendered, Failure> {
    if a.out.is_none() && !a.no_log {
        return Err(bad_input(
            "render: --out LOG is required (or --no-log to render without a log)".into(),
        ));
    }
    if a.out.is_some() && a.no_log {
        return Err(bad_input(
            "render: --out and --no-log contradict each other".into(),
        ));
    }
    check_outputs(a)?;
    let mut desc = load_scene(&a.scene, &a.define).map_err(|e| bad_input(e.to_string()))?;
    for w in &desc.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(d) = a.max_depth {
        if d < -1 {
            return Err(bad_input(format!(
                "render: --max-depth {d}: must be -1 or more"
            )));
        }
        desc.integrator.max_depth = d;
    }
    if let Some(s) = a.spp {
        desc.sensor.sample_count = s;
    }
    let spp = desc.sensor.sample_count;
    if spp == 0 {
        return Err(bad_input("render: 0 samples per pixel".into()));
    }
    let width = a.width.unwrap_or(desc.sensor.film.width);
    let height = a.height.unwrap_or(desc.sensor.film.height);
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > 1 << 30 {
        return Err(bad_input(format!("render: image size {width}x{height}")));
    }
    let range = a.samples.unwrap_or((0, spp));
    if range.1 > spp {
        return Err(bad_input(format!(
            "render: --samples {}..{} is beyond the {spp} samples per pixel",
            range.0, range.1
        )));
    }
    let world = World::build(&desc, width, height).map_err(|e| bad_input(e.to_string()))?;

    let mut list = ExprList::new();
    for r in &a.reference_lpe {
        add_reference(&mut list, r)?;
    }
    let specs = if list.items.is_empty() {
        Vec::new()
    } else {
        let (specs, warnings) = list.parse().map_err(|e| match &e {
            // Named by its text, not the layer name it was given (`lpe1`).
            SpecError::Parse { name, error } => {
                let text = list.items.iter().find(|x| &x.name == name);
                let text = text.map_or(name.as_str(), |x| x.text.as_str());
                bad_input(format!("--reference-lpe {text}: {error}"))
            }
            _ => bad_input(format!("--reference-lpe: {e}")),
        })?;
        for w in &warnings {
            eprintln!("warning: {w}");
        }
        specs
    };
    let set = match compile_reference(&world, &specs)
        .map_err(|e| bad_input(format!("--reference-lpe: {e}")))?
    {
        Some(c) => {
            for w in &c.warnings {
                eprintln!("warning: --reference-lpe: {w}");
            }
            Some(c.set)
        }
        None => None,
    };

    if let Some(l) = a.zstd {
        let r = zstd::compression_level_range();
        if !r.contains(&l) {
            return Err(bad_input(format!(
                "render: --zstd {l}: the level must be in {}..={}",
                r.start(),
                r.end()
            )));
        }
    }
    let writer_options = WriterOptions {
        mode: match a.log_mode {
            LogModeArg::Aggregated => LogMode::Aggregated,
            LogModeArg::Samples => LogMode::Samples,
        },
        colour: match a.codec {
            ColourArg::F32 => ColourCodec::F32,
            ColourArg::F16 => ColourCodec::F16,
        },
        codec: match a.zstd {
            Some(l) => BlockCodec::Zstd(l),
            None => BlockCodec::Raw,
        },
        policy: if a.drop_invalid {
            ValuePolicy::DropAndCount
        } else {
            ValuePolicy::Keep
        },
    };
    let mut extra = std::collections::BTreeMap::new();
    extra.insert("rr_depth".into(), desc.integrator.rr_depth.to_string());
    extra.insert(
        "hide_emitters".into(),
        desc.integrator.hide_emitters.to_string(),
    );
    for (n, v) in &a.define {
        extra.insert(format!("define.{n}"), v.clone());
    }
    let info = RenderInfo {
        width,
        height,
        spp,
        sample_range: range,
        scene_path: a.scene.display().to_string(),
        scene_hash: scene_hash(&desc),
        max_depth: desc.integrator.max_depth,
        seed: a.seed,
        filter: "box".into(),
        crop: None,
        extra,
        software: format!("pathlog {}", env!("CARGO_PKG_VERSION")),
    };
    let options = RenderOptions {
        spp,
        sample_range: range,
        seed: a.seed,
        threads: a.threads,
        log: a.out.clone().map(|p| (p, writer_options)),
        info,
    };
    install_ctrlc();
    let total = u64::from(width) * u64::from(height) * u64::from(range.1 - range.0);
    let bar = progress_bar(total, a.json);
    let out = render(
        &world,
        &options,
        set.as_ref(),
        &|n| bar.set_position(n),
        &INTERRUPTED,
    );
    bar.finish_and_clear();
    let out = match out {
        Ok(o) if INTERRUPTED.load(Ordering::SeqCst) => {
            // Stopped too late to stop the log (its rename had begun): it is complete, and
            // kept; the rest is not written.
            let kept = o
                .log
                .as_ref()
                .map(|l| {
                    format!(
                        ": the log {} was already complete and is kept",
                        l.path.display()
                    )
                })
                .unwrap_or_default();
            return Err(Failure {
                message: format!("interrupted{kept}; nothing else was written"),
                bad_input: false,
            });
        }
        Ok(o) => o,
        Err(RenderError::Cancelled) => {
            return Err(Failure {
                message: "interrupted: nothing was written".into(),
                bad_input: false,
            });
        }
        Err(e) => {
            return Err(Failure {
                message: format!("error: render {}: {e}", a.scene.display()),
                bad_input: false,
            });
        }
    };
    if let Some(path) = &a.beauty {
        let mut layers = vec![Layer {
            name: None,
            pixels: &out.beauty,
        }];
        for (s, img) in specs.iter().zip(&out.reference) {
            layers.push(Layer {
                name: Some(s.name.as_str()),
                pixels: img,
            });
        }
        let mut attrs = vec![
            ("pathlog.scene".to_string(), a.scene.display().to_string()),
            (
                "pathlog.software".to_string(),
                format!("pathlog {}", env!("CARGO_PKG_VERSION")),
            ),
        ];
        for x in &list.items {
            attrs.push((format!("pathlog.layer.{}.expr", x.name), x.text.clone()));
        }
        write_exr(
            path,
            width,
            height,
            &layers,
            &attrs,
            &ExrOptions {
                half: false,
                compression: Compression::Piz,
            },
        )
        .map_err(|e| Failure {
            message: format!("error: {e}"),
            bad_input: false,
        })?;
    }
    Ok(Rendered {
        out,
        reference_names: specs.into_iter().map(|s| s.name).collect(),
        spp,
        sample_range: range,
        max_depth: desc.integrator.max_depth,
    })
}

pub fn run_render(a: RenderArgs) -> Result<(), Failure> {
    let r = render_scene(&a)?;
    let o = &r.out;
    let index = match (&o.log, a.no_index) {
        (Some(l), false) => Some(build_log_index(&l.path)?),
        (Some(l), true) => {
            // An index left from an earlier log of this name describes another log.
            let old = pathlog::log::index::sidecar_path(&l.path);
            if old.is_file() && std::fs::remove_file(&old).is_ok() {
                eprintln!(
                    "note: removed {}, the index of the log this one replaced",
                    old.display()
                );
            }
            None
        }
        _ => None,
    };
    let m = mean(&o.beauty);
    let sps = o.samples as f64 / o.seconds.max(1e-9);
    if a.json {
        let j = RenderJson {
            scene: a.scene.clone(),
            width: o.width,
            height: o.height,
            spp: r.spp,
            sample_range: r.sample_range,
            max_depth: r.max_depth,
            seed: a.seed,
            threads: if a.threads == 0 {
                rayon::current_num_threads()
            } else {
                a.threads
            },
            samples: o.samples,
            render_seconds: o.seconds,
            log_finish_seconds: o.log_finish_seconds,
            samples_per_second: sps,
            rays: o.stats.rays,
            shadow_rays: o.stats.shadow_rays,
            contributions: o.stats.contributions,
            mean: m,
            log: o.log.as_ref().map(|l| LogJson {
                path: l.path.clone(),
                bytes: l.file_len,
                entries: l.header.counts.entries,
                contributions: l.header.counts.contributions,
                distinct_paths: l.header.counts.distinct_paths,
                trie_nodes: l.header.counts.trie_nodes,
                bytes_per_entry: l.file_len as f64 / l.header.counts.entries.max(1) as f64,
                finish_phases: l.times,
            }),
            beauty: a.beauty.clone(),
            reference_layers: r.reference_names.clone(),
            index,
        };
        println!("{}", serde_json::to_string(&j).expect("serialisable"));
        return Ok(());
    }
    println!(
        "rendered {}x{} at {} samples/pixel in {:.2} s: {:.0} samples/s, {} contributions",
        o.width,
        o.height,
        o.samples / u64::from(o.width * o.height),
        o.seconds,
        sps,
        o.stats.contributions
    );
    println!("mean colour: {:.6} {:.6} {:.6}", m[0], m[1], m[2]);
    if let Some(l) = &o.log {
        println!(
            "log: {} ({} bytes, {} entries, {} distinct paths, {:.2} bytes/entry; finished in {:.2} s)",
            l.path.display(),
            l.file_len,
            l.header.counts.entries,
            l.header.counts.distinct_paths,
            l.file_len as f64 / l.header.counts.entries.max(1) as f64,
            o.log_finish_seconds
        );
    }
    if let Some(ix) = &index {
        println!(
            "index: {} ({} bytes, depth {}, {} records) in {:.2} s",
            ix.path.display(),
            ix.bytes,
            ix.depth,
            ix.records,
            ix.seconds
        );
    }
    if let Some(b) = &a.beauty {
        let layers = if r.reference_names.is_empty() {
            String::new()
        } else {
            format!(" with layers {}", r.reference_names.join(", "))
        };
        println!("beauty: {}{layers}", b.display());
    }
    Ok(())
}

#[derive(Args)]
pub struct DemoArgs {
    /// Where to write the scene, log and images.
    #[arg(long, default_value = "pathlog-demo")]
    pub out_dir: PathBuf,
    /// Samples per pixel.
    #[arg(long, default_value_t = 32)]
    pub spp: u32,
    /// Image width and height.
    #[arg(long, default_value_t = 256)]
    pub size: u32,
    /// Worker threads (default: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// The bundled scene (fixtures/cbox.xml), so the demo runs from any directory.
const CBOX_XML: &str = include_str!("../../fixtures/cbox.xml");

/// The arguments of the parameterised presets in the demo: labels of the Cornell box.
fn demo_preset_spec(p: &presets::Preset) -> String {
    let objects = ["small-box", "large-box"];
    let materials = ["red", "green"];
    if p.params.is_empty() {
        return p.name.to_string();
    }
    let args: Vec<&str> = (0..p.params.len())
        .map(|i| {
            if p.template.contains("'m{") {
                materials[i % 2]
            } else {
                objects[i % 2]
            }
        })
        .collect();
    format!("{}:{}", p.name, args.join(","))
}

pub fn run_demo(a: DemoArgs) -> Result<(), Failure> {
    let fail = |m: String| Failure {
        message: format!("error: demo: {m}"),
        bad_input: false,
    };
    std::fs::create_dir_all(&a.out_dir)
        .map_err(|e| fail(format!("cannot create {}: {e}", a.out_dir.display())))?;
    let scene = a.out_dir.join("cbox.xml");
    std::fs::write(&scene, CBOX_XML)
        .map_err(|e| fail(format!("cannot write {}: {e}", scene.display())))?;
    let log = a.out_dir.join("cbox.plog");
    let beauty = a.out_dir.join("cbox.exr");
    let layers_path = a.out_dir.join("presets.exr");

    println!(
        "1/3  rendering {} at {}x{}, {} samples/pixel ...",
        scene.display(),
        a.size,
        a.size,
        a.spp
    );
    let args = RenderArgs {
        scene: scene.clone(),
        out: Some(log.clone()),
        beauty: Some(beauty.clone()),
        spp: Some(a.spp),
        samples: None,
        max_depth: None,
        seed: 0,
        threads: a.threads,
        log_mode: LogModeArg::Aggregated,
        codec: ColourArg::F32,
        zstd: None,
        drop_invalid: false,
        no_log: false,
        no_index: true,
        reference_lpe: Vec::new(),
        width: Some(a.size),
        height: Some(a.size),
        define: Vec::new(),
        json: false,
    };
    let r = render_scene(&args)?;
    let o = &r.out;
    let (log_bytes, entries, paths) = o.log.as_ref().map_or((0, 0, 0), |l| {
        (
            l.file_len,
            l.header.counts.entries,
            l.header.counts.distinct_paths,
        )
    });
    println!(
        "     {:.2} s ({:.0} samples/s): {} ({:.1} MB, {} entries, {} distinct paths), {}",
        o.seconds,
        o.samples as f64 / o.seconds.max(1e-9),
        log.display(),
        log_bytes as f64 / 1e6,
        entries,
        paths,
        beauty.display()
    );

    println!("2/3  building the log's path-space index ...");
    let ix = build_log_index(&log)?;
    println!(
        "     {:.2} s: {} ({:.1} MB, {:.1}% of the log)",
        ix.seconds,
        ix.path.display(),
        ix.bytes as f64 / 1e6,
        ix.bytes as f64 * 100.0 / log_bytes.max(1) as f64
    );

    let t = Instant::now();
    let mut list = ExprList::new();
    for p in presets::all() {
        list.add_preset(&demo_preset_spec(p), None, None)
            .map_err(|e| fail(e.to_string()))?;
    }
    let (specs, _) = list.parse().map_err(|e| fail(e.to_string()))?;
    let texts: Vec<(String, String)> = list
        .items
        .iter()
        .map(|x| {
            let spec = match &x.source {
                pathlog::eval::spec::ExprSource::Preset(p) => p.clone(),
                pathlog::eval::spec::ExprSource::Expr(e) => e.clone(),
            };
            (spec, x.text.clone())
        })
        .collect();
    println!(
        "3/3  evaluating all {} presets from the index and the log ...",
        specs.len()
    );
    let reader = pathlog::log::LogReader::open(&log).map_err(|e| fail(e.to_string()))?;
    let prepared =
        pathlog::eval::compile_for(&specs, reader.alphabet(), &log.display().to_string())
            .map_err(|e| fail(e.to_string()))?;
    let index = pathlog::log::index::IndexReader::open(&ix.path, &reader)
        .map_err(|e| fail(e.to_string()))?;
    let matches = pathlog::eval::NodeMatches::build(&prepared.set, reader.trie());
    let ev = pathlog::eval::evaluate_indexed(
        &reader,
        &index,
        &prepared.set,
        &matches,
        &pathlog::eval::EvalOptions::default(),
    )
    .map_err(|e| fail(e.to_string()))?;
    let eval_seconds = t.elapsed().as_secs_f64();
    let mut layers = Vec::new();
    let mut attrs = vec![("pathlog.log".to_string(), log.display().to_string())];
    for (l, (spec, expr)) in ev.layers.iter().zip(&texts) {
        layers.push(Layer {
            name: Some(l.name.as_str()),
            pixels: &l.pixels,
        });
        attrs.push((
            format!("pathlog.layer.{}.expr", l.name),
            format!("{spec} = {expr}"),
        ));
    }
    write_exr(
        &layers_path,
        ev.width,
        ev.height,
        &layers,
        &attrs,
        // The same default as `pathlog eval`'s.
        &ExrOptions::default(),
    )
    .map_err(|e| fail(e.to_string()))?;
    println!(
        "     {:.3} s to evaluate ({:.0}x faster than rendering): {} with {} layers",
        eval_seconds,
        o.seconds / eval_seconds.max(1e-9),
        layers_path.display(),
        layers.len()
    );
    let mut shares: Vec<(&str, f64)> = ev
        .layers
        .iter()
        .map(|l| (l.name.as_str(), l.stats.energy_share))
        .collect();
    shares.sort_by(|x, y| y.1.total_cmp(&x.1));
    println!("     largest layers by share of the beauty's energy:");
    for (n, s) in shares.iter().take(5) {
        println!("       {:>6.2}%  {n}", s * 100.0);
    }
    let (cx, cy) = (a.size / 2, a.size * 3 / 4);
    // The binary as it was invoked (`target/release/pathlog` under `cargo run`).
    let bin = std::env::args().next().unwrap_or_else(|| "pathlog".into());
    println!("\nnext, try:");
    println!(
        "  {bin} explain {} --lpe 'C<RD>L' --pixel {cx},{cy}",
        log.display()
    );
    println!(
        "  {bin} eval {} --lpe \"C<RD'floor'>.*L=floor_bounce\" --out floor.exr",
        log.display()
    );
    println!("  {bin} strings {} --top 10", log.display());
    Ok(())
}
