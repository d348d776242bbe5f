//! Proptest strategies shared by the LPE test files: label alphabets, valid complete paths,
//! random expression ASTs, light selects, and a sampler that draws paths an expression is
//! likely to match (so differential tests see matches, not only rejections).
//!
//! Use from a test file with `mod common;` (everything here may be unused by some file).
#![allow(dead_code)]

use std::fmt;
use std::sync::{Arc, LazyLock};

use pathlog::event::{
    Alphabet, Event, EventString, EventType, LabelTable, LightId, MaterialId, ObjectId, Scatter,
    is_valid_kind,
};
use pathlog::lpe::ast::{
    self, Dialect, EventPat, EventTerm, LabelClause, LabelNs, LabelRef, LabelSpelling, PathExpr,
    Regex, ScatterSet, Span, TypeSet,
};
use proptest::prelude::*;
use proptest::sample::select;

// ---------------------------------------------------------------------------------------
// Alphabets

/// A named alphabet. `Debug` prints only the name (the big one has 900 labels).
#[derive(Clone)]
pub struct Alpha {
    pub name: &'static str,
    pub alphabet: Arc<Alphabet>,
}

impl fmt::Debug for Alpha {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Alpha({})", self.name)
    }
}

impl std::ops::Deref for Alpha {
    type Target = Alphabet;
    fn deref(&self) -> &Alphabet {
        &self.alphabet
    }
}

fn alphabet(objects: &[String], materials: &[String], lights: &[String]) -> Alphabet {
    Alphabet {
        objects: LabelTable::from_names(objects.iter().cloned()),
        materials: LabelTable::from_names(materials.iter().cloned()),
        lights: LabelTable::from_names(lights.iter().cloned()),
    }
}

fn strings(xs: &[&str]) -> Vec<String> {
    xs.iter().map(|s| s.to_string()).collect()
}

/// Objects {a, b, mx, key}, materials {red, white, coat, x, a}, lights {key, fill}.
///
/// Names are shared across tables on purpose (object `key` / light `key`, object `a` /
/// material `a`, object `mx` / material `x`) so that namespace mix-ups show.
pub static SMALL: LazyLock<Alpha> = LazyLock::new(|| Alpha {
    name: "small",
    alphabet: Arc::new(alphabet(
        &strings(&["a", "b", "mx", "key"]),
        &strings(&["red", "white", "coat", "x", "a"]),
        &strings(&["key", "fill"]),
    )),
});

/// The small alphabet's first names, then 300 labels of each kind (ids up to 299, so the
/// DFA encoding needs two bytes per label slot): objects `o4..o299`, materials
/// `mat5..mat299`, lights `l2..l299`.
pub static BIG: LazyLock<Alpha> = LazyLock::new(|| {
    let mut objects = strings(&["a", "b", "mx", "key"]);
    objects.extend((4..300).map(|i| format!("o{i}")));
    let mut materials = strings(&["red", "white", "coat", "x", "a"]);
    materials.extend((5..300).map(|i| format!("mat{i}")));
    let mut lights = strings(&["key", "fill"]);
    lights.extend((2..300).map(|i| format!("l{i}")));
    Alpha {
        name: "big",
        alphabet: Arc::new(alphabet(&objects, &materials, &lights)),
    }
});

/// Just at the one/two-byte boundary of the DFA encoding (which stores `id + 1`): 255
/// objects (`o4..o254`: one byte), 256 materials (`mat5..mat255`: two bytes), 3 lights.
pub static EDGE: LazyLock<Alpha> = LazyLock::new(|| {
    let mut objects = strings(&["a", "b", "mx", "key"]);
    objects.extend((4..255).map(|i| format!("o{i}")));
    let mut materials = strings(&["red", "white", "coat", "x", "a"]);
    materials.extend((5..256).map(|i| format!("mat{i}")));
    Alpha {
        name: "edge",
        alphabet: Arc::new(alphabet(
            &objects,
            &materials,
            &strings(&["key", "fill", "l2"]),
        )),
    }
});

/// Objects {a, mx}, no materials, no lights: label slots of width zero.
pub static TINY: LazyLock<Alpha> = LazyLock::new(|| Alpha {
    name: "tiny",
    alphabet: Arc::new(alphabet(&strings(&["a", "mx"]), &[], &[])),
});

