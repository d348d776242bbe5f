//! The data-driven LPE suite: every case in `tests/data/lpe/*.toml` through every matcher.
//!
//! Each file holds `[[case]]` (an expression or preset, paths that must and must not
//! match), `[[error]]` (malformed input: the column and part of the message) and
//! `[[warning]]` (well-formed but misreadable input: part of a warning). The format is
//! documented at the top of each file.
//!
//! For each file one [`Alphabet`] is built from every path of every case (as a log's label
//! tables would be), and every expected result is checked by five matchers:
//! 1. `reference`: the backtracking matcher on the AST ([`reference::matches_with_lights`]);
//! 2. `single`: an [`LpeSet`] compiled from that case alone;
//! 3. `multi`: one [`LpeSet`] compiled from all cases of the file at once, in order;
//! 4. `stepper`: the single set stepped one event at a time (`start`, `step`,
//!    `accepted_into`);
//! 5. `trie`: the multi set walked over a prefix trie of all the file's paths, parent before
//!    child, each node's cursor cloned from its parent's and stepped one event.
//!
//! A case marked `known_bug = "reason"` is expected to fail (it pins a pathlog bug); it is
//! reported separately, and fails the suite once it passes, so the fix is noticed.
//! All failures of a file are collected and reported together.

use std::collections::{BTreeSet, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use pathlog::diag::Warning;
use pathlog::event::{Alphabet, Event, EventString};
use pathlog::lpe::ast::{Dialect, PathExpr};
use pathlog::lpe::set::{CompileOptions, Cursor, LpeSet, LpeSpec};
use pathlog::lpe::{parse, presets, reference};
use serde::Deserialize;

// ---------------------------------------------------------------------------------------
// The data format.

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DataFile {
    #[serde(default)]
    case: Vec<Case>,
    #[serde(default)]
    error: Vec<ErrorCase>,
    #[serde(default)]
    warning: Vec<WarningCase>,
}

#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
enum DialectName {
    #[default]
    Vray,
    Osl,
}

impl From<DialectName> for Dialect {
    fn from(d: DialectName) -> Dialect {
        match d {
            DialectName::Vray => Dialect::VRay,
            DialectName::Osl => Dialect::Osl,
        }
    }
}

/// An expression given as text (`expr`, `dialect`) or as a preset spec (`preset`).
#[derive(Debug)]
struct Source<'a> {
    expr: Option<&'a str>,
    preset: Option<&'a str>,
    dialect: DialectName,
}

macro_rules! source_of {
    ($($t:ty),*) => {$(
        impl $t {
            fn source(&self) -> Source<'_> {
                Source {
                    expr: self.expr.as_deref(),
                    preset: self.preset.as_deref(),
                    dialect: self.dialect,
                }
            }
        }
    )*};
}

source_of!(Case, ErrorCase, WarningCase);

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    rule: String,
    expr: Option<String>,
    preset: Option<String>,
    #[serde(default)]
    dialect: DialectName,
    lights: Option<Vec<String>>,
    #[serde(default)]
    matches: Vec<String>,
    #[serde(default)]
    no_match: Vec<String>,
    /// A substring some parse or compile warning must contain (`""`: any warning); without
    /// it the case must raise no warning at all (so a mistyped label cannot make `no_match`
    /// pass vacuously).
    warning: Option<String>,
    known_bug: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ErrorCase {
    name: String,
    rule: String,
    expr: Option<String>,
    preset: Option<String>,
    #[serde(default)]
    dialect: DialectName,
    /// 1-based column of the caret; required for parse errors.
    column: Option<usize>,
    message_contains: String,
    known_bug: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WarningCase {
    name: String,
    rule: String,
    expr: Option<String>,
    preset: Option<String>,
    #[serde(default)]
    dialect: DialectName,
    lights: Option<Vec<String>>,
    message_contains: String,
    /// 1-based column the warning containing `message_contains` points at, if checked.
    column: Option<usize>,
    /// Paths whose labels make the alphabet; without it, the file's alphabet.
    #[serde(default)]
    labels_from: Vec<String>,
    known_bug: Option<String>,
}

// ---------------------------------------------------------------------------------------
// Helpers.

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/lpe")
}

