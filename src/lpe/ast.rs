//! The abstract syntax of a Light Path Expression, as parsed.
//!
//! Two layers:
//! - [`PathExpr`]: boolean operations (`^ & | -`) on whole path expressions;
//! - [`Regex`]: a regular expression over events, whose atoms are [`EventPat`]s.
//!
//! Labels stay unresolved names here ([`LabelRef`]); they are resolved against a log's
//! [`Alphabet`](crate::event::Alphabet) when compiled (or matched by the reference matcher).
//!
//! Semantics, precisely (the compiler and the reference matcher both implement these):
//! - An [`EventTerm`] matches an event `e` when `e.ty ∈ types`, `e.scatter ∈ scatters`, and
//!   every [`LabelClause`] holds.
//! - An [`EventPat`] matches when any of its terms does (an empty pattern matches nothing).
//! - A [`LabelRef`] holds on `e` according to its [`LabelNs`]:
//!   - `ObjectOrLight`: on an `L` event, the light's name is `name`; on any other event,
//!     the object label is `name`;
//!   - `Material`: the material label or the lobe label is `name`;
//!   - `Any` (OSL dialect): the object, material, lobe or light label is `name`.
//! - `AnyOf(refs)` holds when at least one ref holds; `NoneOf(refs)` when none does (so an
//!   event with no labels passes `NoneOf`, as V-Ray's "all object labels but 1 and 2").
//! - A [`Regex`] matches a whole event string (anchored at both ends).
//! - `Not(a)` is the complement relative to all complete paths; `Diff(a, b)` is `a ∧ ¬b`.

use std::fmt;

use crate::event::{EventType, Scatter};

/// Character offsets `start..end` into the expression text.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Span {
    pub start: usize,
    pub end: usize,
}

impl Span {
    pub fn new(start: usize, end: usize) -> Span {
        Span { start, end }
    }
}

/// The two dialects pathlog reads.
/// Serialised as `vray` and `osl`, the names `--dialect` and LPE files use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Dialect {
    /// V-Ray compatible (default): `'mx'` is material `x`, a label after an atom qualifies it.
    #[default]
    VRay,
    /// OSL / Arnold / RenderMan: one label namespace, a bare label is always its own event.
    Osl,
}

/// A set of event types, as a bit mask over [`EventType`] (`1 << ty as u8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TypeSet(pub u8);

impl TypeSet {
    pub const ALL: TypeSet = TypeSet(0b111_1111);
    pub const EMPTY: TypeSet = TypeSet(0);

    pub fn single(t: EventType) -> TypeSet {
        TypeSet(1 << t as u8)
    }
    pub fn contains(self, t: EventType) -> bool {
        self.0 & (1 << t as u8) != 0
    }
    pub fn insert(&mut self, t: EventType) {
        self.0 |= 1 << t as u8;
    }
    pub fn complement(self) -> TypeSet {
        TypeSet(!self.0 & TypeSet::ALL.0)
    }
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    pub fn iter(self) -> impl Iterator<Item = EventType> {
        EventType::ALL
            .into_iter()
            .filter(move |&t| self.contains(t))
    }
}

/// A set of scattering types (including [`Scatter::None`]), as a bit mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ScatterSet(pub u8);

impl ScatterSet {
    pub const ALL: ScatterSet = ScatterSet(0b1_1111);
    pub const EMPTY: ScatterSet = ScatterSet(0);

    pub fn single(s: Scatter) -> ScatterSet {
        ScatterSet(1 << s as u8)
    }
    pub fn contains(self, s: Scatter) -> bool {
        self.0 & (1 << s as u8) != 0
    }
    pub fn insert(&mut self, s: Scatter) {
        self.0 |= 1 << s as u8;
    }
    pub fn complement(self) -> ScatterSet {
        ScatterSet(!self.0 & ScatterSet::ALL.0)
    }
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    pub fn iter(self) -> impl Iterator<Item = Scatter> {
        Scatter::ALL.into_iter().filter(move |&s| self.contains(s))
    }
}

/// Which namespace a written label refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum LabelNs {
    /// The object label, or the light's name on an `L` event.
    ObjectOrLight,
    /// A material label (material or lobe).
    Material,
    /// Any label of the event (OSL dialect).
    Any,
}

/// How a label was written, so warnings can say how to write it differently.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum LabelSpelling {
    /// `'x'`.
    Plain,
    /// `'mx'`: V-Ray's material prefix, read as material `x`.
    MPrefix,
    /// `o'x'` or `m'x'`: the namespace written explicitly (pathlog extension).
    Explicit,
}

