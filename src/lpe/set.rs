//! Many expressions compiled at once: multi-pattern dense DFAs over one log's alphabet.
//!
//! Each expression's boolean tree has plain path regexes at its leaves. The leaves of all
//! expressions are deduplicated and compiled together into as few dense DFAs as the size
//! limits allow (`MatchKind::All`, anchored at the start, `$` at the end of each pattern),
//! so one walk over an event string yields every leaf that matches; the boolean operations
//! then combine leaf bits exactly. Each leaf is compiled alone first (one over the larger
//! single-expression limit is an error naming its expression); groups are then planned on
//! the product of their leaves' DFAs and determinised once (see `build_planned_groups`).
//!
//! Light select is applied last: a path ending in `L` counts only if its light is in the
//! expression's light set; paths ending in `O` or `B` are never filtered.
//!
//! Worst cases: patterns like `C.*'i'.*L` for many different labels `i` determinise to
//! exponentially many states when combined; they fall back to one DFA each.

use std::collections::HashMap;
use std::fmt::Write as _;

use regex_automata::dfa::{Automaton, StartKind, dense};
use regex_automata::nfa::thompson;
use regex_automata::util::primitives::StateID;
use regex_automata::util::start;
use regex_automata::{Anchored, MatchKind};
use regex_syntax::hir::Hir;

use crate::diag::Warning;
use crate::event::{Alphabet, Event, EventType, LabelKind, Scatter, is_valid_kind, write_label};
use crate::lpe::ast::{
    EventPat, EventTerm, LabelClause, LabelNs, LabelRef, LabelSpelling, PathExpr, Regex,
    ScatterSet, Span, TypeSet,
};
use crate::lpe::compile::{
    Encoding, LowerError, Lowerer, MAX_EVENT_BYTES, nearest_labels, universe_regex,
};

/// One expression to compile.
#[derive(Debug, Clone)]
pub struct LpeSpec {
    /// The layer name (used in errors and outputs).
    pub name: String,
    pub expr: PathExpr,
    /// Light select: `None` or an empty list means every light.
    pub lights: Option<Vec<String>>,
}

/// Size limits for compilation.
#[derive(Debug, Clone)]
pub struct CompileOptions {
    /// Limit for a DFA holding several expressions' patterns; over it the group is split.
    /// Default: 8 MiB.
    pub group_size_limit: usize,
    /// Limit for a DFA holding one pattern; over it compilation fails. Default: 64 MiB
    /// (about a million states over 17 byte classes; reaching it takes ~2 s, 256 MiB took
    /// ~8 s to refuse `C.*<RD'floor'>.{20}L`).
    pub single_size_limit: usize,
    /// Limit on the Thompson NFA built from one group (huge repetitions). Default: 64 MiB.
    pub nfa_size_limit: usize,
    /// Limit on the estimated work of determinising one group ([`determinize_work`]):
    /// nested counted repetitions of optional items (`C((.?){64}){64}L`) make a small NFA
    /// whose DFA states each hold thousands of NFA states; over the limit a group is split
    /// and a single expression fails at once instead of after minutes. Default: 2²².
    pub determinize_work_limit: u64,
    /// Warn about expressions (and top-level alternatives) that can match no complete path
    /// over the alphabet, e.g. `C<RD>` (no terminator). Costs one small DFA per expression.
    /// Default: true.
    pub lint: bool,
}

impl Default for CompileOptions {
    fn default() -> Self {
        CompileOptions {
            group_size_limit: 8 << 20,
            single_size_limit: 64 << 20,
            nfa_size_limit: 64 << 20,
            determinize_work_limit: 1 << 22,
            lint: true,
        }
    }
}

/// Why a set of expressions could not be compiled.
#[derive(Debug, Clone, thiserror::Error)]
pub enum CompileError {
    #[error(
        "expression `{name}` is too large to compile: {detail}; reduce repetition counts \
         or the number of distinct labels it names after `.*`"
    )]
    TooLarge { name: String, detail: String },
    #[error(
        "expression `{name}`: the label constraints on one event expand to more than 4096 \
         alternatives; split the expression"
    )]
    TooComplex { name: String },
    #[error("expression `{name}` could not be compiled: {detail}")]
    Build { name: String, detail: String },
}

/// A compiled set and the warnings compilation raised (unknown labels, ambiguous `m`
/// prefixes, unknown light names).
#[derive(Debug)]
pub struct Compiled {
    pub set: LpeSet,
    pub warnings: Vec<Warning>,
}

/// A boolean combination of leaf patterns.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Tree {
    Leaf(usize),
    Or(Vec<Tree>),
    And(Vec<Tree>),
    Not(Box<Tree>),
}

impl Tree {
    fn eval(&self, leaf: &dyn Fn(usize) -> bool) -> bool {
        match self {
            Tree::Leaf(i) => leaf(*i),
            Tree::Or(xs) => xs.iter().any(|x| x.eval(leaf)),
            Tree::And(xs) => xs.iter().all(|x| x.eval(leaf)),
            Tree::Not(x) => !x.eval(leaf),
        }
    }

    fn leaves(&self, out: &mut Vec<usize>) {
        match self {
            Tree::Leaf(i) => {
                if !out.contains(i) {
                    out.push(*i)
                }
            }
            Tree::Or(xs) | Tree::And(xs) => xs.iter().for_each(|x| x.leaves(out)),
            Tree::Not(x) => x.leaves(out),
        }
    }

    fn remap(&self, f: &dyn Fn(usize) -> usize) -> Tree {
        match self {
            Tree::Leaf(i) => Tree::Leaf(f(*i)),
            Tree::Or(xs) => Tree::Or(xs.iter().map(|x| x.remap(f)).collect()),
            Tree::And(xs) => Tree::And(xs.iter().map(|x| x.remap(f)).collect()),
            Tree::Not(x) => Tree::Not(Box::new(x.remap(f))),
        }
    }
}

#[derive(Debug)]
struct Group {
    dfa: dense::DFA<Vec<u32>>,
    start: StateID,
    /// Local pattern index → leaf id.
    leaves: Vec<usize>,
}

#[derive(Debug)]
struct ExprInfo {
    name: String,
    tree: Tree,
    /// Indexed by light id; `None` = every light.
    lights: Option<Vec<bool>>,
    light_names: Option<Vec<String>>,
}

/// Statistics of one DFA of a set.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DfaStats {
    /// Number of leaf patterns in the DFA.
    pub patterns: usize,
    /// States reachable from the start state.
    pub states: usize,
    /// Heap memory of the DFA's tables.
    pub memory_bytes: usize,
    /// Number of byte equivalence classes.
    pub byte_classes: usize,
}

/// Compiled expressions over one alphabet.
#[derive(Debug)]
pub struct LpeSet {
    enc: Encoding,
    groups: Vec<Group>,
    leaf_hirs: Vec<Hir>,
    exprs: Vec<ExprInfo>,
    opts: CompileOptions,
}

/// The DFA states of a partly stepped path, one per DFA of the set.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Cursor {
    /// Inline for up to two DFAs (the common case), so cloning a cursor per trie node does
    /// not allocate.
    states: smallvec::SmallVec<[StateID; 2]>,
}

/// One bit per leaf pattern, inline up to 128 leaves.
type LeafBits = smallvec::SmallVec<[u64; 2]>;

fn bit(bits: &LeafBits, i: usize) -> bool {
    bits[i / 64] >> (i % 64) & 1 == 1
}

fn thompson_config(opts: &CompileOptions) -> thompson::Config {
    thompson::Config::new()
        .utf8(false)
        .shrink(false)
        .which_captures(thompson::WhichCaptures::None)
        .nfa_size_limit(Some(opts.nfa_size_limit))
}

enum BuildFail {
    SizeLimit(String),
    Other(String),
}

impl BuildFail {
    fn into_error(self, name: &str, _opts: &CompileOptions) -> CompileError {
        match self {
            BuildFail::SizeLimit(detail) => CompileError::TooLarge {
                name: name.to_string(),
                detail,
            },
            BuildFail::Other(detail) => CompileError::Build {
                name: name.to_string(),
                detail,
            },
        }
    }
}