/// One of the alphabets above (mostly the small one).
pub fn arb_alphabet() -> impl Strategy<Value = Alpha> {
    prop_oneof![
        6 => Just(SMALL.clone()),
        3 => Just(BIG.clone()),
        1 => Just(EDGE.clone()),
        1 => Just(TINY.clone()),
    ]
}

/// Label names expressions use: present in the small alphabet (in one or several tables),
/// present only in the big one, and absent everywhere.
pub const LABEL_POOL: &[&str] = &[
    "a", "b", "mx", "key", "red", "white", "coat", "x", "fill", // small
    "o127", "o254", "o255", "o256", "o299", "mat128", "mat255", "mat256", "l2", "l255",
    "l299", // big (or edge) only
    "zz", "m", "?", // nowhere ("?" is what Alphabet::object_name shows for a bad id)
];

/// Light names a light select may hold.
pub const LIGHT_POOL: &[&str] = &["key", "fill", "l2", "l255", "l299", "nolight"];

// ---------------------------------------------------------------------------------------
// Paths

/// A generated path; `Debug` shows it in path notation.
#[derive(Clone, PartialEq, Eq)]
pub struct TestPath {
    pub events: Vec<Event>,
    pub text: String,
}

impl TestPath {
    pub fn new(events: Vec<Event>, a: &Alphabet) -> TestPath {
        let text = EventString(events.clone()).display(a).to_string();
        TestPath { events, text }
    }
}

impl fmt::Debug for TestPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)
    }
}

/// Ids that matter for an n-label table: the first few, and both sides of byte boundaries.
fn hot_ids(n: usize) -> Vec<u32> {
    [0u32, 1, 2, 3, 4, 126, 127, 128, 254, 255, 256, 298, 299]
        .into_iter()
        .filter(|&i| (i as usize) < n)
        .collect()
}

/// An optional label id of a table with `n` labels (always `None` when it is empty).
fn arb_opt_id(n: usize, p_some: f64) -> BoxedStrategy<Option<u32>> {
    if n == 0 {
        return Just(None).boxed();
    }
    let id = prop_oneof![3 => select(hot_ids(n)), 1 => 0..n as u32];
    proptest::option::weighted(p_some, id).boxed()
}

/// The valid (type, scattering) pairs of scattering events.
pub fn scattering_kinds() -> Vec<(EventType, Scatter)> {
    let mut v = Vec::new();
    for ty in [EventType::Reflect, EventType::Transmit, EventType::Volume] {
        for s in Scatter::ALL {
            if is_valid_kind(ty, s) {
                v.push((ty, s));
            }
        }
    }
    v
}

/// Optional object, material and lobe labels (a lobe only with a material).
fn arb_surface_labels(
    a: &Alphabet,
) -> impl Strategy<Value = (Option<u32>, Option<u32>, Option<u32>)> + use<> {
    (
        arb_opt_id(a.objects.len(), 0.6),
        arb_opt_id(a.materials.len(), 0.5),
        arb_opt_id(a.materials.len(), 0.25),
    )
        .prop_map(|(o, m, l)| (o, m, if m.is_some() { l } else { None }))
}

fn labelled(
    ty: EventType,
    s: Scatter,
    (o, m, l): (Option<u32>, Option<u32>, Option<u32>),
) -> Event {
    Event {
        object: o.map(ObjectId),
        material: m.map(MaterialId),
        lobe: l.map(MaterialId),
        ..Event::new(ty, s)
    }
}

/// A scattering event (R, T, V) with a valid scattering type and optional labels.
pub fn arb_scattering_event(a: &Alphabet) -> impl Strategy<Value = Event> + use<> {
    (select(scattering_kinds()), arb_surface_labels(a))
        .prop_map(|((ty, s), labels)| labelled(ty, s, labels))
}

/// A terminator: L (with a light name or none), O (with optional labels) or B.
pub fn arb_terminator(a: &Alphabet) -> impl Strategy<Value = Event> + use<> {
    prop_oneof![
        3 => arb_opt_id(a.lights.len(), 0.8).prop_map(|l| Event::light(l.map(LightId))),
        1 => arb_surface_labels(a).prop_map(|ls| labelled(EventType::Emissive, Scatter::None, ls)),
        1 => Just(Event::background()),
    ]
}