/// The expression text of a source, resolving presets.
fn source_text(src: &Source) -> Result<(String, Dialect), String> {
    match (&src.expr, &src.preset) {
        (Some(e), None) => Ok((e.to_string(), src.dialect.into())),
        (None, Some(p)) => {
            if src.dialect != DialectName::Vray {
                return Err("data error: presets are V-Ray dialect expressions".into());
            }
            presets::resolve(p)
                .map(|r| (r.expr, Dialect::VRay))
                .map_err(|e| format!("preset `{p}` does not resolve: {e}"))
        }
        _ => Err("data error: give exactly one of `expr` and `preset`".into()),
    }
}

fn show_source(src: &Source) -> String {
    match (&src.expr, &src.preset) {
        (Some(e), _) => format!("expr `{e}` ({:?})", src.dialect),
        (None, Some(p)) => match presets::resolve(p) {
            Ok(r) => format!("preset `{p}` = `{}`", r.expr),
            Err(_) => format!("preset `{p}`"),
        },
        (None, None) => "(no expression)".into(),
    }
}

fn compile(specs: &[LpeSpec], alphabet: &Alphabet) -> Result<(LpeSet, Vec<Warning>), String> {
    LpeSet::compile(specs, alphabet, &CompileOptions::default())
        .map(|c| (c.set, c.warnings))
        .map_err(|e| e.to_string())
}

fn accepted(set: &LpeSet, cursor: &Cursor, last: Option<&Event>, index: usize) -> bool {
    let mut out = Vec::new();
    set.accepted_into(cursor, last, &mut out);
    out[index]
}

/// A prefix trie of paths: node 0 is the empty prefix; a child's id is above its parent's.
#[derive(Default)]
struct PathTrie {
    /// (parent, event) per node; node 0's entry is unused.
    nodes: Vec<(usize, Option<Event>)>,
    children: HashMap<(usize, Event), usize>,
}

impl PathTrie {
    fn new() -> PathTrie {
        PathTrie {
            nodes: vec![(0, None)],
            children: HashMap::new(),
        }
    }

    /// Inserts a path and returns the node of its last event.
    fn insert(&mut self, path: &[Event]) -> usize {
        let mut at = 0;
        for e in path {
            at = match self.children.get(&(at, *e)) {
                Some(&c) => c,
                None => {
                    self.nodes.push((at, Some(*e)));
                    let id = self.nodes.len() - 1;
                    self.children.insert((at, *e), id);
                    id
                }
            };
        }
        at
    }

    /// Every node's cursor, each cloned from its parent's and stepped over one event.
    fn walk(&self, set: &LpeSet) -> Vec<Cursor> {
        let mut cursors = Vec::with_capacity(self.nodes.len());
        cursors.push(set.start());
        for &(parent, event) in &self.nodes[1..] {
            let mut c = cursors[parent].clone();
            set.step(&mut c, &event.expect("non-root nodes have an event"));
            cursors.push(c);
        }
        cursors
    }
}

// ---------------------------------------------------------------------------------------
// Running one file.

#[derive(Default)]
struct Outcome {
    failures: Vec<String>,
    expected_failures: Vec<String>,
    cases: usize,
    checks: usize,
}

/// One case, parsed and resolved.
struct Prepared {
    expr: PathExpr,
    parse_warnings: Vec<Warning>,
}