/// An estimate of the work of determinising `hirs`: the sum, over the positions (bytes) of
/// the patterns with every counted repetition unrolled, of how many different prefix lengths
/// a position can be reached at (capped at the number of positions), plus one per position.
/// Subset construction touches each position about that many times, so this is near the
/// real cost for nested counts of optional items (quadratic in the unrolled length) and
/// linear for fixed counts (`(.{64}){64}`). Stops counting once over `limit`.
pub fn determinize_work(hirs: &[&Hir], limit: u64) -> u64 {
    let mut positions = Work {
        cap: u64::MAX,
        limit,
        total: 0,
    };
    for h in hirs {
        positions.walk(h, 0);
    }
    let mut work = Work {
        cap: positions.total,
        limit,
        total: 0,
    };
    for h in hirs {
        work.walk(h, 0);
    }
    work.total
}

/// Sums the widths of positions; a width is `max − min` of the prefix lengths at which a
/// position can be entered (saturated at `cap`, which also stands for "unbounded").
struct Work {
    cap: u64,
    limit: u64,
    total: u64,
}

impl Work {
    /// Walks `h` entered with slack `width`; returns the slack on leaving it.
    fn walk(&mut self, h: &Hir, width: u64) -> u64 {
        use regex_syntax::hir::HirKind;
        if self.total > self.limit {
            return width;
        }
        let width = width.min(self.cap);
        self.total = self.total.saturating_add(1);
        match h.kind() {
            HirKind::Empty | HirKind::Look(_) => width,
            HirKind::Literal(l) => {
                let n = l.0.len() as u64;
                self.total = self
                    .total
                    .saturating_add(n.saturating_mul(width.saturating_add(1)));
                width
            }
            HirKind::Class(_) => {
                self.total = self.total.saturating_add(width.saturating_add(1));
                width
            }
            HirKind::Capture(c) => self.walk(&c.sub, width),
            HirKind::Concat(xs) => xs.iter().fold(width, |w, x| self.walk(x, w)),
            HirKind::Alternation(xs) => {
                let mut exit = width;
                for x in xs {
                    exit = exit.max(self.walk(x, width));
                }
                if let Some((lo, hi)) = lengths(h) {
                    exit = exit.max(width.saturating_add(u64::from(hi - lo)));
                }
                exit.min(self.cap)
            }
            HirKind::Repetition(r) => {
                // An unbounded loop is one more copy that adds no slack: a DFA does not
                // count its iterations (`C.*<RD>{100}L` is cheap).
                let copies = r.max.unwrap_or(r.min.saturating_add(1));
                let longest = lengths(&r.sub).map(|(_, hi)| u64::from(hi));
                let mut w = width;
                for i in 0..copies {
                    if self.total > self.limit {
                        break;
                    }
                    let exit = self.walk(&r.sub, w);
                    // A copy past the minimum may be skipped: it adds its whole length.
                    w = match (i < r.min, r.max, longest) {
                        (false, Some(_), Some(hi)) => exit.max(w.saturating_add(hi)),
                        (false, None, _) => w,
                        _ => exit,
                    }
                    .min(self.cap);
                }
                w
            }
        }
    }
}

/// The shortest and longest match of `h` in bytes, if bounded.
fn lengths(h: &Hir) -> Option<(u32, u32)> {
    let p = h.properties();
    Some((p.minimum_len()? as u32, p.maximum_len()? as u32))
}

fn build_dfa(
    hirs: &[&Hir],
    limit: usize,
    opts: &CompileOptions,
) -> Result<dense::DFA<Vec<u32>>, BuildFail> {
    let work = determinize_work(hirs, opts.determinize_work_limit);
    if work > opts.determinize_work_limit {
        return Err(BuildFail::SizeLimit(format!(
            "determinising it would take more than {} steps (nested repetition counts \
             unroll too far)",
            opts.determinize_work_limit
        )));
    }
    let nfa = thompson::Compiler::new()
        .configure(thompson_config(opts))
        .build_many_from_hir(hirs)
        .map_err(|e| match e.size_limit() {
            Some(l) => BuildFail::SizeLimit(format!(
                "its NFA exceeds the limit of {l} bytes before determinisation"
            )),
            None => BuildFail::Other(e.to_string()),
        })?;
    dense::Builder::new()
        .configure(
            dense::Config::new()
                .match_kind(MatchKind::All)
                .start_kind(StartKind::Anchored)
                .minimize(false)
                .accelerate(false)
                .specialize_start_states(false)
                .determinize_size_limit(Some(limit))
                .dfa_size_limit(Some(limit)),
        )
        .build_from_nfa(&nfa)
        .map_err(|e| {
            if e.is_size_limit_exceeded() {
                BuildFail::SizeLimit(format!("its DFA exceeds the limit of {limit} bytes"))
            } else {
                BuildFail::Other(e.to_string())
            }
        })
}

fn anchored_start(dfa: &dense::DFA<Vec<u32>>) -> StateID {
    dfa.start_state(&start::Config::new().anchored(Anchored::Yes))
        .expect("anchored start states are built (StartKind::Anchored) and no look-behind is used")
}

impl LpeSet {
    /// Compiles `specs` against `alphabet`.
    pub fn compile(
        specs: &[LpeSpec],
        alphabet: &Alphabet,
        opts: &CompileOptions,
    ) -> Result<Compiled, CompileError> {
        let mut low = Lowerer::new(alphabet);
        let mut leaf_hirs: Vec<Hir> = Vec::new();
        let mut leaf_owner: Vec<usize> = Vec::new();
        let mut leaf_index: HashMap<String, usize> = HashMap::new();
        let mut exprs = Vec::new();
        let mut warnings = Vec::new();
        for (k, spec) in specs.iter().enumerate() {
            let tree = lower_tree(&spec.expr, &mut low, &mut |hir: Hir| {
                let key = hir.to_string();
                *leaf_index.entry(key).or_insert_with(|| {
                    leaf_hirs.push(hir);
                    leaf_owner.push(k);
                    leaf_hirs.len() - 1
                })
            })
            .map_err(|LowerError::TooComplex| CompileError::TooComplex {
                name: spec.name.clone(),
            })?;
            // The lowerer's warnings are this expression's: name it (several expressions
            // may be evaluated together, and a column means nothing without its text).
            for mut w in low.warnings.drain(..) {
                w.expression = Some(spec.name.clone());
                if !warnings.contains(&w) {
                    warnings.push(w);
                }
            }
            let (lights, light_names) = match &spec.lights {
                Some(names) if !names.is_empty() => {
                    let mut mask = vec![false; alphabet.lights.len()];
                    for n in names {
                        match alphabet.lights.get(n) {
                            Some(id) => mask[id as usize] = true,
                            None => warnings.push(Warning {
                                span: None,
                                message: format!(
                                    "light select: the log has no light named `{n}`{}",
                                    nearest_labels(alphabet, n)
                                ),
                                expression: Some(spec.name.clone()),
                            }),
                        }
                    }
                    (Some(mask), Some(names.clone()))
                }
                _ => (None, None),
            };
            exprs.push(ExprInfo {
                name: spec.name.clone(),
                tree,
                lights,
                light_names,
            });
        }
        let enc = low.encoding();
        let mut groups = Vec::new();
        build_planned_groups(&leaf_hirs, opts, &mut groups)
            .map_err(|(leaf, fail)| fail.into_error(&specs[leaf_owner[leaf]].name, opts))?;
        let set = LpeSet {
            enc,
            groups,
            leaf_hirs,
            exprs,
            opts: opts.clone(),
        };
        if opts.lint {
            for (x, spec) in set.exprs.iter().zip(specs) {
                lint_satisfiable(&set, x, spec, alphabet, &mut warnings);
            }
        }
        Ok(Compiled { set, warnings })
    }

    /// Number of expressions.
    pub fn len(&self) -> usize {
        self.exprs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.exprs.is_empty()
    }

    /// The name of expression `i`.
    pub fn name(&self, i: usize) -> &str {
        &self.exprs[i].name
    }

    /// The byte layout of events in this set's DFAs.
    pub fn encoding(&self) -> Encoding {
        self.enc
    }

    /// Number of distinct leaf patterns.
    pub fn pattern_count(&self) -> usize {
        self.leaf_hirs.len()
    }

    /// The leaf patterns of expression `i`, printed as `(?-u)` byte regexes.
    pub fn patterns_of(&self, i: usize) -> Vec<String> {
        let mut leaves = Vec::new();
        self.exprs[i].tree.leaves(&mut leaves);
        leaves
            .into_iter()
            .map(|l| crate::lpe::compile::print_byte_pattern(&self.leaf_hirs[l]))
            .collect()
    }