/// A valid complete path: C, 0..=6 scattering events, a terminator.
pub fn arb_path(alpha: &Alpha) -> impl Strategy<Value = TestPath> + use<> {
    let a = alpha.alphabet.clone();
    (
        proptest::collection::vec(arb_scattering_event(&a), 0..=6),
        arb_terminator(&a),
    )
        .prop_map(move |(mid, term)| {
            let mut ev = vec![Event::camera()];
            ev.extend(mid);
            ev.push(term);
            debug_assert!(EventString(ev.clone()).validate().is_ok());
            TestPath::new(ev, &a)
        })
}

/// `len` random valid paths over `alpha`.
pub fn arb_paths(
    alpha: &Alpha,
    len: std::ops::RangeInclusive<usize>,
) -> impl Strategy<Value = Vec<TestPath>> + use<> {
    proptest::collection::vec(arb_path(alpha), len)
}

// ---------------------------------------------------------------------------------------
// Expressions

/// What kind of AST to generate.
#[derive(Debug, Clone, Copy)]
pub struct AstConfig {
    /// Only trees the V-Ray printer writes in a form the parser can read back to a tree
    /// that prints identically: no empty sets or patterns, no `Any` namespace (V-Ray prints
    /// it as a plain `'x'`, which reads back as an object or `m`-prefixed material label),
    /// no labels on a pure-`C` term, nested concatenations/alternations/unions/
    /// intersections flattened.
    pub printable: bool,
    /// Favour the types of the middle of a path (`R`, `T`, `V`, `.`) so that path-shaped
    /// expressions match generated paths often. Set internally for the middle part of
    /// [`arb_path_shaped`].
    pub middle: bool,
}

impl AstConfig {
    pub const DIRECT: AstConfig = AstConfig {
        printable: false,
        middle: false,
    };
    pub const PRINTABLE: AstConfig = AstConfig {
        printable: true,
        middle: false,
    };
}

fn types_of(s: &str) -> TypeSet {
    let mut t = TypeSet::EMPTY;
    for c in s.chars() {
        t.insert(EventType::from_char(c).expect("type letter"));
    }
    t
}

fn arb_types(cfg: AstConfig) -> BoxedStrategy<TypeSet> {
    let lo = if cfg.printable { 1u8 } else { 0u8 };
    if cfg.middle {
        return prop_oneof![
            6 => select(vec!["R", "T", "V"]).prop_map(types_of),
            4 => Just(TypeSet::ALL),
            2 => select(vec!["RT", "RTV", "TV"]).prop_map(types_of),
            1 => (lo..=TypeSet::ALL.0).prop_map(TypeSet),
        ]
        .boxed();
    }
    prop_oneof![
        4 => select(vec!["C", "R", "T", "V", "L", "O", "B"]).prop_map(types_of),
        3 => Just(TypeSet::ALL),
        1 => select(vec!["RT", "RTV", "LOB", "OB", "LO", "RL"]).prop_map(types_of),
        2 => (lo..=TypeSet::ALL.0).prop_map(TypeSet),
    ]
    .boxed()
}

fn arb_scatters(cfg: AstConfig) -> BoxedStrategy<ScatterSet> {
    let lo = if cfg.printable { 1u8 } else { 0u8 };
    let singles = if cfg.middle {
        Scatter::WRITTEN.to_vec()
    } else {
        Scatter::ALL.to_vec()
    };
    prop_oneof![
        5 => Just(ScatterSet::ALL),
        4 => select(singles).prop_map(ScatterSet::single),
        1 => (lo..=ScatterSet::ALL.0).prop_map(ScatterSet),
    ]
    .boxed()
}

fn arb_label_ref(cfg: AstConfig) -> BoxedStrategy<LabelRef> {
    let ns = if cfg.printable {
        select(vec![LabelNs::ObjectOrLight, LabelNs::Material]).boxed()
    } else {
        select(vec![
            LabelNs::ObjectOrLight,
            LabelNs::Material,
            LabelNs::Any,
        ])
        .boxed()
    };
    (select(LABEL_POOL.to_vec()), ns)
        .prop_map(|(name, ns)| LabelRef {
            name: name.to_string(),
            ns,
            spelling: match ns {
                LabelNs::Material => LabelSpelling::Explicit,
                _ => LabelSpelling::Plain,
            },
            span: Span::default(),
        })
        .boxed()
}

