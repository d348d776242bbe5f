//! `pathlog index`: build the path-space index of logs.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use serde::Serialize;

use pathlog::log::LogReader;
use pathlog::log::index::{self, DEFAULT_DEPTH, MAX_DEPTH};

use crate::{Failure, bad_input};

#[derive(Args)]
#[command(
    long_about = "Build the path-space index of one or more logs: LOG.pidx next to each LOG. \
`pathlog eval` then uses it by itself (see its --index), with the same results, reading a \
few sums per pixel instead of every entry wherever the expressions are decided.\n\n\
The index sums each pixel's entries by key: a path of at most D+1 events (the camera's \
included) keeps its own key; a longer one shares a key with every path that has the same \
first D events and the same last event (its light, emissive object or background). An \
expression is decided on a key when it accepts all of the key's paths or none of them — \
most do after a few events: `C<RD>L` after two, `C<RD>.*L` after one plus the light. \
Pixels with a key where some expression is not decided are evaluated from the log's \
entries, so any expression stays exact; a larger --depth decides more expressions and \
makes a larger index.\n\n\
The index is tied to its log (its header, trie and every block checksum): a log that is \
re-rendered or rewritten makes it stale, and eval ignores it with a warning.",
    after_help = "Examples:\n  pathlog index frame.plog\n  pathlog index frames/*.plog --depth 4\n  \
pathlog index --json frame.plog | jq '.logs[0].ratio_to_log'\n\n\
Exit status: 0 success, 1 a log failed (the others are still indexed), 2 malformed command \
line, 130 interrupted (Ctrl-C, SIGTERM, SIGHUP: the index being written is removed, the file \
under its name untouched)."
)]
pub struct IndexArgs {
    /// The log files.
    #[arg(value_name = "LOG", required = true)]
    logs: Vec<PathBuf>,
    /// Prefix depth D, in events from the camera (1..=64).
    #[arg(long, default_value_t = DEFAULT_DEPTH, value_name = "D")]
    depth: u32,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct IndexJson {
    log: String,
    ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    index: Option<String>,
    depth: u32,
    keys: u32,
    pixels: u64,
    /// Log entries, index records.
    entries: u64,
    records: u64,
    records_per_pixel: f64,
    log_bytes: u64,
    index_bytes: u64,
    ratio_to_log: f64,
    seconds: f64,
    /// [`pathlog::log::index::IndexHeader::is_useful`] (the text report warns when not).
    #[serde(skip)]
    useful: bool,
}

pub fn run_index(a: IndexArgs) -> Result<(), Failure> {
    if a.depth == 0 || a.depth > MAX_DEPTH {
        return Err(bad_input(format!(
            "--depth {} is outside 1..={MAX_DEPTH}",
            a.depth
        )));
    }
    let mut rows = Vec::with_capacity(a.logs.len());
    for log in &a.logs {
        let t0 = Instant::now();
        let fail = |e: String| IndexJson {
            log: log.display().to_string(),
            ok: false,
            error: Some(e),
            index: None,
            depth: a.depth,
            keys: 0,
            pixels: 0,
            entries: 0,
            records: 0,
            records_per_pixel: 0.0,
            log_bytes: 0,
            index_bytes: 0,
            ratio_to_log: 0.0,
            seconds: 0.0,
            useful: false,
        };
        let reader = match LogReader::open(log) {
            Ok(r) => r,
            Err(e) => {
                let row = fail(if e.kind.is_wrong_file() {
                    e.to_string()
                } else {
                    format!("{e}\n(run `pathlog verify` on it for a full report)")
                });
                if !a.json {
                    eprintln!("error: {}", row.error.as_deref().unwrap_or(""));
                }
                rows.push(row);
                continue;
            }
        };
        let n_blocks = reader.blocks().len() as u64;
        let bar = if !a.json && std::io::stderr().is_terminal() {
            let b = indicatif::ProgressBar::new(n_blocks);
            if let Ok(style) = indicatif::ProgressStyle::default_bar()
                .template("{bar:40} {pos}/{len} blocks, {elapsed} elapsed, eta {eta} {msg}")
            {
                b.set_style(style);
            }
            b.set_message(log.display().to_string());
            b
        } else {
            indicatif::ProgressBar::hidden()
        };
        let path = index::sidecar_path(log);
        let r = index::build_index(&reader, a.depth, &path, &|d| bar.set_position(d));
        bar.finish_and_clear();
        let row = match r {
            Err(e) => fail(e.to_string()),
            Ok(s) => {
                let h = &s.header;
                IndexJson {
                    log: log.display().to_string(),
                    ok: true,
                    error: None,
                    index: Some(s.path.display().to_string()),
                    depth: h.depth,
                    keys: h.keys,
                    pixels: h.pixels,
                    entries: reader.header().counts.entries,
                    records: h.records,
                    records_per_pixel: h.records as f64 / (h.pixels.max(1)) as f64,
                    log_bytes: reader.file_len(),
                    index_bytes: s.file_len,
                    ratio_to_log: s.file_len as f64 / reader.file_len().max(1) as f64,
                    seconds: t0.elapsed().as_secs_f64(),
                    useful: h.is_useful(),
                }
            }
        };
        if !a.json {
            match &row.error {
                Some(e) => eprintln!("error: {e}"),
                None => {
                    let mut out = std::io::stdout().lock();
                    let _ = writeln!(
                        out,
                        "wrote {} (depth {}, {} keys): {} records for {} entries \
                         ({:.1} per pixel), {:.1} MB = {:.1}% of the log, in {:.2} s",
                        row.index.as_deref().unwrap_or(""),
                        row.depth,
                        row.keys,
                        row.records,
                        row.entries,
                        row.records_per_pixel,
                        row.index_bytes as f64 / 1e6,
                        row.ratio_to_log * 100.0,
                        row.seconds
                    );
                    if !row.useful {
                        eprintln!(
                            "warning: {}: the index holds more than a quarter as many records \
                             as the log has entries, so it will not make eval faster (eval \
                             ignores it unless --index require); a smaller --depth merges more",
                            row.index.as_deref().unwrap_or("")
                        );
                    }
                }
            }
        }
        rows.push(row);
    }
    let failed = rows.iter().filter(|r| !r.ok).count();
    if a.json {
        #[derive(Serialize)]
        struct Report {
            logs: Vec<IndexJson>,
            ok: usize,
            failed: usize,
        }
        let report = Report {
            ok: rows.len() - failed,
            failed,
            logs: rows,
        };
        println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("serialisable")
        );
    }
    if failed > 0 {
        return Err(Failure {
            message: format!(
                "error: {failed} of {} logs could not be indexed",
                a.logs.len()
            ),
            bad_input: false,
        });
    }
    Ok(())
}