    /// Statistics of every DFA in the set.
    pub fn dfa_stats(&self) -> Vec<DfaStats> {
        self.groups
            .iter()
            .map(|g| DfaStats {
                patterns: g.leaves.len(),
                states: reachable_states(&g.dfa, g.start).len(),
                memory_bytes: g.dfa.memory_usage(),
                byte_classes: g.dfa.byte_classes().alphabet_len(),
            })
            .collect()
    }

    /// The cursor before the first event.
    pub fn start(&self) -> Cursor {
        Cursor {
            states: self.groups.iter().map(|g| g.start).collect(),
        }
    }

    /// Steps every DFA over one event.
    pub fn step(&self, cursor: &mut Cursor, e: &Event) {
        let mut buf = [0u8; MAX_EVENT_BYTES];
        let bytes = self.enc.encode(e, &mut buf);
        for (g, s) in self.groups.iter().zip(cursor.states.iter_mut()) {
            let mut st = *s;
            for &b in bytes {
                st = g.dfa.next_state(st, b);
            }
            *s = st;
        }
    }

    /// Whether no continuation can make any leaf pattern match (every DFA is dead). For
    /// expressions with `^` or `-` this does not mean the expression cannot match.
    pub fn all_leaves_dead(&self, cursor: &Cursor) -> bool {
        self.groups
            .iter()
            .zip(&cursor.states)
            .all(|(g, &s)| g.dfa.is_dead_state(s))
    }

    /// Which leaf patterns match the path stepped so far, as a bit per leaf.
    fn leaf_matches(&self, cursor: &Cursor) -> LeafBits {
        let mut leaf: LeafBits = smallvec::smallvec![0; self.leaf_hirs.len().div_ceil(64)];
        for (g, &s) in self.groups.iter().zip(&cursor.states) {
            let eoi = g.dfa.next_eoi_state(s);
            if g.dfa.is_match_state(eoi) {
                for i in 0..g.dfa.match_len(eoi) {
                    let l = g.leaves[g.dfa.match_pattern(eoi, i).as_usize()];
                    leaf[l / 64] |= 1 << (l % 64);
                }
            }
        }
        leaf
    }

    fn light_ok(&self, x: &ExprInfo, last: Option<&Event>) -> bool {
        match (&x.lights, last) {
            (Some(mask), Some(e)) if e.ty == EventType::Light => e
                .light
                .is_some_and(|l| mask.get(l.index()).copied().unwrap_or(false)),
            _ => true,
        }
    }

    /// Which expressions accept the path stepped so far, whose last event is `last`
    /// (needed for light select). `out` receives one bool per expression.
    pub fn accepted_into(&self, cursor: &Cursor, last: Option<&Event>, out: &mut Vec<bool>) {
        let leaf = self.leaf_matches(cursor);
        out.clear();
        out.extend(
            self.exprs
                .iter()
                .map(|x| x.tree.eval(&|i| bit(&leaf, i)) && self.light_ok(x, last)),
        );
    }

    /// Which expressions match the whole event string `path`, one bool per expression.
    pub fn matches(&self, path: &[Event]) -> Vec<bool> {
        let mut c = self.start();
        for e in path {
            self.step(&mut c, e);
        }
        let mut out = Vec::with_capacity(self.exprs.len());
        self.accepted_into(&c, path.last(), &mut out);
        out
    }

    /// Whether expression `i` matches `path`.
    pub fn matches_one(&self, i: usize, path: &[Event]) -> bool {
        self.matches(path)[i]
    }

    /// Explains why expression `i` does or does not match `path`: the first event after
    /// which no completion of the path can match, and what the expression could accept at
    /// that position instead.
    pub fn explain(
        &self,
        i: usize,
        path: &[Event],
        alphabet: &Alphabet,
    ) -> Result<Explanation, CompileError> {
        Ok(self.explainer(i, alphabet)?.explain(path))
    }

    /// Builds the analysis behind [`LpeSet::explain`] once, for explaining many paths of
    /// expression `i`.
    pub fn explainer<'s>(
        &'s self,
        i: usize,
        alphabet: &'s Alphabet,
    ) -> Result<Explainer<'s>, CompileError> {
        Ok(Explainer {
            set: self,
            expr: i,
            alphabet,
            oracle: Oracle::build(self, &self.exprs[i], alphabet)?,
        })
    }

    /// Whether expression `i` can match any complete path over this alphabet (with its
    /// light select).
    pub fn can_match_anything(&self, i: usize, alphabet: &Alphabet) -> Result<bool, CompileError> {
        let oracle = Oracle::build(self, &self.exprs[i], alphabet)?;
        Ok(oracle.good(oracle.start))
    }
}

/// Warns when an expression, or one alternative of a plain one, can match no complete path.
fn lint_satisfiable(
    set: &LpeSet,
    x: &ExprInfo,
    spec: &LpeSpec,
    alphabet: &Alphabet,
    warnings: &mut Vec<Warning>,
) {
    // A lint never fails compilation: an oracle over the size limit is skipped.
    let Ok(oracle) = Oracle::build(set, x, alphabet) else {
        return;
    };
    if !oracle.good(oracle.start) {
        let selected = if x.light_names.is_some() {
            " with its light select"
        } else {
            ""
        };
        warnings.push(Warning {
            span: None,
            message: format!(
                "can match no complete path over this log's labels{selected} (a complete path \
                 is C, then R/T/V events, then one L, O or B)"
            ),
            expression: Some(spec.name.clone()),
        });
        return;
    }
    let PathExpr::Path(Regex::Alt(branches)) = &spec.expr else {
        return;
    };
    for b in branches {
        let mut low = Lowerer::new(alphabet);
        let Ok(hir) = low.lower_path(b) else { continue };
        let Ok(o) = Oracle::from_leaves(
            &[&hir],
            &Tree::Leaf(0),
            None,
            &spec.name,
            set.enc,
            &set.opts,
            alphabet,
        ) else {
            continue;
        };
        if !o.good(o.start) {
            warnings.push(Warning {
                span: None,
                message: format!(
                    "the alternative `{}` can match no complete path over this log's labels",
                    crate::lpe::ast::print_regex(b, crate::lpe::Dialect::VRay)
                ),
                expression: Some(spec.name.clone()),
            });
        }
    }
}

/// How much larger than its two parts together a merged group may be. Where leaves share
/// structure (common prefixes, disjoint first events) the product of their DFAs has about
/// as many states as the parts together and one DFA walks them all at once; where they
/// interleave (`C.*'a'.*L` with `C.*'b'.*L`) it grows multiplicatively, costs more memory
/// and determinising time than the parts, and they stay apart.
const MERGE_GROWTH: usize = 2;

/// Compiles every leaf alone, then packs leaves into multi-pattern groups, sizing each
/// merge on the product of the parts' DFAs ([`Plan`]) before anything is determinised: a
/// group is determinised once, when it is known to fit. (Determinising the whole set and
/// halving it on failure made compile time superlinear in the number of expressions: each
/// failed attempt cost as much as a DFA of the whole size limit.) Merging goes pairwise in
/// rounds, neighbours first, so sizing costs about the total states times the rounds. A
/// planned group that still fails (the plan leaves out the determiniser's own memory) is
/// split in halves as before.
fn build_planned_groups(
    hirs: &[Hir],
    opts: &CompileOptions,
    out: &mut Vec<Group>,
) -> Result<(), (usize, BuildFail)> {
    let mut singles: Vec<Option<Group>> = Vec::with_capacity(hirs.len());
    let mut plans: Vec<Plan> = Vec::with_capacity(hirs.len());
    for (i, h) in hirs.iter().enumerate() {
        let dfa = build_dfa(&[h], opts.single_size_limit, opts).map_err(|f| (i, f))?;
        let start = anchored_start(&dfa);
        let work = determinize_work(&[h], opts.determinize_work_limit);
        plans.push(Plan::of_dfa(i, &dfa, start, work));
        singles.push(Some(Group {
            dfa,
            start,
            leaves: vec![i],
        }));
    }
    // Plans too large to merge with anything are set aside at once.
    let mut done: Vec<Plan> = Vec::new();
    // Rounds: each merging one leaf's plan into another at least once per pair that fits;
    // bounded so that sets whose leaves never fit together stop soon.
    let max_rounds = 2 * (usize::BITS - hirs.len().leading_zeros()) as usize + 4;
    let mut idle = 0;
    for offset in 0..max_rounds {
        let (big, rest): (Vec<Plan>, Vec<Plan>) = plans
            .into_iter()
            .partition(|p| p.table_bytes(p.states()) > opts.group_size_limit);
        done.extend(big);
        plans = rest;
        if plans.len() < 2 {
            break;
        }
        let mut next: Vec<Plan> = Vec::with_capacity(plans.len());
        let mut merged_any = false;
        let mut it = plans.into_iter();
        // Alternate the pairing so that two neighbours that did not fit meet others.
        if offset % 2 == 1 {
            next.extend(it.next());
        }
        while let Some(a) = it.next() {
            let Some(b) = it.next() else {
                next.push(a);
                break;
            };
            match a.merge(&b, opts) {
                Some(m) => {
                    merged_any = true;
                    next.push(m);
                }
                None => {
                    next.push(a);
                    next.push(b);
                }
            }
        }
        plans = next;
        idle = if merged_any { 0 } else { idle + 1 };
        if idle == 2 {
            break;
        }
    }
    done.extend(plans);
    done.sort_by_key(|p| p.leaves[0]);
    for p in done {
        if let [leaf] = p.leaves[..] {
            out.push(singles[leaf].take().expect("each leaf is in one plan"));
        } else {
            build_groups(hirs, &p.leaves, opts, out)?;
        }
    }
    Ok(())
}