fn arb_clause(cfg: AstConfig) -> BoxedStrategy<LabelClause> {
    let lo = if cfg.printable { 1 } else { 0 };
    let refs = || {
        prop_oneof![
            8 => proptest::collection::vec(arb_label_ref(cfg), 1..=1),
            3 => proptest::collection::vec(arb_label_ref(cfg), 2..=3),
            1 => proptest::collection::vec(arb_label_ref(cfg), lo..=1),
        ]
    };
    prop_oneof![
        3 => refs().prop_map(LabelClause::AnyOf),
        2 => refs().prop_map(LabelClause::NoneOf),
    ]
    .boxed()
}

/// One term: type set × scattering set × 0..=2 label clauses.
pub fn arb_term(cfg: AstConfig) -> BoxedStrategy<EventTerm> {
    let labels = prop_oneof![
        5 => Just(Vec::new()),
        2 => proptest::collection::vec(arb_clause(cfg), 1..=1),
        1 => proptest::collection::vec(arb_clause(cfg), 2..=2),
    ];
    (arb_types(cfg), arb_scatters(cfg), labels)
        .prop_map(move |(types, scatters, mut labels)| {
            if cfg.printable && types == TypeSet::single(EventType::Camera) {
                labels.clear();
            }
            EventTerm {
                types,
                scatters,
                labels,
            }
        })
        .boxed()
}

/// An atom: 1..=3 terms (0 terms, matching nothing, occasionally when not printable).
pub fn arb_event_pat(cfg: AstConfig) -> BoxedStrategy<EventPat> {
    let lo = if cfg.printable { 1 } else { 0 };
    prop_oneof![
        24 => proptest::collection::vec(arb_term(cfg), 1..=1),
        8 => proptest::collection::vec(arb_term(cfg), 2..=3),
        1 => proptest::collection::vec(arb_term(cfg), lo..=1),
    ]
    .prop_map(|terms| EventPat {
        terms,
        span: Span::default(),
    })
    .boxed()
}

/// `(min, max)` with `min ≤ max < 4`, or `max` unbounded.
fn arb_bounds() -> impl Strategy<Value = (u32, Option<u32>)> {
    prop_oneof![
        2 => Just((0, None)),
        1 => Just((1, None)),
        1 => Just((0, Some(1))),
        2 => (0u32..4, proptest::option::of(0u32..4)).prop_map(|(a, b)| match b {
            Some(b) => (a.min(b), Some(a.max(b))),
            None => (a, None),
        }),
    ]
}

/// A regular expression over events of depth ≤ `depth`.
pub fn arb_regex_depth(cfg: AstConfig, depth: u32) -> BoxedStrategy<Regex> {
    let leaf = arb_event_pat(cfg).prop_map(Regex::Event);
    leaf.prop_recursive(depth, 24, 4, |inner| {
        prop_oneof![
            3 => proptest::collection::vec(inner.clone(), 2..=4).prop_map(Regex::Concat),
            2 => proptest::collection::vec(inner.clone(), 2..=3).prop_map(Regex::Alt),
            2 => (inner, arb_bounds()).prop_map(|(r, (min, max))| Regex::Repeat {
                inner: Box::new(r),
                min,
                max,
                span: Span::default(),
            }),
        ]
    })
    .prop_map(move |r| if cfg.printable { normalize_regex(r) } else { r })
    .boxed()
}

/// A regular expression of depth ≤ 4.
pub fn arb_regex(cfg: AstConfig) -> BoxedStrategy<Regex> {
    arb_regex_depth(cfg, 4)
}

fn one_term(types: TypeSet, scatters: ScatterSet, labels: Vec<LabelClause>) -> Regex {
    Regex::Event(EventPat {
        terms: vec![EventTerm {
            types,
            scatters,
            labels,
        }],
        span: Span::default(),
    })
}

/// A path-shaped regex, `C middle terminator`, so that generated paths match often.
pub fn arb_path_shaped(cfg: AstConfig) -> BoxedStrategy<Regex> {
    let camera = prop_oneof![
        3 => Just(one_term(types_of("C"), ScatterSet::ALL, vec![])),
        1 => Just(one_term(TypeSet::ALL, ScatterSet::ALL, vec![])),
    ];
    let any_star = Regex::Repeat {
        inner: Box::new(one_term(TypeSet::ALL, ScatterSet::ALL, vec![])),
        min: 0,
        max: None,
        span: Span::default(),
    };
    let middle = prop_oneof![
        3 => arb_regex_depth(AstConfig { middle: true, ..cfg }, 3),
        1 => Just(any_star),
    ];
    let term_types = select(vec!["L", "O", "B", "LOB", "OB"]).prop_map(types_of);
    let labels = prop_oneof![
        3 => Just(Vec::new()),
        1 => proptest::collection::vec(arb_clause(cfg), 1..=1),
    ];
    let terminator = (term_types, labels).prop_map(|(t, l)| one_term(t, ScatterSet::ALL, l));
    (camera, middle, terminator)
        .prop_map(move |(c, m, t)| {
            let r = Regex::Concat(vec![c, m, t]);
            if cfg.printable { normalize_regex(r) } else { r }
        })
        .boxed()
}