/// A label as written in an expression.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct LabelRef {
    /// The label name, without the `m` prefix when it was read as one.
    pub name: String,
    pub ns: LabelNs,
    pub spelling: LabelSpelling,
    pub span: Span,
}

/// One constraint on an event's labels.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum LabelClause {
    /// At least one of these holds (`'x'` is `AnyOf([x])`; `['1''2']` is `AnyOf([1, 2])`).
    AnyOf(Vec<LabelRef>),
    /// None of these holds (`[^'1''2']`); events without such labels pass.
    NoneOf(Vec<LabelRef>),
}

/// One product constraint on a single event: type × scattering × labels.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct EventTerm {
    pub types: TypeSet,
    pub scatters: ScatterSet,
    /// All must hold.
    pub labels: Vec<LabelClause>,
}

impl EventTerm {
    /// `.`: any one event.
    pub fn any() -> EventTerm {
        EventTerm {
            types: TypeSet::ALL,
            scatters: ScatterSet::ALL,
            labels: Vec::new(),
        }
    }
}

/// An atom: matches one event. A union of terms (`[RD]` is `<R.>` ∪ `<.D>`).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct EventPat {
    pub terms: Vec<EventTerm>,
    pub span: Span,
}

/// A regular expression over events.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Regex {
    Event(EventPat),
    /// In order; never empty.
    Concat(Vec<Regex>),
    /// Never empty.
    Alt(Vec<Regex>),
    /// `inner{min,max}`; `max == None` is unbounded. `*` is `{0,}`, `+` `{1,}`, `?` `{0,1}`.
    Repeat {
        inner: Box<Regex>,
        min: u32,
        max: Option<u32>,
        span: Span,
    },
}

/// A whole-path expression with boolean operations.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum PathExpr {
    Path(Regex),
    /// `a | b | …`
    Union(Vec<PathExpr>),
    /// `a & b & …`
    Inter(Vec<PathExpr>),
    /// `a - b`
    Diff(Box<PathExpr>, Box<PathExpr>),
    /// `^a`
    Not(Box<PathExpr>),
}

impl PathExpr {
    /// Whether the expression uses any boolean operation other than a plain alternation.
    pub fn is_plain(&self) -> bool {
        matches!(self, PathExpr::Path(_))
    }
}

/// The largest repetition count accepted in `{n}`, `{n,}`, `{n,m}`.
pub const MAX_REPEAT: u32 = 256;

/// The deepest nesting of `(`, `<` and `[` accepted.
pub const MAX_NESTING: usize = 256;

// ---------------------------------------------------------------------------------------
// Printing: the fully parenthesised tree, in syntax the parser reads back to the same tree.

/// Prints an expression fully parenthesised, in the given dialect's syntax. Parsing the
/// printed text again yields an expression that prints identically.
pub fn print(expr: &PathExpr, dialect: Dialect) -> String {
    let mut s = String::new();
    write_path_expr(&mut s, expr, dialect).expect("writing to a String");
    s
}

/// Prints a regex fully parenthesised.
pub fn print_regex(r: &Regex, dialect: Dialect) -> String {
    let mut s = String::new();
    write_regex(&mut s, r, dialect).expect("writing to a String");
    s
}

fn write_path_expr(f: &mut impl fmt::Write, e: &PathExpr, d: Dialect) -> fmt::Result {
    match e {
        PathExpr::Path(r) => write_regex(f, r, d),
        PathExpr::Union(xs) => write_list(f, xs, " | ", d),
        PathExpr::Inter(xs) => write_list(f, xs, " & ", d),
        PathExpr::Diff(a, b) => {
            f.write_char('(')?;
            write_path_expr(f, a, d)?;
            f.write_str(" - ")?;
            write_path_expr(f, b, d)?;
            f.write_char(')')
        }
        PathExpr::Not(a) => {
            f.write_str("(^")?;
            write_path_expr(f, a, d)?;
            f.write_char(')')
        }
    }
}

fn write_list(f: &mut impl fmt::Write, xs: &[PathExpr], sep: &str, d: Dialect) -> fmt::Result {
    f.write_char('(')?;
    for (i, x) in xs.iter().enumerate() {
        if i > 0 {
            f.write_str(sep)?;
        }
        write_path_expr(f, x, d)?;
    }
    f.write_char(')')
}