/// A planned group: the reachable states of the product of its leaves' DFAs, as a table
/// over the joint byte classes. The product's states are the states the determinised
/// union has (each state of a leaf's DFA stands for its NFA states and match patterns; the
/// union's are disjoint unions of those), so its size is known before the union is built.
struct Plan {
    leaves: Vec<usize>,
    class_of: [u16; 256],
    classes: usize,
    /// `state * classes + class` → state; state 0 is the start.
    next: Vec<u32>,
    /// The sum of the leaves' [`determinize_work`].
    work: u64,
}

impl Plan {
    /// The reachable states of one leaf's DFA.
    fn of_dfa(leaf: usize, dfa: &dense::DFA<Vec<u32>>, start: StateID, work: u64) -> Plan {
        let bc = dfa.byte_classes();
        let mut class_of = [0u16; 256];
        let mut reps: Vec<u8> = Vec::new();
        for b in 0..=255u8 {
            let c = bc.get(b) as usize;
            if c == reps.len() {
                reps.push(b);
            }
            class_of[b as usize] = c as u16;
        }
        let states = reachable_states(dfa, start);
        let index: rustc_hash::FxHashMap<StateID, u32> = states
            .iter()
            .enumerate()
            .map(|(i, &s)| (s, i as u32))
            .collect();
        let mut next = Vec::with_capacity(states.len() * reps.len());
        for &s in &states {
            next.extend(reps.iter().map(|&b| index[&dfa.next_state(s, b)]));
        }
        Plan {
            leaves: vec![leaf],
            class_of,
            classes: reps.len(),
            next,
            work,
        }
    }

    fn states(&self) -> usize {
        self.next.len() / self.classes
    }

    /// The dense DFA's table bytes for `states` states over this plan's byte classes (plus
    /// the end-of-input class, the stride a power of two, a `u32` per transition, and the
    /// dead and quit states).
    fn table_bytes(&self, states: usize) -> usize {
        Self::bytes(states, self.classes)
    }

    fn bytes(states: usize, classes: usize) -> usize {
        states
            .saturating_add(2)
            .saturating_mul((classes + 1).next_power_of_two())
            .saturating_mul(4)
    }

    /// The union of two plans, or `None` when it would exceed the group size limit, the
    /// work limit, or [`MERGE_GROWTH`] times the parts' states. Costs at most the
    /// product's states × classes table look-ups, with no NFA work.
    fn merge(&self, other: &Plan, opts: &CompileOptions) -> Option<Plan> {
        self.merge_within(other, opts, MERGE_GROWTH)
    }

    #[cfg(test)]
    fn merge_unbounded(a: &Plan, b: &Plan, opts: &CompileOptions) -> Plan {
        a.merge_within(b, opts, usize::MAX)
            .expect("within the group size limit")
    }

    fn merge_within(&self, other: &Plan, opts: &CompileOptions, growth: usize) -> Option<Plan> {
        let work = self.work.saturating_add(other.work);
        if work > opts.determinize_work_limit {
            return None;
        }
        let mut class_of = [0u16; 256];
        let mut reps: Vec<(u16, u16)> = Vec::new();
        let mut keys: rustc_hash::FxHashMap<(u16, u16), u16> = Default::default();
        for (b, slot) in class_of.iter_mut().enumerate() {
            let key = (self.class_of[b], other.class_of[b]);
            let n = keys.len() as u16;
            *slot = *keys.entry(key).or_insert_with(|| {
                reps.push(key);
                n
            });
        }
        let classes = reps.len();
        let stride_bytes = (classes + 1).next_power_of_two() * 4;
        let max_states = (self.states() + other.states())
            .saturating_mul(growth)
            .min((opts.group_size_limit / stride_bytes).saturating_sub(2));
        let mut index: rustc_hash::FxHashMap<(u32, u32), u32> = Default::default();
        let mut order: Vec<(u32, u32)> = vec![(0, 0)];
        index.insert((0, 0), 0);
        let mut next: Vec<u32> = Vec::new();
        let mut k = 0;
        while k < order.len() {
            let (x, y) = order[k];
            k += 1;
            for &(cx, cy) in &reps {
                let key = (
                    self.next[x as usize * self.classes + cx as usize],
                    other.next[y as usize * other.classes + cy as usize],
                );
                let id = match index.get(&key) {
                    Some(&id) => id,
                    None => {
                        if order.len() >= max_states {
                            return None;
                        }
                        let id = order.len() as u32;
                        index.insert(key, id);
                        order.push(key);
                        id
                    }
                };
                next.push(id);
            }
        }
        let mut leaves = self.leaves.clone();
        leaves.extend_from_slice(&other.leaves);
        Some(Plan {
            leaves,
            class_of,
            classes,
            next,
            work,
        })
    }
}

fn build_groups(
    hirs: &[Hir],
    ids: &[usize],
    opts: &CompileOptions,
    out: &mut Vec<Group>,
) -> Result<(), (usize, BuildFail)> {
    if ids.is_empty() {
        return Ok(());
    }
    let limit = if ids.len() == 1 {
        opts.single_size_limit
    } else {
        opts.group_size_limit
    };
    let refs: Vec<&Hir> = ids.iter().map(|&i| &hirs[i]).collect();
    match build_dfa(&refs, limit, opts) {
        Ok(dfa) => {
            let start = anchored_start(&dfa);
            out.push(Group {
                dfa,
                start,
                leaves: ids.to_vec(),
            });
            Ok(())
        }
        Err(BuildFail::SizeLimit(_)) if ids.len() > 1 => {
            let (a, b) = ids.split_at(ids.len() / 2);
            build_groups(hirs, a, opts, out)?;
            build_groups(hirs, b, opts, out)
        }
        Err(fail) => Err((ids[0], fail)),
    }
}

/// Lowers the boolean tree, registering each plain regex as a leaf.
fn lower_tree(
    e: &PathExpr,
    low: &mut Lowerer,
    leaf: &mut dyn FnMut(Hir) -> usize,
) -> Result<Tree, LowerError> {
    Ok(match e {
        PathExpr::Path(r) => Tree::Leaf(leaf(low.lower_path(r)?)),
        PathExpr::Union(xs) => Tree::Or(
            xs.iter()
                .map(|x| lower_tree(x, low, leaf))
                .collect::<Result<_, _>>()?,
        ),
        PathExpr::Inter(xs) => Tree::And(
            xs.iter()
                .map(|x| lower_tree(x, low, leaf))
                .collect::<Result<_, _>>()?,
        ),
        PathExpr::Diff(a, b) => Tree::And(vec![
            lower_tree(a, low, leaf)?,
            Tree::Not(Box::new(lower_tree(b, low, leaf)?)),
        ]),
        PathExpr::Not(a) => Tree::Not(Box::new(lower_tree(a, low, leaf)?)),
    })
}