fn run_file(file_name: &str) -> Outcome {
    let path = data_dir().join(file_name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let data: DataFile =
        toml::from_str(&text).unwrap_or_else(|e| panic!("{file_name} is not valid data: {e}"));
    let mut out = Outcome::default();

    // Names are unique within a file; rules are stated.
    let mut names = BTreeSet::new();
    let all_names = data
        .case
        .iter()
        .map(|c| (&c.name, &c.rule))
        .chain(data.error.iter().map(|c| (&c.name, &c.rule)))
        .chain(data.warning.iter().map(|c| (&c.name, &c.rule)));
    for (name, rule) in all_names {
        if !names.insert(name.clone()) {
            out.failures
                .push(format!("{file_name}: case name `{name}` is used twice"));
        }
        if rule.trim().is_empty() {
            out.failures.push(format!(
                "{file_name}: case `{name}` does not say which rule it pins"
            ));
        }
    }

    // One alphabet from every path of every case, as a log's label tables.
    let mut alphabet = Alphabet::new();
    let mut parsed_paths: HashMap<String, EventString> = HashMap::new();
    for case in &data.case {
        if case.matches.is_empty() && case.no_match.is_empty() {
            out.failures
                .push(format!("{file_name}: case `{}` has no paths", case.name));
        }
        for p in case.matches.iter().chain(&case.no_match) {
            if parsed_paths.contains_key(p) {
                continue;
            }
            match EventString::parse(p, &mut alphabet) {
                Ok(ev) => {
                    parsed_paths.insert(p.clone(), ev);
                }
                Err(e) => out.failures.push(format!(
                    "{file_name}: case `{}`: path `{p}` is not a valid event string:\n{e}",
                    case.name
                )),
            }
        }
    }

    run_cases(file_name, &data.case, &alphabet, &parsed_paths, &mut out);
    for e in &data.error {
        run_error(file_name, e, &alphabet, &mut out);
    }
    for w in &data.warning {
        run_warning(file_name, w, &alphabet, &mut out);
    }
    out
}

fn run_cases(
    file_name: &str,
    cases: &[Case],
    alphabet: &Alphabet,
    paths: &HashMap<String, EventString>,
    out: &mut Outcome,
) {
    // Parse every case.
    let mut prepared: Vec<Option<Prepared>> = Vec::new();
    // Per case: the problems found (a case with any problem fails).
    let mut problems: Vec<Vec<String>> = vec![Vec::new(); cases.len()];
    for (k, case) in cases.iter().enumerate() {
        let p = source_text(&case.source()).and_then(|(text, dialect)| {
            parse::parse(&text, dialect)
                .map(|p| Prepared {
                    expr: p.expr,
                    parse_warnings: p.warnings,
                })
                .map_err(|e| format!("does not parse:\n{e}"))
        });
        match p {
            Ok(p) => prepared.push(Some(p)),
            Err(e) => {
                problems[k].push(e);
                prepared.push(None);
            }
        }
    }

    let spec_of = |k: usize, p: &Prepared| LpeSpec {
        name: format!("{file_name}:{}", cases[k].name),
        expr: p.expr.clone(),
        lights: cases[k].lights.clone(),
    };

    // The multi-pattern set over every case that parsed, in order.
    let ok: Vec<usize> = (0..cases.len())
        .filter(|&k| prepared[k].is_some())
        .collect();
    let multi_specs: Vec<LpeSpec> = ok
        .iter()
        .map(|&k| spec_of(k, prepared[k].as_ref().expect("filtered")))
        .collect();
    let multi_index: HashMap<usize, usize> = ok.iter().enumerate().map(|(i, &k)| (k, i)).collect();
    let multi = match compile(&multi_specs, alphabet) {
        Ok((set, _)) => Some(set),
        Err(e) => {
            out.failures.push(format!(
                "{file_name}: the multi-pattern set of all {} cases does not compile: {e}",
                multi_specs.len()
            ));
            None
        }
    };

    // The trie of every path of the file, walked once with the multi set.
    let mut trie = PathTrie::new();
    let mut node_of: HashMap<&str, usize> = HashMap::new();
    let mut keys: Vec<&String> = paths.keys().collect();
    keys.sort();
    for p in keys {
        node_of.insert(p.as_str(), trie.insert(paths[p].events()));
    }
    let trie_cursors = multi.as_ref().map(|m| trie.walk(m));

    for (k, case) in cases.iter().enumerate() {
        out.cases += 1;
        let Some(prep) = &prepared[k] else {
            finish_case(file_name, case, &problems[k], out);
            continue;
        };
        let spec = spec_of(k, prep);
        let single = match compile(std::slice::from_ref(&spec), alphabet) {
            Ok((set, warnings)) => {
                let mut all = prep.parse_warnings.clone();
                all.extend(warnings);
                check_case_warnings(case, &all, &mut problems[k]);
                Some(set)
            }
            Err(e) => {
                problems[k].push(format!("does not compile alone: {e}"));
                None
            }
        };
        let expected = case
            .matches
            .iter()
            .map(|p| (p, true))
            .chain(case.no_match.iter().map(|p| (p, false)));
        for (text, want) in expected {
            let Some(path) = paths.get(text) else {
                continue; // reported when the alphabet was built
            };
            let ev = path.events();
            let mut verdicts: Vec<(&str, bool)> = Vec::new();
            verdicts.push((
                "reference",
                reference::matches_with_lights(&spec.expr, case.lights.as_deref(), ev, alphabet),
            ));
            if let Some(s) = &single {
                verdicts.push(("single", s.matches(ev)[0]));
                let mut c = s.start();
                for e in ev {
                    s.step(&mut c, e);
                }
                verdicts.push(("stepper", accepted(s, &c, ev.last(), 0)));
            }
            if let (Some(m), Some(cursors)) = (&multi, &trie_cursors) {
                let i = multi_index[&k];
                verdicts.push(("multi", m.matches(ev)[i]));
                let node = node_of[text.as_str()];
                verdicts.push(("trie", accepted(m, &cursors[node], ev.last(), i)));
            }
            out.checks += 1;
            let wrong: Vec<&str> = verdicts
                .iter()
                .filter(|(_, got)| *got != want)
                .map(|(m, _)| *m)
                .collect();
            if !wrong.is_empty() {
                let right: Vec<&str> = verdicts
                    .iter()
                    .filter(|(_, got)| *got == want)
                    .map(|(m, _)| *m)
                    .collect();
                problems[k].push(format!(
                    "path `{text}`: expected {}, but {} disagree{} (agreeing: {})",
                    if want { "a match" } else { "no match" },
                    wrong.join(", "),
                    if wrong.len() == 1 { "s" } else { "" },
                    if right.is_empty() {
                        "none".to_string()
                    } else {
                        right.join(", ")
                    }
                ));
            }
        }
        finish_case(file_name, case, &problems[k], out);
    }
}

fn check_case_warnings(case: &Case, warnings: &[Warning], problems: &mut Vec<String>) {
    match &case.warning {
        Some(want) => {
            if !warnings.iter().any(|w| w.message.contains(want.as_str())) {
                let what = if want.is_empty() {
                    "a warning".to_string()
                } else {
                    format!("a warning containing `{want}`")
                };
                problems.push(format!("expected {what}, got: {}", show_warnings(warnings)));
            }
        }
        None => {
            if !warnings.is_empty() {
                problems.push(format!(
                    "unexpected warnings (add `warning = \"…\"` if they are right): {}",
                    show_warnings(warnings)
                ));
            }
        }
    }
}

fn show_warnings(ws: &[Warning]) -> String {
    if ws.is_empty() {
        return "none".into();
    }
    let mut s = String::new();
    for w in ws {
        let _ = write!(s, "\n      - {w}");
    }
    s
}

/// Files the problems of a case under failures, or under expected failures when the case
/// pins a known bug (and flags a known bug that no longer shows).
fn finish_case(file_name: &str, case: &Case, problems: &[String], out: &mut Outcome) {
    let head = || {
        let mut s = format!(
            "{file_name}: case `{}` — rule: {}\n    {}",
            case.name,
            case.rule,
            show_source(&case.source())
        );
        if let Some(l) = &case.lights {
            let _ = write!(s, ", lights {l:?}");
        }
        s
    };
    match (&case.known_bug, problems.is_empty()) {
        (None, true) => {}
        (None, false) => out
            .failures
            .push(format!("{}\n    {}", head(), problems.join("\n    "))),
        (Some(bug), false) => out.expected_failures.push(format!(
            "{}\n    known bug: {bug}\n    {}",
            head(),
            problems.join("\n    ")
        )),
        (Some(bug), true) => out.failures.push(format!(
            "{}\n    marked known_bug ({bug}) but every matcher now agrees with the data: \
             remove `known_bug`",
            head()
        )),
    }
}

/// Files a problem of an error or warning case, honouring `known_bug`.
fn finish_other(
    out: &mut Outcome,
    head: String,
    known_bug: &Option<String>,
    problem: Option<String>,
) {
    match (known_bug, problem) {
        (None, None) => {}
        (None, Some(p)) => out.failures.push(format!("{head}\n    {p}")),
        (Some(bug), Some(p)) => out
            .expected_failures
            .push(format!("{head}\n    known bug: {bug}\n    {p}")),
        (Some(bug), None) => out.failures.push(format!(
            "{head}\n    marked known_bug ({bug}) but now behaves as the data says: remove \
             `known_bug`"
        )),
    }
}

fn run_error(file_name: &str, case: &ErrorCase, alphabet: &Alphabet, out: &mut Outcome) {
    out.cases += 1;
    out.checks += 1;
    let head = format!(
        "{file_name}: error `{}` — rule: {}\n    {}",
        case.name,
        case.rule,
        show_source(&case.source())
    );
    let problem = error_problem(case, alphabet);
    finish_other(out, head, &case.known_bug, problem);
}

fn error_problem(case: &ErrorCase, alphabet: &Alphabet) -> Option<String> {
    let want = case.message_contains.as_str();
    let src = case.source();
    // A preset that does not resolve is the error itself.
    let (text, dialect) = match (&src.expr, &src.preset) {
        (Some(e), None) => (e.to_string(), Dialect::from(src.dialect)),
        (None, Some(p)) => match presets::resolve(p) {
            Ok(r) => (r.expr, Dialect::VRay),
            Err(e) => {
                let msg = e.to_string();
                if case.column.is_some() {
                    return Some(format!("preset error `{msg}` has no column to check"));
                }
                return (!msg.contains(want))
                    .then(|| format!("preset error `{msg}` does not contain `{want}`"));
            }
        },
        _ => return Some("data error: give exactly one of `expr` and `preset`".into()),
    };
    match parse::parse(&text, dialect) {
        Err(e) => {
            let shown = e.to_string();
            let mut ps = Vec::new();
            match case.column {
                Some(c) if c != e.column() => {
                    ps.push(format!("caret at column {}, expected {c}", e.column()))
                }
                Some(_) => {}
                None => ps.push(format!(
                    "parse errors must pin a column (this one is at {})",
                    e.column()
                )),
            }
            if !e.message.contains(want) {
                ps.push(format!("message does not contain `{want}`"));
            }
            if !shown.contains('^') {
                ps.push("the printed error has no caret".into());
            }
            (!ps.is_empty()).then(|| format!("{}; the error was:\n{shown}", ps.join("; ")))
        }
        Ok(parsed) => {
            let spec = LpeSpec {
                name: case.name.clone(),
                expr: parsed.expr,
                lights: None,
            };
            match compile(&[spec], alphabet) {
                Err(msg) => {
                    if case.column.is_some() {
                        Some(format!(
                            "parses, but fails to compile (no column to check): {msg}"
                        ))
                    } else {
                        (!msg.contains(want))
                            .then(|| format!("compile error `{msg}` does not contain `{want}`"))
                    }
                }
                Ok((_, warnings)) => {
                    let mut all = parsed.warnings;
                    all.extend(warnings);
                    Some(format!(
                        "expected an error, but it parses and compiles (warnings: {})",
                        show_warnings(&all)
                    ))
                }
            }
        }
    }
}

fn run_warning(file_name: &str, case: &WarningCase, file_alphabet: &Alphabet, out: &mut Outcome) {
    out.cases += 1;
    out.checks += 1;
    let head = format!(
        "{file_name}: warning `{}` — rule: {}\n    {}",
        case.name,
        case.rule,
        show_source(&case.source())
    );
    let problem = warning_problem(case, file_alphabet);
    finish_other(out, head, &case.known_bug, problem);
}

fn warning_problem(case: &WarningCase, file_alphabet: &Alphabet) -> Option<String> {
    let alphabet = if case.labels_from.is_empty() {
        file_alphabet.clone()
    } else {
        let mut a = Alphabet::new();
        for p in &case.labels_from {
            if let Err(e) = EventString::parse(p, &mut a) {
                return Some(format!("labels_from path `{p}` is not valid:\n{e}"));
            }
        }
        a
    };
    let (text, dialect) = match source_text(&case.source()) {
        Ok(t) => t,
        Err(e) => return Some(e),
    };
    let parsed = match parse::parse(&text, dialect) {
        Ok(p) => p,
        Err(e) => return Some(format!("expected a warning, but it does not parse:\n{e}")),
    };
    let spec = LpeSpec {
        name: case.name.clone(),
        expr: parsed.expr,
        lights: case.lights.clone(),
    };
    let mut warnings = parsed.warnings;
    match compile(&[spec], &alphabet) {
        Ok((_, w)) => warnings.extend(w),
        Err(e) => return Some(format!("expected a warning, but it does not compile: {e}")),
    }
    let want = case.message_contains.as_str();
    let hits: Vec<&Warning> = warnings
        .iter()
        .filter(|w| w.message.contains(want))
        .collect();
    if hits.is_empty() {
        return Some(format!(
            "no warning contains `{want}`; warnings: {}",
            show_warnings(&warnings)
        ));
    }
    if let Some(col) = case.column {
        let cols: Vec<Option<usize>> = hits.iter().map(|w| w.span.map(|(s, _)| s + 1)).collect();
        if !cols.contains(&Some(col)) {
            return Some(format!(
                "the warning containing `{want}` points at {cols:?}, expected column {col}"
            ));
        }
    }
    None
}

// ---------------------------------------------------------------------------------------
// One test per file.

fn check_file(file_name: &str) {
    let o = run_file(file_name);
    if !o.expected_failures.is_empty() {
        eprintln!(
            "{file_name}: {} expected failure(s) (known bugs):\n\n{}\n",
            o.expected_failures.len(),
            o.expected_failures.join("\n\n")
        );
    }
    eprintln!(
        "{file_name}: {} cases, {} checks, {} failures, {} known bugs",
        o.cases,
        o.checks,
        o.failures.len(),
        o.expected_failures.len()
    );
    if !o.failures.is_empty() {
        panic!(
            "{file_name}: {} failure(s):\n\n{}\n",
            o.failures.len(),
            o.failures.join("\n\n")
        );
    }
}

const FILES: &[&str] = &[
    "presets.toml",
    "labels.toml",
    "syntax.toml",
    "boolean.toml",
    "osl.toml",
    "errors.toml",
];

#[test]
fn presets() {
    check_file("presets.toml");
}

#[test]
fn labels() {
    check_file("labels.toml");
}

#[test]
fn syntax() {
    check_file("syntax.toml");
}

#[test]
fn boolean() {
    check_file("boolean.toml");
}

#[test]
fn osl() {
    check_file("osl.toml");
}

#[test]
fn errors() {
    check_file("errors.toml");
}

/// A data file without a test above would be silently skipped.
#[test]
fn every_data_file_is_run() {
    let mut on_disk: Vec<String> = std::fs::read_dir(data_dir())
        .expect("tests/data/lpe exists")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    on_disk.sort();
    let mut listed: Vec<String> = FILES.iter().map(|s| s.to_string()).collect();
    listed.sort();
    assert_eq!(
        on_disk, listed,
        "add a #[test] and a FILES entry for each data file"
    );
}

/// Every preset has golden cases in presets.toml.
#[test]
fn every_preset_has_golden_cases() {
    let text = std::fs::read_to_string(data_dir().join("presets.toml")).expect("presets.toml");
    let data: DataFile = toml::from_str(&text).expect("valid data");
    let covered: BTreeSet<String> = data
        .case
        .iter()
        .filter_map(|c| c.preset.as_deref())
        .map(|p| p.split(':').next().unwrap_or(p).trim().to_string())
        .collect();
    let missing: Vec<&str> = presets::all()
        .iter()
        .map(|p| p.name)
        .filter(|n| !covered.contains(*n))
        .collect();
    assert!(
        missing.is_empty(),
        "presets without golden cases: {missing:?}"
    );
}