/// A leaf of a boolean tree: mostly a path-shaped regex, sometimes an arbitrary one.
pub fn arb_leaf_regex(cfg: AstConfig) -> BoxedStrategy<Regex> {
    prop_oneof![
        1 => arb_regex(cfg),
        4 => arb_path_shaped(cfg),
    ]
    .boxed()
}

/// A whole-path expression: a plain regex (about 40%) or boolean operations (depth ≤ 3)
/// over regex leaves.
pub fn arb_path_expr(cfg: AstConfig) -> BoxedStrategy<PathExpr> {
    let leaf = arb_leaf_regex(cfg).prop_map(PathExpr::Path);
    let tree = leaf.clone().prop_recursive(3, 8, 3, |inner| {
        prop_oneof![
            2 => proptest::collection::vec(inner.clone(), 2..=3).prop_map(PathExpr::Union),
            2 => proptest::collection::vec(inner.clone(), 2..=3).prop_map(PathExpr::Inter),
            2 => (inner.clone(), inner.clone())
                .prop_map(|(a, b)| PathExpr::Diff(Box::new(a), Box::new(b))),
            2 => inner.prop_map(|a| PathExpr::Not(Box::new(a))),
        ]
    });
    prop_oneof![2 => leaf, 3 => tree]
        .prop_map(move |e| {
            if cfg.printable {
                normalize_path_expr(e)
            } else {
                e
            }
        })
        .boxed()
}

/// Flattens nested concatenations and alternations (their grouping is not observable, and
/// a parser may or may not keep it), recursively.
pub fn normalize_regex(r: Regex) -> Regex {
    match r {
        Regex::Event(p) => Regex::Event(p),
        Regex::Concat(xs) => {
            let mut out = Vec::new();
            for x in xs {
                match normalize_regex(x) {
                    Regex::Concat(ys) => out.extend(ys),
                    y => out.push(y),
                }
            }
            if out.len() == 1 {
                out.pop().expect("one")
            } else {
                Regex::Concat(out)
            }
        }
        Regex::Alt(xs) => {
            let mut out = Vec::new();
            for x in xs {
                match normalize_regex(x) {
                    Regex::Alt(ys) => out.extend(ys),
                    y => out.push(y),
                }
            }
            if out.len() == 1 {
                out.pop().expect("one")
            } else {
                Regex::Alt(out)
            }
        }
        Regex::Repeat {
            inner,
            min,
            max,
            span,
        } => Regex::Repeat {
            inner: Box::new(normalize_regex(*inner)),
            min,
            max,
            span,
        },
    }
}

/// Flattens nested unions and intersections, recursively; normalizes the regexes.
pub fn normalize_path_expr(e: PathExpr) -> PathExpr {
    match e {
        PathExpr::Path(r) => PathExpr::Path(normalize_regex(r)),
        PathExpr::Union(xs) => {
            let mut out = Vec::new();
            for x in xs {
                match normalize_path_expr(x) {
                    PathExpr::Union(ys) => out.extend(ys),
                    y => out.push(y),
                }
            }
            PathExpr::Union(out)
        }
        PathExpr::Inter(xs) => {
            let mut out = Vec::new();
            for x in xs {
                match normalize_path_expr(x) {
                    PathExpr::Inter(ys) => out.extend(ys),
                    y => out.push(y),
                }
            }
            PathExpr::Inter(out)
        }
        PathExpr::Diff(a, b) => PathExpr::Diff(
            Box::new(normalize_path_expr(*a)),
            Box::new(normalize_path_expr(*b)),
        ),
        PathExpr::Not(a) => PathExpr::Not(Box::new(normalize_path_expr(*a))),
    }
}

/// An expression whose `Debug` is its text (OSL-dialect printing, which is unambiguous
/// for every namespace: `o'x'` object/light, `m'x'` material, `'x'` any label).
#[derive(Clone, PartialEq, Eq)]
pub struct Expr(pub PathExpr);