/// Every state reachable from `start`, in BFS order, with its successor per byte class
/// representative.
fn reachable_states(dfa: &dense::DFA<Vec<u32>>, start: StateID) -> Vec<StateID> {
    let reps: Vec<u8> = dfa
        .byte_classes()
        .representatives(0..=255)
        .filter_map(|u| u.as_u8())
        .collect();
    let mut seen: std::collections::HashSet<StateID> = std::collections::HashSet::new();
    let mut order = vec![start];
    seen.insert(start);
    let mut k = 0;
    while k < order.len() {
        let s = order[k];
        k += 1;
        for &b in &reps {
            let t = dfa.next_state(s, b);
            if seen.insert(t) {
                order.push(t);
            }
        }
    }
    order
}

// ---------------------------------------------------------------------------------------
// Explain: exact "can any completion still match" analysis.

/// Explains paths for one expression of a set (see [`LpeSet::explainer`]).
pub struct Explainer<'s> {
    set: &'s LpeSet,
    expr: usize,
    alphabet: &'s Alphabet,
    oracle: Oracle,
}

impl Explainer<'_> {
    /// Why the expression does or does not match `path`.
    pub fn explain(&self, path: &[Event]) -> Explanation {
        let (set, x) = (self.set, &self.set.exprs[self.expr]);
        let mut ex = self.oracle.explain(path, self.alphabet);
        if !ex.matched && x.lights.is_some() {
            let mut c = set.start();
            for e in path {
                set.step(&mut c, e);
            }
            let leaf = set.leaf_matches(&c);
            ex.excluded_by_light_select =
                x.tree.eval(&|l| bit(&leaf, l)) && !set.light_ok(x, path.last());
        }
        ex
    }
}

/// The result of [`LpeSet::explain`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct Explanation {
    /// Whether the expression (with its light select) matches the path.
    pub matched: bool,
    /// The index of the first event after which no completion of the path can match
    /// (`None` when the path matches, or when the expression matches no path at all).
    pub failed_at: Option<usize>,
    /// What the expression could accept at `failed_at` instead of the event there, in
    /// LPE notation (empty when nothing could: the prefix before it was already complete).
    pub could_accept: Vec<String>,
    /// The expression matches no complete path over this alphabet at all.
    pub matches_nothing: bool,
    /// The path ends in a light that the expression's light select excludes.
    pub excluded_by_light_select: bool,
}

/// A DFA of one expression's leaves plus the universe (and light select), with the set of
/// states from which an accepting completion exists.
struct Oracle {
    enc: Encoding,
    dfa: dense::DFA<Vec<u32>>,
    start: StateID,
    /// Formula over local patterns: 0 = universe, 1 = light select (or universe again),
    /// 2.. = the expression's leaves.
    tree: Tree,
    good: HashMap<StateID, bool>,
}

impl Oracle {
    fn build(set: &LpeSet, x: &ExprInfo, alphabet: &Alphabet) -> Result<Oracle, CompileError> {
        let mut leaves = Vec::new();
        x.tree.leaves(&mut leaves);
        let hirs: Vec<&Hir> = leaves.iter().map(|&l| &set.leaf_hirs[l]).collect();
        let local: HashMap<usize, usize> =
            leaves.iter().enumerate().map(|(k, &l)| (l, k)).collect();
        let tree = x.tree.remap(&|l| local[&l]);
        Oracle::from_leaves(
            &hirs,
            &tree,
            x.light_names.as_deref(),
            &x.name,
            set.enc,
            &set.opts,
            alphabet,
        )
    }

    /// `tree` is over indices into `hirs`.
    fn from_leaves(
        hirs: &[&Hir],
        tree: &Tree,
        light_names: Option<&[String]>,
        name: &str,
        enc: Encoding,
        opts: &CompileOptions,
        alphabet: &Alphabet,
    ) -> Result<Oracle, CompileError> {
        let mut low = Lowerer::new(alphabet);
        let lower = |low: &mut Lowerer, r: &Regex| {
            low.lower_path(r)
                .map_err(|LowerError::TooComplex| CompileError::TooComplex {
                    name: name.to_string(),
                })
        };
        let universe = lower(&mut low, &universe_regex())?;
        let select = match light_names {
            Some(names) => lower(&mut low, &light_select_regex(names))?,
            None => universe.clone(),
        };
        let mut all: Vec<&Hir> = vec![&universe, &select];
        all.extend(hirs.iter().copied());
        let dfa =
            build_dfa(&all, opts.single_size_limit, opts).map_err(|f| f.into_error(name, opts))?;
        let tree = Tree::And(vec![Tree::Leaf(0), Tree::Leaf(1), tree.remap(&|l| l + 2)]);
        let start = anchored_start(&dfa);
        let mut o = Oracle {
            enc,
            dfa,
            start,
            tree,
            good: HashMap::new(),
        };
        o.compute_good();
        Ok(o)
    }

    fn accepts_here(&self, s: StateID) -> bool {
        let eoi = self.dfa.next_eoi_state(s);
        if !self.dfa.is_match_state(eoi) {
            return self.tree.eval(&|_| false);
        }
        let n = self.dfa.match_len(eoi);
        let pats: Vec<usize> = (0..n)
            .map(|i| self.dfa.match_pattern(eoi, i).as_usize())
            .collect();
        self.tree.eval(&|p| pats.contains(&p))
    }

    fn compute_good(&mut self) {
        let states = reachable_states(&self.dfa, self.start);
        let reps: Vec<u8> = self
            .dfa
            .byte_classes()
            .representatives(0..=255)
            .filter_map(|u| u.as_u8())
            .collect();
        let index: HashMap<StateID, usize> =
            states.iter().enumerate().map(|(i, &s)| (s, i)).collect();
        let mut preds: Vec<Vec<usize>> = vec![Vec::new(); states.len()];
        for (i, &s) in states.iter().enumerate() {
            for &b in &reps {
                let t = index[&self.dfa.next_state(s, b)];
                preds[t].push(i);
            }
        }
        let mut good = vec![false; states.len()];
        let mut work: Vec<usize> = Vec::new();
        for (i, &s) in states.iter().enumerate() {
            if self.accepts_here(s) {
                good[i] = true;
                work.push(i);
            }
        }
        while let Some(t) = work.pop() {
            for &p in &preds[t] {
                if !good[p] {
                    good[p] = true;
                    work.push(p);
                }
            }
        }
        self.good = states.into_iter().zip(good).collect();
    }

    fn good(&self, s: StateID) -> bool {
        self.good.get(&s).copied().unwrap_or(false)
    }

    fn step_bytes(&self, mut s: StateID, bytes: &[u8]) -> StateID {
        for &b in bytes {
            s = self.dfa.next_state(s, b);
        }
        s
    }

    fn explain(&self, path: &[Event], alphabet: &Alphabet) -> Explanation {
        let enc = self.enc;
        let mut buf = [0u8; MAX_EVENT_BYTES];
        let mut s = self.start;
        let mut ex = Explanation {
            matched: false,
            failed_at: None,
            could_accept: Vec::new(),
            matches_nothing: !self.good(self.start),
            excluded_by_light_select: false,
        };
        if ex.matches_nothing {
            return ex;
        }
        for (i, e) in path.iter().enumerate() {
            let next = self.step_bytes(s, enc.encode(e, &mut buf));
            if !self.good(next) {
                ex.failed_at = Some(i);
                ex.could_accept = self.could_accept(s, alphabet);
                break;
            }
            s = next;
        }
        if ex.failed_at.is_none() {
            ex.matched = self.accepts_here(s);
        }
        ex
    }