fn write_regex(f: &mut impl fmt::Write, r: &Regex, d: Dialect) -> fmt::Result {
    match r {
        Regex::Event(p) => write_event_pat(f, p, d),
        Regex::Concat(xs) => {
            f.write_char('(')?;
            for (i, x) in xs.iter().enumerate() {
                if i > 0 {
                    f.write_char(' ')?;
                }
                write_regex(f, x, d)?;
            }
            f.write_char(')')
        }
        Regex::Alt(xs) => {
            f.write_char('(')?;
            for (i, x) in xs.iter().enumerate() {
                if i > 0 {
                    f.write_str(" | ")?;
                }
                write_regex(f, x, d)?;
            }
            f.write_char(')')
        }
        Regex::Repeat {
            inner, min, max, ..
        } => {
            match **inner {
                Regex::Event(_) | Regex::Concat(_) | Regex::Alt(_) => write_regex(f, inner, d)?,
                Regex::Repeat { .. } => {
                    f.write_char('(')?;
                    write_regex(f, inner, d)?;
                    f.write_char(')')?;
                }
            }
            match (*min, *max) {
                (0, None) => f.write_char('*'),
                (1, None) => f.write_char('+'),
                (0, Some(1)) => f.write_char('?'),
                (n, None) => write!(f, "{{{n},}}"),
                (n, Some(m)) if n == m => write!(f, "{{{n}}}"),
                (n, Some(m)) => write!(f, "{{{n},{m}}}"),
            }
        }
    }
}

/// Writes an event pattern: one term as `<…>`, several as a set `[<…> <…>]`.
pub fn write_event_pat(f: &mut impl fmt::Write, p: &EventPat, d: Dialect) -> fmt::Result {
    if p.terms.len() == 1 {
        return write_term(f, &p.terms[0], d);
    }
    f.write_char('[')?;
    for (i, t) in p.terms.iter().enumerate() {
        if i > 0 {
            f.write_char(' ')?;
        }
        write_term(f, t, d)?;
    }
    f.write_char(']')
}

/// Writes one term as `<types scatters labels…>`.
pub fn write_term(f: &mut impl fmt::Write, t: &EventTerm, d: Dialect) -> fmt::Result {
    f.write_char('<')?;
    // Types.
    if t.types == TypeSet::ALL {
        f.write_char('.')?;
    } else if t.types.0.count_ones() == 1 {
        f.write_char(t.types.iter().next().expect("one").as_char())?;
    } else {
        let inside = t.types.0.count_ones();
        let outside = t.types.complement().0.count_ones();
        if outside < inside {
            f.write_str("[^")?;
            for ty in t.types.complement().iter() {
                f.write_char(ty.as_char())?;
            }
        } else {
            f.write_char('[')?;
            for ty in t.types.iter() {
                f.write_char(ty.as_char())?;
            }
        }
        f.write_char(']')?;
    }
    // Scattering: a positive list cannot name `None`, so sets holding it print negated.
    if t.scatters == ScatterSet::ALL {
        f.write_char('.')?;
    } else if t.scatters.contains(Scatter::None) {
        f.write_str("[^")?;
        for s in t.scatters.complement().iter() {
            f.write_char(s.as_char().expect("written scatter"))?;
        }
        f.write_char(']')?;
    } else if t.scatters.0.count_ones() == 1 {
        let s = t.scatters.iter().next().expect("one");
        f.write_char(s.as_char().expect("written scatter"))?;
    } else {
        f.write_char('[')?;
        for s in t.scatters.iter() {
            f.write_char(s.as_char().expect("written scatter"))?;
        }
        f.write_char(']')?;
    }
    for c in &t.labels {
        match c {
            LabelClause::AnyOf(refs) if refs.len() == 1 => write_label_ref(f, &refs[0], d)?,
            LabelClause::AnyOf(refs) => {
                f.write_char('[')?;
                for r in refs {
                    write_label_ref(f, r, d)?;
                }
                f.write_char(']')?;
            }
            LabelClause::NoneOf(refs) => {
                f.write_str("[^")?;
                for r in refs {
                    write_label_ref(f, r, d)?;
                }
                f.write_char(']')?;
            }
        }
    }
    f.write_char('>')
}

/// Writes a label so that the parser of dialect `d` reads it back into the same namespace.
pub fn write_label_ref(f: &mut impl fmt::Write, r: &LabelRef, d: Dialect) -> fmt::Result {
    let name = &r.name;
    match (r.ns, d) {
        (LabelNs::Any, _) => write!(f, "'{name}'"),
        (LabelNs::ObjectOrLight, Dialect::VRay) if !name.starts_with('m') => {
            write!(f, "'{name}'")
        }
        (LabelNs::ObjectOrLight, _) => write!(f, "o'{name}'"),
        (LabelNs::Material, _) => write!(f, "m'{name}'"),
    }
}