impl fmt::Debug for Expr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "`{}`", ast::print(&self.0, Dialect::Osl))
    }
}

pub fn arb_expr(cfg: AstConfig) -> impl Strategy<Value = Expr> {
    arb_path_expr(cfg).prop_map(Expr)
}

/// A light select: none, the empty set (all lights), or 1..=3 names (some maybe unknown).
pub fn arb_lights() -> impl Strategy<Value = Option<Vec<String>>> {
    prop_oneof![
        1 => Just(None),
        1 => Just(Some(Vec::new())),
        4 => proptest::sample::subsequence(LIGHT_POOL.to_vec(), 1..=3)
            .prop_map(|v| Some(v.into_iter().map(String::from).collect())),
    ]
}

/// The regex leaves of a boolean tree.
pub fn leaves(e: &PathExpr) -> Vec<&Regex> {
    let mut out = Vec::new();
    fn go<'a>(e: &'a PathExpr, out: &mut Vec<&'a Regex>) {
        match e {
            PathExpr::Path(r) => out.push(r),
            PathExpr::Union(xs) | PathExpr::Inter(xs) => xs.iter().for_each(|x| go(x, out)),
            PathExpr::Diff(a, b) => {
                go(a, out);
                go(b, out);
            }
            PathExpr::Not(a) => go(a, out),
        }
    }
    go(e, &mut out);
    out
}

// ---------------------------------------------------------------------------------------
// Sampling paths from a regex

/// SplitMix64: a tiny deterministic generator for the sampler.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    pub fn chance(&mut self, p: f64) -> bool {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
}

/// Draws an event sequence from `r`'s language (approximately: label constraints are
/// satisfied greedily) and keeps it if it is a valid complete path. Used to add paths that
/// an expression is likely to match; whether it does is for the matchers to decide.
pub fn sample_path(r: &Regex, a: &Alphabet, seed: u64) -> Option<Vec<Event>> {
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    if !sample(r, a, &mut rng, &mut out) {
        return None;
    }
    let s = EventString(out);
    s.validate().ok()?;
    Some(s.0)
}

fn sample(r: &Regex, a: &Alphabet, rng: &mut Rng, out: &mut Vec<Event>) -> bool {
    if out.len() > 10 {
        return false;
    }
    match r {
        Regex::Event(p) => {
            if p.terms.is_empty() {
                return false;
            }
            let t = &p.terms[rng.below(p.terms.len())];
            match sample_event(t, a, rng, out.is_empty()) {
                Some(e) => {
                    out.push(e);
                    true
                }
                None => false,
            }
        }
        Regex::Concat(xs) => xs.iter().all(|x| sample(x, a, rng, out)),
        Regex::Alt(xs) => sample(&xs[rng.below(xs.len())], a, rng, out),
        Regex::Repeat {
            inner, min, max, ..
        } => {
            let hi = max.unwrap_or(min + 2).min(min + 2);
            if hi < *min {
                return false;
            }
            let k = min + rng.below((hi - min + 1) as usize) as u32;
            (0..k).all(|_| sample(inner, a, rng, out))
        }
    }
}

fn random_id(rng: &mut Rng, n: usize) -> Option<u32> {
    (n > 0 && rng.chance(0.5)).then(|| {
        let hot = hot_ids(n);
        if rng.chance(0.7) {
            hot[rng.below(hot.len())]
        } else {
            rng.below(n) as u32
        }
    })
}