    /// The events acceptable from state `s` that keep a completion possible.
    fn could_accept(&self, s: StateID, alphabet: &Alphabet) -> Vec<String> {
        let enc = self.enc;
        let mut out: Vec<String> = Vec::new();
        for ty in EventType::ALL {
            // Label descriptions (after the type and scattering) → scattering types.
            let mut by_labels: Vec<(String, Vec<Scatter>)> = Vec::new();
            let valid: Vec<Scatter> = Scatter::ALL
                .into_iter()
                .filter(|&sc| is_valid_kind(ty, sc))
                .collect();
            for &sc in &valid {
                let s1 = self.dfa.next_state(s, Encoding::code(ty, sc));
                if !self.good(s1) {
                    continue;
                }
                let (a_max, a_kind) = match ty {
                    EventType::Camera | EventType::Background => (0, LabelKind::Object),
                    EventType::Light => (enc.lights, LabelKind::Light),
                    _ => (enc.objects, LabelKind::Object),
                };
                let m_max = if ty.carries_object_labels() {
                    enc.materials
                } else {
                    0
                };
                let alts = self.slot_alternatives(s1, a_max, enc.a_width, m_max, enc.m_width);
                for (a, b, c) in merge_material_namespace(alts, m_max) {
                    let mut text = String::new();
                    describe_slot(&mut text, &a, a_max, a_kind, alphabet);
                    describe_slot(&mut text, &b, m_max, LabelKind::Material, alphabet);
                    if let Some(c) = c {
                        describe_slot(&mut text, &c, m_max, LabelKind::Material, alphabet);
                    }
                    match by_labels.iter_mut().find(|(t, _)| *t == text) {
                        Some((_, scs)) => {
                            if !scs.contains(&sc) {
                                scs.push(sc)
                            }
                        }
                        None => by_labels.push((text, vec![sc])),
                    }
                }
            }
            for (labels, scs) in by_labels {
                let t = ty.as_char();
                let scatter = if scs.len() == valid.len() {
                    String::new()
                } else if scs.len() == 1 {
                    scs[0].as_char().map(String::from).unwrap_or_default()
                } else {
                    let letters: String = scs.iter().filter_map(|s| s.as_char()).collect();
                    format!("[{letters}]")
                };
                let text = match (scatter.is_empty(), labels.is_empty()) {
                    (true, true) => t.to_string(),
                    (true, false) if ty.has_scatter() => format!("<{t}.{labels}>"),
                    (true, false) => format!("<{t}{labels}>"),
                    (false, _) => format!("<{t}{scatter}{labels}>"),
                };
                if !out.contains(&text) {
                    out.push(text);
                }
            }
        }
        out
    }

    /// Groups the values of slots A, B, C (stepped in order) that keep a completion
    /// possible, as (A values, B values, C values) products.
    fn slot_alternatives(
        &self,
        s: StateID,
        a_max: u32,
        a_w: usize,
        m_max: u32,
        m_w: usize,
    ) -> Vec<(Vec<u32>, Vec<u32>, Vec<u32>)> {
        let mut out = Vec::new();
        for (sa, avals) in self.group_values(s, a_max, a_w) {
            for (sb, bvals) in self.group_values(sa, m_max, m_w) {
                for (sc, cvals) in self.group_values(sb, m_max, m_w) {
                    if self.good(sc) {
                        out.push((avals.clone(), bvals.clone(), cvals));
                    }
                }
            }
        }
        out
    }

    /// The values `0..=max` grouped by the state they lead to, keeping live states only.
    fn group_values(&self, s: StateID, max: u32, w: usize) -> Vec<(StateID, Vec<u32>)> {
        let mut groups: Vec<(StateID, Vec<u32>)> = Vec::new();
        let mut bytes = [0u8; 4];
        for v in 0..=max {
            for (i, b) in bytes[..w].iter_mut().enumerate() {
                *b = (v >> (8 * (w - 1 - i))) as u8;
            }
            let t = self.step_bytes(s, &bytes[..w]);
            if !self.good(t) {
                continue;
            }
            match groups.iter_mut().find(|g| g.0 == t) {
                Some(g) => g.1.push(v),
                None => groups.push((t, vec![v])),
            }
        }
        groups
    }
}

/// Slot alternatives with the material and lobe slots merged where they express one
/// material-namespace label: `(A, X, all)` and `(A, ¬X, X)` together mean "the material or
/// the lobe label is in X", which `'mX'` says. The third element is `None` when merged.
#[allow(clippy::type_complexity)]
fn merge_material_namespace(
    alts: Vec<(Vec<u32>, Vec<u32>, Vec<u32>)>,
    m_max: u32,
) -> Vec<(Vec<u32>, Vec<u32>, Option<Vec<u32>>)> {
    let all: Vec<u32> = (0..=m_max).collect();
    let mut used = vec![false; alts.len()];
    let mut out = Vec::new();
    let complement =
        |x: &Vec<u32>| -> Vec<u32> { all.iter().copied().filter(|v| !x.contains(v)).collect() };
    for i in 0..alts.len() {
        if used[i] {
            continue;
        }
        let (a, b, c) = &alts[i];
        // Either this is (A, X, all) or (A, ¬X, X); find the other half.
        let x = if *c == all { b.clone() } else { c.clone() };
        if x.len() < all.len() {
            let want_b = if *c == all { complement(&x) } else { x.clone() };
            let want_c = if *c == all { x.clone() } else { all.clone() };
            let valid_self = *c == all || *b == complement(&x);
            let partner = (0..alts.len()).find(|&j| {
                !used[j] && j != i && alts[j].0 == *a && alts[j].1 == want_b && alts[j].2 == want_c
            });
            if let (true, Some(j)) = (valid_self, partner) {
                used[i] = true;
                used[j] = true;
                out.push((a.clone(), x, None));
                continue;
            }
        }
        used[i] = true;
        out.push((a.clone(), b.clone(), Some(c.clone())));
    }
    out
}

/// Appends a label constraint for slot values `vals` (of `0..=max`) to `text`.
fn describe_slot(text: &mut String, vals: &[u32], max: u32, kind: LabelKind, a: &Alphabet) {
    if vals.len() as u64 == u64::from(max) + 1 {
        return; // any label, or none
    }
    let name = |v: u32| -> String {
        let mut s = String::new();
        let n = match kind {
            LabelKind::Object => a.objects.name(v - 1),
            LabelKind::Material => a.materials.name(v - 1),
            LabelKind::Light => a.lights.name(v - 1),
        }
        .unwrap_or("?");
        let _ = write_label(&mut s, kind, n);
        s
    };
    let missing: Vec<u32> = (0..=max).filter(|v| !vals.contains(v)).collect();
    if vals.len() <= missing.len() || missing.contains(&0) {
        let named: Vec<String> = vals.iter().filter(|&&v| v != 0).map(|&v| name(v)).collect();
        match (named.len(), vals.contains(&0)) {
            (1, false) => text.push_str(&named[0]),
            (_, false) => {
                let _ = write!(text, "[{}]", named.concat());
            }
            (_, true) => {
                // Values including "no label" but not all: describe by exclusion.
                let ex: Vec<String> = missing.iter().map(|&v| name(v)).collect();
                let _ = write!(text, "[^{}]", ex.concat());
            }
        }
    } else {
        let ex: Vec<String> = missing.iter().map(|&v| name(v)).collect();
        let _ = write!(text, "[^{}]", ex.concat());
    }
}

/// `C [RTV]* ([L with one of names] | O | B)`: the paths a light select keeps.
fn light_select_regex(names: &[String]) -> Regex {
    let Regex::Concat(mut parts) = universe_regex() else {
        unreachable!("the universe is a concatenation")
    };
    let refs = names
        .iter()
        .map(|n| LabelRef {
            name: n.clone(),
            ns: LabelNs::ObjectOrLight,
            spelling: LabelSpelling::Explicit,
            span: Span::default(),
        })
        .collect();
    let last = Regex::Event(EventPat {
        terms: vec![
            EventTerm {
                types: TypeSet::single(EventType::Light),
                scatters: ScatterSet::ALL,
                labels: vec![LabelClause::AnyOf(refs)],
            },
            EventTerm {
                types: TypeSet(
                    TypeSet::single(EventType::Emissive).0
                        | TypeSet::single(EventType::Background).0,
                ),
                scatters: ScatterSet::ALL,
                labels: vec![],
            },
        ],
        span: Span::default(),
    });
    parts.pop();
    parts.push(last);
    Regex::Concat(parts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::event::EventString;

    fn ev(t: EventType, s: Option<Scatter>, labels: Vec<LabelClause>) -> Regex {
        Regex::Event(EventPat {
            terms: vec![EventTerm {
                types: TypeSet::single(t),
                scatters: s.map_or(ScatterSet::ALL, ScatterSet::single),
                labels,
            }],
            span: Span::default(),
        })
    }

    fn obj(name: &str) -> LabelClause {
        LabelClause::AnyOf(vec![LabelRef {
            name: name.into(),
            ns: LabelNs::ObjectOrLight,
            spelling: LabelSpelling::Plain,
            span: Span::default(),
        }])
    }

    fn spec(name: &str, expr: PathExpr) -> LpeSpec {
        LpeSpec {
            name: name.into(),
            expr,
            lights: None,
        }
    }

    fn crdl(label: Option<&str>) -> PathExpr {
        PathExpr::Path(Regex::Concat(vec![
            ev(EventType::Camera, None, vec![]),
            ev(
                EventType::Reflect,
                Some(Scatter::Diffuse),
                label.map(obj).into_iter().collect(),
            ),
            ev(EventType::Light, None, vec![]),
        ]))
    }

    #[test]
    fn compile_warnings_name_their_expression() {
        let mut a = Alphabet::new();
        EventString::parse("C<RD'floor'><L'key'>", &mut a).unwrap();
        let parse = |name: &str, text: &str| {
            spec(
                name,
                crate::lpe::parse::parse(text, crate::lpe::Dialect::VRay)
                    .unwrap()
                    .expr,
            )
        };
        // Both name the same unknown label at the same column: one warning each.
        let specs = vec![
            parse("first", "C<RD'flor'>L"),
            parse("second", "C<RD'flor'>L"),
            parse("fine", "C<RD'floor'>L"),
        ];
        let c = LpeSet::compile(&specs, &a, &CompileOptions::default()).unwrap();
        let unknown: Vec<&Warning> = c
            .warnings
            .iter()
            .filter(|w| w.message.contains("`flor` is in no label table"))
            .collect();
        assert_eq!(unknown.len(), 2, "{:?}", c.warnings);
        assert_eq!(unknown[0].expression.as_deref(), Some("first"));
        assert_eq!(unknown[1].expression.as_deref(), Some("second"));
        let shown = unknown[1].to_string();
        assert!(
            shown.starts_with("expression `second`: column 5: label `flor`"),
            "{shown}"
        );
        // Every compile warning names its expression (the lint too), none names `fine`.
        for w in &c.warnings {
            assert!(w.expression.is_some(), "{w:?}");
            assert_ne!(w.expression.as_deref(), Some("fine"), "{w:?}");
        }
        let json = serde_json::to_value(unknown[0]).unwrap();
        assert_eq!(json["expression"], "first");
    }

    #[test]
    fn plain_and_boolean_expressions_match() {
        let mut a = Alphabet::new();
        let paths: Vec<EventString> = [
            "C<RD'cube'><L'key'>",
            "C<RD'floor'><L'key'>",
            "C<RG'cube'><L'key'>",
            "C<RD'cube'>B",
        ]
        .iter()
        .map(|p| EventString::parse(p, &mut a).unwrap())
        .collect();
        let specs = vec![
            spec("lighting", crdl(None)),
            spec(
                "minus_cube",
                PathExpr::Diff(Box::new(crdl(None)), Box::new(crdl(Some("cube")))),
            ),
            spec("not_lighting", PathExpr::Not(Box::new(crdl(None)))),
        ];
        let c = LpeSet::compile(&specs, &a, &CompileOptions::default()).unwrap();
        assert!(c.warnings.is_empty(), "{:?}", c.warnings);
        let got: Vec<Vec<bool>> = paths.iter().map(|p| c.set.matches(p.events())).collect();
        assert_eq!(
            got,
            vec![
                vec![true, false, false],
                vec![true, true, false],
                vec![false, false, true],
                vec![false, false, true],
            ]
        );
        // Light select.
        let mut ls = spec("lighting_fill", crdl(None));
        ls.lights = Some(vec!["fill".into()]);
        let c2 = LpeSet::compile(&[ls], &a, &CompileOptions::default()).unwrap();
        // The unknown light warns, and so does the expression that can now match nothing.
        assert_eq!(c2.warnings.len(), 2, "{:?}", c2.warnings);
        assert!(c2.warnings[0].message.contains("no light named `fill`"));
        assert!(
            c2.warnings[1]
                .message
                .contains("can match no complete path")
        );
        assert!(!c2.set.matches(paths[0].events())[0]);
        let ex = c2.set.explain(0, paths[0].events(), &a).unwrap();
        assert!(ex.matches_nothing || ex.excluded_by_light_select, "{ex:?}");
    }

    #[test]
    fn explain_names_the_failing_event() {
        let mut a = Alphabet::new();
        let p = EventString::parse("C<RG'cube'><L'key'>", &mut a).unwrap();
        EventString::parse("C<RD'floor'><L'key'>", &mut a).unwrap();
        let c = LpeSet::compile(
            &[spec("l", crdl(Some("floor")))],
            &a,
            &CompileOptions::default(),
        )
        .unwrap();
        let ex = c.set.explain(0, p.events(), &a).unwrap();
        assert!(!ex.matched);
        assert_eq!(ex.failed_at, Some(1));
        assert_eq!(ex.could_accept, vec!["<RD'floor'>".to_string()]);
        let stats = c.set.dfa_stats();
        assert_eq!(stats.len(), 1);
        assert!(stats[0].states > 3);
    }

    #[test]
    fn more_than_255_labels_use_two_byte_slots() {
        let mut a = Alphabet::new();
        for i in 0..1000 {
            a.objects.intern(&format!("o{i}"));
        }
        let mut paths = Vec::new();
        for i in [0, 254, 255, 256, 511, 999] {
            paths.push(EventString::parse(&format!("C<RD'o{i}'>L"), &mut a).unwrap());
        }
        assert_eq!(Encoding::new(&a).a_width, 2);
        let specs: Vec<LpeSpec> = [0, 255, 256, 999]
            .iter()
            .map(|i| spec(&format!("o{i}"), crdl(Some(&format!("o{i}")))))
            .collect();
        let c = LpeSet::compile(&specs, &a, &CompileOptions::default()).unwrap();
        let m: Vec<Vec<bool>> = paths.iter().map(|p| c.set.matches(p.events())).collect();
        assert_eq!(m[0], vec![true, false, false, false]);
        assert_eq!(m[1], vec![false, false, false, false]);
        assert_eq!(m[2], vec![false, true, false, false]);
        assert_eq!(m[3], vec![false, false, true, false]);
        assert_eq!(m[4], vec![false, false, false, false]);
        assert_eq!(m[5], vec![false, false, false, true]);
    }
}

#[cfg(test)]
mod limit_tests {
    use super::*;
    use crate::event::EventString;
    use crate::lpe::parse::parse;

    fn labelled_alphabet(n: usize) -> Alphabet {
        let mut a = Alphabet::new();
        for i in 0..n {
            a.objects.intern(&format!("i{i}"));
        }
        a.lights.intern("key");
        a
    }

    pub(super) fn spec(text: &str) -> LpeSpec {
        LpeSpec {
            name: text.into(),
            expr: parse(text, crate::lpe::Dialect::VRay).unwrap().expr,
            lights: None,
        }
    }

    /// `C.*'i'.*L` for many labels blows up when determinised together; the set falls back
    /// to smaller groups and still gives every expression's exact answer.
    #[test]
    fn size_limit_falls_back_to_smaller_groups() {
        let a = labelled_alphabet(12);
        let specs: Vec<LpeSpec> = (0..12).map(|i| spec(&format!("C.*'i{i}'.*L"))).collect();
        let opts = CompileOptions {
            group_size_limit: 64 << 10,
            ..CompileOptions::default()
        };
        let c = LpeSet::compile(&specs, &a, &opts).unwrap();
        assert!(c.set.groups.len() > 1, "expected a split, got one DFA");
        let mut a2 = a.clone();
        let path = EventString::parse("C<RD'i3'><RD'i7'><RG><L'key'>", &mut a2).unwrap();
        let got = c.set.matches(path.events());
        let want: Vec<bool> = (0..12).map(|i| i == 3 || i == 7).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn a_single_expression_over_the_limit_is_an_error_naming_it() {
        let a = labelled_alphabet(2);
        let opts = CompileOptions {
            single_size_limit: 16 << 10,
            group_size_limit: 16 << 10,
            ..CompileOptions::default()
        };
        let err = LpeSet::compile(&[spec("C.*'i0'.{20}L")], &a, &opts).unwrap_err();
        assert!(matches!(err, CompileError::TooLarge { .. }), "{err}");
        assert!(err.to_string().contains("C.*'i0'.{20}L"), "{err}");
    }

    /// Nested counts of optional items make a small NFA but a slow subset construction
    /// (`{64}{64}` took 45 s): refused at once by the work estimate, while fixed counts and
    /// counts after `.*` of the same length still compile.
    #[test]
    fn nested_optional_counts_are_refused_at_once() {
        let a = labelled_alphabet(2);
        for e in [
            "C((.?){64}){64}L",
            "C((.?){128}){128}L",
            "C((.?){256}){256}L",
        ] {
            let err = LpeSet::compile(&[spec(e)], &a, &CompileOptions::default()).unwrap_err();
            assert!(matches!(err, CompileError::TooLarge { .. }), "{err}");
            assert!(err.to_string().contains(e), "{err}");
            // Refused by the estimate, before any NFA or DFA is built (not timed: the
            // estimate is what makes it immediate).
            assert!(
                err.to_string().contains("determinising it would take"),
                "{err}"
            );
        }
        for e in [
            "C((.?)*){64}L",
            "C.*<RD>{100}L",
            "C(.?){64}L",
            "C<RD>{0,256}L",
        ] {
            LpeSet::compile(&[spec(e)], &a, &CompileOptions::default())
                .unwrap_or_else(|err| panic!("{e}: {err}"));
        }
    }

    #[test]
    fn huge_nested_repetitions_hit_the_nfa_limit() {
        let a = labelled_alphabet(1);
        let err = LpeSet::compile(
            &[spec("C((((.{256}){256}){256}){256})L")],
            &a,
            &CompileOptions::default(),
        )
        .unwrap_err();
        assert!(matches!(err, CompileError::TooLarge { .. }), "{err}");
    }
}

#[cfg(test)]
mod grouping_tests {
    use super::limit_tests::spec;
    use super::*;
    use crate::event::EventString;

    /// A mix like the random sets that made compile time superlinear: labels, counts, sets,
    /// `.*` and the boolean operations (`tools/random_lpes.py` writes such files).
    const EXPRS: &[&str] = &[
        "C<RD'i0'>L",
        "C<RD'i1'>.*L",
        "C.*'i2'.*L",
        "C.*'i3'.*L",
        "C.*'i4'.*[LB]",
        "C<RG>{2}L",
        "C[<RD> <TS>]+B",
        "C.{3}L",
        "C.*<RD'i0'>.{2}L",
        "(C.*L)-(C<RD'i1'>.*L)",
        "(C.*'i0'.*L)&(C.*'i3'.*L)",
        "^(C<RD>.*L)",
        "(C.*B)|(C<RG'i1'>L)",
        "C<RD'i5'>?<TS'i2'>*L",
        "C.*'i1'{2}.*L",
        "(C.*L)&^(C.*'i2'.*L)",
        "C.[^'i0' 'i1']+L",
        "C<.G>.*<RD'i3'>B",
        "C<RD>*<RG>*L",
        "C.'i4'.*L",
        "C.*<TS>.*<TS>.*L",
        "C<RD'i0'>{1,3}[LB]",
        "C.*<RG'i1'>{2}L",
        "C<R>.<T>.L",
        "C.?.?.?B",
        "C.*'i5'L",
        "C.*'i2'.'i3'L",
        "C<RD'i2'><RD'i3'>L",
        "C<RG'i4'>B",
        "C<TS'i5'>+<L'key'>",
    ];

    fn setup() -> (Alphabet, Vec<EventString>) {
        let mut a = Alphabet::new();
        for i in 0..6 {
            a.objects.intern(&format!("i{i}"));
        }
        a.lights.intern("key");
        let middles = [
            "<RD'i0'>", "<RG'i1'>", "<TS'i2'>", "<RD'i3'>", "<RG'i4'>", "<TD'i5'>",
        ];
        // Every path of up to four scattering events over `middles`, ending in L or B.
        let mut bodies = vec![String::new()];
        let mut all = bodies.clone();
        for _ in 0..4 {
            bodies = bodies
                .iter()
                .flat_map(|b| middles.iter().map(move |m| format!("{b}{m}")))
                .collect();
            all.extend(bodies.iter().cloned());
        }
        let paths = all
            .iter()
            .flat_map(|b| [format!("C{b}<L'key'>"), format!("C{b}B")])
            .map(|p| EventString::parse(&p, &mut a).unwrap())
            .collect();
        (a, paths)
    }

    /// All expressions in one set give every expression's answer alone, on every path of
    /// up to four events, and the set does share DFAs between leaves.
    #[test]
    fn one_set_agrees_with_one_by_one() {
        let (a, paths) = setup();
        let specs: Vec<LpeSpec> = EXPRS.iter().map(|e| spec(e)).collect();
        let opts = CompileOptions::default();
        let set = LpeSet::compile(&specs, &a, &opts).unwrap().set;
        let singles: Vec<LpeSet> = specs
            .iter()
            .map(|s| {
                LpeSet::compile(std::slice::from_ref(s), &a, &opts)
                    .unwrap()
                    .set
            })
            .collect();
        assert!(
            set.groups.len() < set.pattern_count() && set.groups.iter().any(|g| g.leaves.len() > 2),
            "expected shared DFAs: {} DFAs for {} leaves",
            set.groups.len(),
            set.pattern_count()
        );
        let mut in_group = vec![0; set.pattern_count()];
        for g in &set.groups {
            for &l in &g.leaves {
                in_group[l] += 1;
            }
        }
        assert!(in_group.iter().all(|&n| n == 1), "{in_group:?}");
        let mut matched = vec![0usize; specs.len()];
        for p in &paths {
            let bits = set.matches(p.events());
            for (i, single) in singles.iter().enumerate() {
                assert_eq!(
                    bits[i],
                    single.matches(p.events())[0],
                    "{} on {}",
                    EXPRS[i],
                    p.display(&a)
                );
                matched[i] += usize::from(bits[i]);
            }
        }
        // The paths exercise the expressions: most match something, none matches all.
        assert!(matched.iter().filter(|&&n| n > 0).count() > EXPRS.len() * 3 / 4);
        assert!(matched.iter().all(|&n| n < paths.len()), "{matched:?}");
    }

    /// The plan of a merge has exactly the states of the DFA determinised from the union.
    #[test]
    fn a_plan_counts_the_states_of_the_union() {
        let (a, _) = setup();
        let opts = CompileOptions::default();
        let mut low = Lowerer::new(&a);
        let hirs: Vec<Hir> = EXPRS
            .iter()
            .filter_map(|e| match spec(e).expr {
                PathExpr::Path(r) => Some(low.lower_path(&r).unwrap()),
                _ => None,
            })
            .collect();
        let plan_of = |i: usize| {
            let dfa = build_dfa(&[&hirs[i]], opts.single_size_limit, &opts)
                .ok()
                .unwrap();
            let start = anchored_start(&dfa);
            Plan::of_dfa(i, &dfa, start, 0)
        };
        let big = CompileOptions {
            group_size_limit: 64 << 20,
            ..CompileOptions::default()
        };
        for w in [2, 3, 5] {
            for first in (0..hirs.len()).step_by(w) {
                let ids: Vec<usize> = (first..(first + w).min(hirs.len())).collect();
                let mut plan = plan_of(ids[0]);
                for &i in &ids[1..] {
                    plan = Plan::merge_unbounded(&plan, &plan_of(i), &big);
                }
                let refs: Vec<&Hir> = ids.iter().map(|&i| &hirs[i]).collect();
                let dfa = build_dfa(&refs, big.group_size_limit, &big).ok().unwrap();
                let states = reachable_states(&dfa, anchored_start(&dfa)).len();
                assert_eq!(plan.states(), states, "leaves {ids:?}");
                assert!(Plan::bytes(states, plan.classes) >= dfa.memory_usage() / 2);
            }
        }
    }

    /// Leaves that interleave (`C.*'i'.*L`) grow multiplicatively together and are kept in
    /// several DFAs at the default limits; the answers stay exact.
    #[test]
    fn interleaving_leaves_stay_apart() {
        let (a, paths) = setup();
        let texts: Vec<String> = (0..6).map(|i| format!("C.*'i{i}'.*L")).collect();
        let specs: Vec<LpeSpec> = texts.iter().map(|e| spec(e)).collect();
        let set = LpeSet::compile(&specs, &a, &CompileOptions::default())
            .unwrap()
            .set;
        assert!(set.groups.len() > 1, "one DFA for {texts:?}");
        for p in &paths {
            let bits = set.matches(p.events());
            let text = p.display(&a).to_string();
            for (i, t) in texts.iter().enumerate() {
                assert_eq!(
                    bits[i],
                    text.contains(&format!("'i{i}'")) && text.ends_with("L'key'>"),
                    "{t} on {text}"
                );
            }
        }
    }
}