/// One event matching the type and scattering of `t` (labels best effort). The camera is
/// preferred first and avoided elsewhere, so that more samples are valid paths.
fn sample_event(t: &EventTerm, a: &Alphabet, rng: &mut Rng, first: bool) -> Option<Event> {
    let mut kinds: Vec<(EventType, Scatter)> = EventType::ALL
        .into_iter()
        .flat_map(|ty| Scatter::ALL.into_iter().map(move |s| (ty, s)))
        .filter(|&(ty, s)| is_valid_kind(ty, s) && t.types.contains(ty) && t.scatters.contains(s))
        .collect();
    let camera = kinds.iter().any(|k| k.0 == EventType::Camera);
    if first && camera && rng.chance(0.9) {
        kinds.retain(|k| k.0 == EventType::Camera);
    } else if !first && kinds.len() > 1 {
        kinds.retain(|k| k.0 != EventType::Camera);
    }
    if kinds.is_empty() {
        return None;
    }
    let (ty, s) = kinds[rng.below(kinds.len())];
    let mut e = Event::new(ty, s);
    if ty.carries_object_labels() {
        e.object = random_id(rng, a.objects.len()).map(ObjectId);
        e.material = random_id(rng, a.materials.len()).map(MaterialId);
        if e.material.is_some() && rng.chance(0.3) {
            e.lobe = random_id(rng, a.materials.len()).map(MaterialId);
        }
    } else if ty == EventType::Light {
        e.light = random_id(rng, a.lights.len()).map(LightId);
    }
    for c in &t.labels {
        match c {
            LabelClause::AnyOf(refs) => {
                if refs.is_empty() {
                    return None;
                }
                set_label(&mut e, &refs[rng.below(refs.len())], a, rng)?;
            }
            LabelClause::NoneOf(refs) => {
                for r in refs {
                    clear_label(&mut e, r, a);
                }
            }
        }
    }
    e.validate().ok()?;
    Some(e)
}

/// Gives `e` the label `r` names, in a slot its namespace allows.
fn set_label(e: &mut Event, r: &LabelRef, a: &Alphabet, rng: &mut Rng) -> Option<()> {
    let object = a
        .objects
        .get(&r.name)
        .filter(|_| e.ty.carries_object_labels());
    let material = a
        .materials
        .get(&r.name)
        .filter(|_| e.ty.carries_object_labels());
    let light = a.lights.get(&r.name).filter(|_| e.ty == EventType::Light);
    let set_material = |e: &mut Event, id: u32, rng: &mut Rng| {
        if e.material.is_none() || rng.chance(0.5) {
            e.material = Some(MaterialId(id));
        } else {
            e.lobe = Some(MaterialId(id));
        }
    };
    match r.ns {
        LabelNs::ObjectOrLight => {
            if e.ty == EventType::Light {
                e.light = Some(LightId(light?));
            } else {
                e.object = Some(ObjectId(object?));
            }
        }
        LabelNs::Material => set_material(e, material?, rng),
        LabelNs::Any => {
            let mut options = Vec::new();
            if object.is_some() {
                options.push(0);
            }
            if material.is_some() {
                options.push(1);
            }
            if light.is_some() {
                options.push(2);
            }
            if options.is_empty() {
                return None;
            }
            match options[rng.below(options.len())] {
                0 => e.object = object.map(ObjectId),
                1 => set_material(e, material.expect("some"), rng),
                _ => e.light = light.map(LightId),
            }
        }
    }
    Some(())
}

/// Removes the label `r` names from `e`, so a `NoneOf` holds.
fn clear_label(e: &mut Event, r: &LabelRef, a: &Alphabet) {
    let is = |t: &LabelTable, id: Option<u32>| id.and_then(|i| t.name(i)) == Some(r.name.as_str());
    let (obj, mat, lobe, light) = (
        is(&a.objects, e.object.map(|x| x.0)),
        is(&a.materials, e.material.map(|x| x.0)),
        is(&a.materials, e.lobe.map(|x| x.0)),
        is(&a.lights, e.light.map(|x| x.0)),
    );
    let (c_obj, c_mat, c_light) = match r.ns {
        LabelNs::ObjectOrLight => (obj, false, light),
        LabelNs::Material => (false, true, false),
        LabelNs::Any => (obj, true, light),
    };
    if c_obj {
        e.object = None;
    }
    if c_light {
        e.light = None;
    }
    if c_mat {
        if lobe {
            e.lobe = None;
        }
        if mat {
            e.material = e.lobe.take();
        }
    }
}

/// Paths sampled from the leaves of `e` (up to `per_leaf` attempts each), deduplicated.
pub fn sampled_paths(e: &PathExpr, a: &Alpha, seed: u64, per_leaf: usize) -> Vec<TestPath> {
    let mut out: Vec<TestPath> = Vec::new();
    for (i, r) in leaves(e).into_iter().enumerate() {
        for j in 0..per_leaf {
            let s = seed ^ ((i as u64) << 32) ^ (j as u64).wrapping_mul(0x9E37_79B9);
            if let Some(p) = sample_path(r, a, s) {
                let p = TestPath::new(p, a);
                if !out.contains(&p) {
                    out.push(p);
                }
            }
        }
    }
    out
}
