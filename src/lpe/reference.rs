//! The reference matcher: decides whether one complete event string is in the language of a
//! [`PathExpr`], directly on the syntax tree.
//!
//! It exists to test the DFA matcher ([`crate::lpe::set`]) and shares no code with it: no
//! byte encoding of events, no label ids baked into patterns, no automata. Labels are
//! compared by **name** through the [`Alphabet`], exactly as the semantics in
//! [`crate::lpe::ast`] state them.
//!
//! A [`Regex`] is evaluated as a relation on positions of the path: given the set of start
//! positions, it yields the set of end positions reachable by matching the regex on
//! `path[start..end]`. An event pattern steps one position; concatenation composes;
//! alternation unions; repetition iterates, with a fixpoint for an unbounded maximum (the
//! sets are subsets of `0..=path.len()`, so every iteration terminates, also for nested
//! stars and for repetitions of sub-expressions that match the empty string). The whole
//! path matches when `path.len()` is reachable from `0`.
//!
//! Cost: `O(|regex| · n² · r)` for a path of length `n` and repetition counts up to `r`,
//! which is plenty for tests (paths are short).

use crate::event::{Alphabet, Event, EventType};
use crate::lpe::ast::{EventPat, EventTerm, LabelClause, LabelNs, LabelRef, PathExpr, Regex};

/// Whether `path` (a complete event string) is in the language of `expr`.
pub fn matches(expr: &PathExpr, path: &[Event], alphabet: &Alphabet) -> bool {
    path_expr(expr, path, alphabet)
}

/// Like [`matches()`], with a light select applied to the whole expression's result: if
/// `lights` is `Some` and non-empty, a path whose last event is `L` counts only if its
/// light's name is in `lights` (an `L` event without a light name is in no set); paths
/// ending in `O` or `B` are never filtered. `None` or an empty set means all lights.
pub fn matches_with_lights(
    expr: &PathExpr,
    lights: Option<&[String]>,
    path: &[Event],
    alphabet: &Alphabet,
) -> bool {
    if !matches(expr, path, alphabet) {
        return false;
    }
    light_selected(lights, path, alphabet)
}

/// Whether the light select lets `path` through.
fn light_selected(lights: Option<&[String]>, path: &[Event], alphabet: &Alphabet) -> bool {
    let Some(lights) = lights.filter(|l| !l.is_empty()) else {
        return true;
    };
    match path.last() {
        Some(last) if last.ty == EventType::Light => match last.light {
            Some(id) => match alphabet.lights.name(id.0) {
                Some(name) => lights.iter().any(|l| l == name),
                None => false,
            },
            None => false,
        },
        _ => true,
    }
}

fn path_expr(e: &PathExpr, path: &[Event], a: &Alphabet) -> bool {
    match e {
        PathExpr::Path(r) => {
            let mut starts = Positions::empty(path.len());
            starts.insert(0);
            regex_ends(r, path, a, &starts).contains(path.len())
        }
        PathExpr::Union(xs) => xs.iter().any(|x| path_expr(x, path, a)),
        PathExpr::Inter(xs) => xs.iter().all(|x| path_expr(x, path, a)),
        PathExpr::Diff(x, y) => path_expr(x, path, a) && !path_expr(y, path, a),
        PathExpr::Not(x) => !path_expr(x, path, a),
    }
}

/// A set of positions `0..=n` in a path of length `n`.
#[derive(Clone, PartialEq, Eq, Debug)]
struct Positions(Vec<bool>);

impl Positions {
    fn empty(n: usize) -> Positions {
        Positions(vec![false; n + 1])
    }
    fn insert(&mut self, i: usize) {
        self.0[i] = true;
    }
    fn contains(&self, i: usize) -> bool {
        self.0.get(i).copied().unwrap_or(false)
    }
    fn is_empty(&self) -> bool {
        !self.0.iter().any(|&b| b)
    }
    /// `self ∪= other`; returns whether `self` grew.
    fn union_with(&mut self, other: &Positions) -> bool {
        let mut grew = false;
        for (x, &y) in self.0.iter_mut().zip(&other.0) {
            if y && !*x {
                *x = true;
                grew = true;
            }
        }
        grew
    }
    fn is_subset(&self, other: &Positions) -> bool {
        self.0.iter().zip(&other.0).all(|(&x, &y)| !x || y)
    }
    fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.0
            .iter()
            .enumerate()
            .filter_map(|(i, &b)| b.then_some(i))
    }
}

/// The end positions reachable by matching `r` from any position in `starts`.
///
/// The map `starts ↦ ends` is monotone and distributes over union, which the repetition
/// cases rely on.
fn regex_ends(r: &Regex, path: &[Event], a: &Alphabet, starts: &Positions) -> Positions {
    let n = path.len();
    match r {
        Regex::Event(p) => {
            let mut out = Positions::empty(n);
            for s in starts.iter() {
                if s < n && pat_matches(p, &path[s], a) {
                    out.insert(s + 1);
                }
            }
            out
        }
        Regex::Concat(xs) => {
            let mut cur = starts.clone();
            for x in xs {
                if cur.is_empty() {
                    break;
                }
                cur = regex_ends(x, path, a, &cur);
            }
            cur
        }
        Regex::Alt(xs) => {
            let mut out = Positions::empty(n);
            for x in xs {
                out.union_with(&regex_ends(x, path, a, starts));
            }
            out
        }
        Regex::Repeat {
            inner, min, max, ..
        } => {
            // `{min,max}` with `max < min` is the empty set of counts: matches nothing.
            if max.is_some_and(|m| m < *min) {
                return Positions::empty(n);
            }
            let step = |p: &Positions| regex_ends(inner, path, a, p);
            // Exactly `min` iterations. Stop early once the set is empty or stable (then
            // every further iteration gives the same set).
            let mut cur = starts.clone();
            for _ in 0..*min {
                if cur.is_empty() {
                    break;
                }
                let next = step(&cur);
                if next == cur {
                    break;
                }
                cur = next;
            }
            // Then any number of further iterations up to `max`: `result` is the union of
            // `step^k(starts)` for `min ≤ k ≤ current`. Once an iterate adds nothing new to
            // `result`, no later iterate can (step distributes over union), so stop.
            let mut result = cur.clone();
            let extra = max.map(|m| m.saturating_sub(*min));
            let mut done = 0u32;
            loop {
                if extra.is_some_and(|e| done >= e) {
                    break;
                }
                cur = step(&cur);
                done += 1;
                if cur.is_subset(&result) {
                    break;
                }
                result.union_with(&cur);
            }
            result
        }
    }
}

/// Whether one event matches an event pattern: any of its terms (none: never).
pub fn pat_matches(p: &EventPat, e: &Event, a: &Alphabet) -> bool {
    p.terms.iter().any(|t| term_matches(t, e, a))
}

/// Whether one event matches a term: type, scattering, and every label clause.
pub fn term_matches(t: &EventTerm, e: &Event, a: &Alphabet) -> bool {
    t.types.contains(e.ty)
        && t.scatters.contains(e.scatter)
        && t.labels.iter().all(|c| clause_holds(c, e, a))
}

fn clause_holds(c: &LabelClause, e: &Event, a: &Alphabet) -> bool {
    match c {
        LabelClause::AnyOf(refs) => refs.iter().any(|r| ref_holds(r, e, a)),
        LabelClause::NoneOf(refs) => !refs.iter().any(|r| ref_holds(r, e, a)),
    }
}

/// Whether a label reference holds on an event, by name, per its namespace.
pub fn ref_holds(r: &LabelRef, e: &Event, a: &Alphabet) -> bool {
    let name = r.name.as_str();
    let object = || e.object.and_then(|id| a.objects.name(id.0)) == Some(name);
    let material = || e.material.and_then(|id| a.materials.name(id.0)) == Some(name);
    let lobe = || e.lobe.and_then(|id| a.materials.name(id.0)) == Some(name);
    let light = || e.light.and_then(|id| a.lights.name(id.0)) == Some(name);
    match r.ns {
        LabelNs::ObjectOrLight => {
            if e.ty == EventType::Light {
                light()
            } else {
                object()
            }
        }
        LabelNs::Material => material() || lobe(),
        LabelNs::Any => object() || material() || lobe() || light(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::event::{EventString, Scatter};
    use crate::lpe::ast::{EventTerm, LabelSpelling, ScatterSet, Span, TypeSet};

    // --- tiny AST builders -------------------------------------------------------------

    fn term(types: &str, scatters: &str) -> EventTerm {
        let mut t = EventTerm::any();
        if types != "." {
            t.types = TypeSet::EMPTY;
            for c in types.chars() {
                t.types.insert(EventType::from_char(c).unwrap());
            }
        }
        if scatters != "." {
            t.scatters = ScatterSet::EMPTY;
            for c in scatters.chars() {
                match c {
                    '-' => t.scatters.insert(Scatter::None),
                    c => t.scatters.insert(Scatter::from_char(c).unwrap()),
                }
            }
        }
        t
    }

    fn lref(name: &str, ns: LabelNs) -> LabelRef {
        LabelRef {
            name: name.into(),
            ns,
            spelling: LabelSpelling::Plain,
            span: Span::default(),
        }
    }

    fn obj(name: &str) -> LabelRef {
        lref(name, LabelNs::ObjectOrLight)
    }
    fn mat(name: &str) -> LabelRef {
        lref(name, LabelNs::Material)
    }
    fn any_ns(name: &str) -> LabelRef {
        lref(name, LabelNs::Any)
    }

    fn with(mut t: EventTerm, c: LabelClause) -> EventTerm {
        t.labels.push(c);
        t
    }

    fn ev(terms: Vec<EventTerm>) -> Regex {
        Regex::Event(EventPat {
            terms,
            span: Span::default(),
        })
    }
    /// One-term event `<types scatters>`.
    fn e(types: &str, scatters: &str) -> Regex {
        ev(vec![term(types, scatters)])
    }
    fn dot() -> Regex {
        e(".", ".")
    }
    fn cat(xs: Vec<Regex>) -> Regex {
        Regex::Concat(xs)
    }
    fn alt(xs: Vec<Regex>) -> Regex {
        Regex::Alt(xs)
    }
    fn rep(r: Regex, min: u32, max: Option<u32>) -> Regex {
        Regex::Repeat {
            inner: Box::new(r),
            min,
            max,
            span: Span::default(),
        }
    }
    fn star(r: Regex) -> Regex {
        rep(r, 0, None)
    }
    fn plus(r: Regex) -> Regex {
        rep(r, 1, None)
    }
    fn p(r: Regex) -> PathExpr {
        PathExpr::Path(r)
    }

    /// Checks `expr` against each `(path text, expected)`, all paths parsed into one alphabet.
    fn check(expr: &PathExpr, cases: &[(&str, bool)]) {
        let mut a = Alphabet::new();
        let paths: Vec<_> = cases
            .iter()
            .map(|(t, _)| EventString::parse(t, &mut a).unwrap())
            .collect();
        for ((text, want), path) in cases.iter().zip(&paths) {
            assert_eq!(
                matches(expr, path.events(), &a),
                *want,
                "{expr:?}\n on {text}"
            );
        }
    }

    // --- anchoring, atoms, concatenation -----------------------------------------------

    #[test]
    fn anchored_at_both_ends() {
        // C<RD>
        let x = p(cat(vec![e("C", "."), e("R", "D")]));
        check(
            &x,
            &[("C<RD>L", false), ("CL", false), ("C<RD><RD>L", false)],
        );
        // C<RD>L
        let x = p(cat(vec![e("C", "."), e("R", "D"), e("L", ".")]));
        check(
            &x,
            &[
                ("C<RD>L", true),
                ("C<RD><RD>L", false),
                ("C<RG>L", false),
                ("C<TD>L", false),
                ("C<RD>B", false),
                ("C<RD'a''mred'><L'key'>", true),
            ],
        );
    }

    #[test]
    fn bare_scatter_and_dot() {
        // C D . L   (D ≡ <.D>)
        let x = p(cat(vec![e("C", "."), e(".", "D"), dot(), e("L", ".")]));
        check(
            &x,
            &[
                ("C<RD><TS>L", true),
                ("C<TD><VG>L", true),
                ("C<VD><RD>L", true),
                ("C<RG><RD>L", false),
                ("C<RD>L", false),
                ("C<RD><RD><RD>L", false),
            ],
        );
    }

    #[test]
    fn empty_pattern_and_empty_sets_match_nothing() {
        check(
            &p(cat(vec![e("C", "."), ev(vec![]), e("L", ".")])),
            &[("C<RD>L", false), ("CL", false)],
        );
        let mut t = EventTerm::any();
        t.types = TypeSet::EMPTY;
        check(
            &p(cat(vec![e("C", "."), ev(vec![t]), e("L", ".")])),
            &[("C<RD>L", false)],
        );
        let mut t = EventTerm::any();
        t.scatters = ScatterSet::EMPTY;
        check(&p(cat(vec![ev(vec![t]), e("L", ".")])), &[("CL", false)]);
        // Scatter::None is a member like the others: <L[^DGSs]> matches L.
        check(&p(cat(vec![e("C", "-"), e("L", "-")])), &[("CL", true)]);
        check(&p(cat(vec![e("C", "D"), e("L", ".")])), &[("CL", false)]);
    }

    #[test]
    fn multi_term_pattern_is_a_union() {
        // C [<R.> <.S>] L
        let x = p(cat(vec![
            e("C", "."),
            ev(vec![term("R", "."), term(".", "S")]),
            e("L", "."),
        ]));
        check(
            &x,
            &[
                ("C<RD>L", true),
                ("C<TS>L", true),
                ("C<TD>L", false),
                ("C<VG>L", false),
            ],
        );
    }

    // --- repetition ----------------------------------------------------------------------

    #[test]
    fn star_plus_question_and_counts() {
        let body = |r: Regex| p(cat(vec![e("C", "."), r, e("L", ".")]));
        let d = || e("R", "D");
        let paths = |k: usize| format!("C{}L", "<RD>".repeat(k));
        type Counts = fn(usize) -> bool;
        let table: Vec<(Regex, Counts)> = vec![
            (star(d()), |_| true),
            (plus(d()), |k| k >= 1),
            (rep(d(), 0, Some(1)), |k| k <= 1),
            (rep(d(), 2, Some(2)), |k| k == 2),
            (rep(d(), 2, None), |k| k >= 2),
            (rep(d(), 1, Some(3)), |k| (1..=3).contains(&k)),
            (rep(d(), 0, Some(0)), |k| k == 0),
            (rep(d(), 3, Some(1)), |_| false), // max < min: empty language
        ];
        for (r, want) in table {
            let x = body(r);
            for k in 0..9 {
                check(&x, &[(&paths(k), want(k))]);
            }
        }
    }

    #[test]
    fn nested_and_empty_matching_repetitions_terminate() {
        // C ((<RD>*)*)* L, C (<RD>?){5,} L, C ((<RD>{0})*)+ L, C (<RD> <RD>*)* L
        let d = || e("R", "D");
        let cases = vec![
            (star(star(star(d()))), true),
            (rep(rep(d(), 0, Some(1)), 5, None), true),
            (plus(star(rep(d(), 0, Some(0)))), false),
            (star(cat(vec![d(), star(d())])), true),
            (rep(star(d()), 200, Some(256)), true),
            (rep(rep(d(), 0, Some(1)), 3, Some(3)), false),
        ];
        for (r, any_count) in cases {
            let x = p(cat(vec![e("C", "."), r, e("L", ".")]));
            check(&x, &[("CL", true), ("C<RD><RD><RD><RD>L", any_count)]);
            check(&x, &[("C<RG>L", false)]);
        }
        // u32::MAX bounds do not loop forever when the inner regex is stable.
        let x = p(cat(vec![
            e("C", "."),
            rep(star(d()), u32::MAX, Some(u32::MAX)),
            e("L", "."),
        ]));
        check(&x, &[("C<RD><RD>L", true)]);
        let x = p(cat(vec![
            e("C", "."),
            rep(d(), u32::MAX, None),
            e("L", "."),
        ]));
        check(&x, &[("C<RD><RD>L", false)]);
    }

    #[test]
    fn alternation_inside_repetition() {
        // C (<RD> | <TS><TS>)+ L
        let x = p(cat(vec![
            e("C", "."),
            plus(alt(vec![e("R", "D"), cat(vec![e("T", "S"), e("T", "S")])])),
            e("L", "."),
        ]));
        check(
            &x,
            &[
                ("C<RD>L", true),
                ("C<TS><TS>L", true),
                ("C<TS><RD><TS>L", false),
                ("C<RD><TS><TS><RD>L", true),
                ("C<TS>L", false),
                ("CL", false),
            ],
        );
    }

    // --- labels --------------------------------------------------------------------------

    #[test]
    fn object_material_and_light_namespaces() {
        let one = |t: EventTerm| p(cat(vec![e("C", "."), ev(vec![t]), e("L", ".")]));
        // <R. 'floor'>
        let x = one(with(term("R", "."), LabelClause::AnyOf(vec![obj("floor")])));
        check(
            &x,
            &[
                ("C<RD'floor''mwhite'>L", true),
                ("C<RD'wall''mfloor'>L", false),
                ("C<RD>L", false),
            ],
        );
        // <R. 'mwhite'> (material): material or lobe label.
        let x = one(with(term("R", "."), LabelClause::AnyOf(vec![mat("white")])));
        check(
            &x,
            &[
                ("C<RD'floor''mwhite'>L", true),
                ("C<RD'floor''mred''mwhite'>L", true),
                ("C<RD'white''mred'>L", false),
            ],
        );
        // Any: object, material, lobe or light.
        let x = p(cat(vec![
            e("C", "."),
            star(dot()),
            ev(vec![with(
                term(".", "."),
                LabelClause::AnyOf(vec![any_ns("key")]),
            )]),
        ]));
        check(
            &x,
            &[
                ("C<L'key'>", true),
                ("C<L'fill'>", false),
                ("C<O'key'>", true),
                ("C<O'a''mkey'>", true),
                ("C<O'a''mred''mkey'>", true),
                ("C<O'a''mred'>", false),
                ("CB", false),
            ],
        );
    }

    #[test]
    fn object_or_light_is_the_light_name_on_l() {
        // C . 'key'   — on L the light's name, elsewhere the object label
        let x = p(cat(vec![
            e("C", "."),
            star(dot()),
            ev(vec![with(
                term(".", "."),
                LabelClause::AnyOf(vec![obj("key")]),
            )]),
        ]));
        check(
            &x,
            &[
                ("C<RD><L'key'>", true),
                ("C<RD><L'fill'>", false),
                ("C<RD>L", false),
                ("C<O'key'>", true),
                ("C<O'a''mkey'>", false),
            ],
        );
        // A light name does not satisfy a material-namespace label, nor an object label on
        // a non-L event with the same name in another table.
        let x = p(cat(vec![
            e("C", "."),
            ev(vec![with(
                term(".", "."),
                LabelClause::AnyOf(vec![mat("key")]),
            )]),
        ]));
        check(
            &x,
            &[
                ("C<L'key'>", false),
                ("C<O'key'>", false),
                ("C<O'mkey'>", true),
            ],
        );
    }

    #[test]
    fn none_of_passes_unlabelled_events() {
        // C <R. [^'1' '2']> .+ L  (V-Ray: all object labels but 1 and 2)
        let x = p(cat(vec![
            e("C", "."),
            ev(vec![with(
                term("R", "."),
                LabelClause::NoneOf(vec![obj("1"), obj("2")]),
            )]),
            plus(dot()),
            e("L", "."),
        ]));
        check(
            &x,
            &[
                ("C<RD'1'><RD>L", false),
                ("C<RD'2'><RD>L", false),
                ("C<RD'3'><RD>L", true),
                ("C<RD><RD>L", true),
                ("C<RD'm1'><RD>L", true), // material 1 is not object 1
                ("C<RD'3'>L", false),
            ],
        );
    }

    #[test]
    fn several_clauses_all_hold() {
        // <R. 'a' 'mred'> and <R. ['a' 'b'] [^'mred']>
        let one = |t: EventTerm| p(cat(vec![e("C", "."), ev(vec![t]), e("B", ".")]));
        let x = one(with(
            with(term("R", "."), LabelClause::AnyOf(vec![obj("a")])),
            LabelClause::AnyOf(vec![mat("red")]),
        ));
        check(
            &x,
            &[
                ("C<RD'a''mred'>B", true),
                ("C<RD'a''mwhite''mred'>B", true),
                ("C<RD'a''mwhite'>B", false),
                ("C<RD'b''mred'>B", false),
            ],
        );
        let x = one(with(
            with(term("R", "."), LabelClause::AnyOf(vec![obj("a"), obj("b")])),
            LabelClause::NoneOf(vec![mat("red")]),
        ));
        check(
            &x,
            &[
                ("C<RD'a''mwhite'>B", true),
                ("C<RD'b'>B", true),
                ("C<RD'b''mwhite''mred'>B", false),
                ("C<RD'c'>B", false),
            ],
        );
        // An empty AnyOf never holds; an empty NoneOf always does.
        check(
            &one(with(term("R", "."), LabelClause::AnyOf(vec![]))),
            &[("C<RD'a'>B", false)],
        );
        check(
            &one(with(term("R", "."), LabelClause::NoneOf(vec![]))),
            &[("C<RD'a'>B", true)],
        );
    }

    #[test]
    fn labels_are_compared_by_name_not_id() {
        // Two alphabets that give the same names different ids.
        let x = p(cat(vec![
            e("C", "."),
            ev(vec![with(
                term("R", "."),
                LabelClause::AnyOf(vec![obj("b")]),
            )]),
            e("L", "."),
        ]));
        let mut a1 = Alphabet::new();
        let p1 = EventString::parse("C<RD'b'>L", &mut a1).unwrap();
        let mut a2 = Alphabet::new();
        EventString::parse("C<RD'z'><RD'y'><RD'x'>L", &mut a2).unwrap();
        let p2 = EventString::parse("C<RD'b'>L", &mut a2).unwrap();
        assert!(matches(&x, p1.events(), &a1));
        assert!(matches(&x, p2.events(), &a2));
        // The same id in an alphabet where it names something else does not match.
        assert!(!matches(&x, p1.events(), &a2));
        // An id outside the table is no label at all (not "?").
        let q = p(cat(vec![
            e("C", "."),
            ev(vec![with(
                term("R", "."),
                LabelClause::AnyOf(vec![obj("?")]),
            )]),
            e("L", "."),
        ]));
        assert!(!matches(&q, p2.events(), &Alphabet::new()));
    }

    // --- booleans and light select -------------------------------------------------------

    #[test]
    fn boolean_operations() {
        // A = C<RD>.*   B = C.*B
        let a = || p(cat(vec![e("C", "."), e("R", "D"), star(dot())]));
        let b = || p(cat(vec![e("C", "."), star(dot()), e("B", ".")]));
        let paths = ["C<RD>L", "C<RD>B", "C<RG>B", "C<RG>L", "CB", "C<RD><TS>O"];
        let mut al = Alphabet::new();
        let paths: Vec<_> = paths
            .iter()
            .map(|t| EventString::parse(t, &mut al).unwrap())
            .collect();
        for path in &paths {
            let ma = matches(&a(), path.events(), &al);
            let mb = matches(&b(), path.events(), &al);
            let m = |x: PathExpr| matches(&x, path.events(), &al);
            assert_eq!(m(PathExpr::Union(vec![a(), b()])), ma || mb);
            assert_eq!(m(PathExpr::Inter(vec![a(), b()])), ma && mb);
            assert_eq!(m(PathExpr::Diff(Box::new(a()), Box::new(b()))), ma && !mb);
            assert_eq!(m(PathExpr::Not(Box::new(a()))), !ma);
            assert!(m(PathExpr::Union(vec![a(), PathExpr::Not(Box::new(a()))])));
        }
        // The V-Ray example: GI minus GI from the environment.
        // C<RD>(.+L|.*[OB]) - C<RD>.*B
        let gi = p(cat(vec![
            e("C", "."),
            e("R", "D"),
            alt(vec![
                cat(vec![plus(dot()), e("L", ".")]),
                cat(vec![star(dot()), e("OB", ".")]),
            ]),
        ]));
        let env = p(cat(vec![
            e("C", "."),
            e("R", "D"),
            star(dot()),
            e("B", "."),
        ]));
        let x = PathExpr::Diff(Box::new(gi), Box::new(env));
        check(
            &x,
            &[
                ("C<RD>L", false),
                ("C<RD><RG>L", true),
                ("C<RD>O", true),
                ("C<RD><TS>B", false),
                ("C<RD>B", false),
            ],
        );
    }

    #[test]
    fn light_select_filters_only_l_terminated_paths() {
        let all = p(cat(vec![e("C", "."), star(dot())]));
        let mut a = Alphabet::new();
        let key = EventString::parse("C<RD><L'key'>", &mut a).unwrap();
        let fill = EventString::parse("C<RD><L'fill'>", &mut a).unwrap();
        let anon = EventString::parse("C<RD>L", &mut a).unwrap();
        let bg = EventString::parse("C<RD>B", &mut a).unwrap();
        let emit = EventString::parse("C<RD><O'key'>", &mut a).unwrap();
        let sel = vec!["key".to_string()];
        let m = |x: &PathExpr, l: Option<&[String]>, p: &EventString| {
            matches_with_lights(x, l, p.events(), &a)
        };
        assert!(m(&all, Some(&sel), &key));
        assert!(!m(&all, Some(&sel), &fill));
        assert!(!m(&all, Some(&sel), &anon));
        assert!(m(&all, Some(&sel), &bg));
        assert!(m(&all, Some(&sel), &emit));
        // An empty set and no set mean all lights.
        for l in [None, Some(&[][..])] {
            for path in [&key, &fill, &anon, &bg, &emit] {
                assert!(m(&all, l, path));
            }
        }
        // A light not in the alphabet selects nothing that ends in L.
        let nope = vec!["nope".to_string()];
        assert!(!m(&all, Some(&nope), &key));
        assert!(m(&all, Some(&nope), &bg));
        // Applied after booleans: ^(C.*B) with select {fill} keeps only fill's paths.
        let not_bg = PathExpr::Not(Box::new(p(cat(vec![
            e("C", "."),
            star(dot()),
            e("B", "."),
        ]))));
        let sel = vec!["fill".to_string()];
        assert!(!m(&not_bg, Some(&sel), &key));
        assert!(m(&not_bg, Some(&sel), &fill));
        assert!(!m(&not_bg, Some(&sel), &bg));
        assert!(m(&not_bg, Some(&sel), &emit));
    }

    /// Expressions from the language reference, through the parser, on hand-written paths.
    #[test]
    fn spec_examples_through_the_parser() {
        use crate::lpe::ast::Dialect;
        use crate::lpe::parse::parse;
        type Case<'a> = (&'a str, Dialect, &'a [(&'a str, bool)]);
        let cases: &[Case] = &[
            (
                "C<RD>L",
                Dialect::VRay,
                &[("C<RD>L", true), ("C<RD><RD>L", false), ("C<RG>L", false)],
            ),
            ("C<RD>", Dialect::VRay, &[("C<RD>L", false)]),
            (
                "C<RD>(.+L|.*[OB])",
                Dialect::VRay,
                &[
                    ("C<RD>L", false),
                    ("C<RD><TS>L", true),
                    ("C<RD>B", true),
                    ("C<RD><VD>O", true),
                    ("C<RG><RD>L", false),
                ],
            ),
            (
                "CR[^'X''Y'].+L",
                Dialect::VRay,
                &[
                    ("C<RD'X'><RD>L", false),
                    ("C<RD'Y'><RD>L", false),
                    ("C<RD'Z'><RD>L", true),
                    ("C<RD><RD>L", true),
                    ("C<RD'Z'>L", false),
                ],
            ),
            (
                "CR'X'.+L",
                Dialect::VRay,
                &[("C<RG'X'><TS>L", true), ("C<RG'mX'><TS>L", false)],
            ),
            (
                "C.'mX'.*",
                Dialect::VRay,
                &[
                    ("C<RD'a''mX'>B", true),
                    ("C<RD'X'>B", false),
                    ("C<RD'mY'><RD'mX'>B", false),
                ],
            ),
            (
                "C<R[GS]'mX'>.'mX'+L",
                Dialect::VRay,
                &[
                    ("C<RG'mX'><RS'mX'>L", true),
                    ("C<RG'mX'><RS'mX'><TD'mX'>L", true),
                    ("C<RG'mX'><RS'mY'>L", false),
                    ("C<RD'mX'><RS'mX'>L", false),
                ],
            ),
            (
                "CD*'wall'L",
                Dialect::VRay,
                &[
                    ("C<RD><TD><RS'wall'>L", true),
                    ("C<RS'wall'>L", true),
                    ("C<RD>L", false),
                ],
            ),
            (
                "(C<RD>L)-(C<RD'cube'>L)",
                Dialect::VRay,
                &[("C<RD'ball'>L", true), ("C<RD'cube'>L", false)],
            ),
            (
                "C<RD>(.+L|.*[OB])-(C<RD>.*B)",
                Dialect::VRay,
                &[
                    ("C<RD><RD>L", true),
                    ("C<RD>O", true),
                    ("C<RD><TS>B", false),
                ],
            ),
            (
                "^(C.*B)",
                Dialect::VRay,
                &[("CB", false), ("CL", true), ("C<TS>O", true)],
            ),
            (
                "C.*<L'key'>",
                Dialect::VRay,
                &[("C<RD><L'key'>", true), ("C<RD><L'fill'>", false)],
            ),
            (
                "C.*'key'",
                Dialect::VRay,
                &[("C<L'key'>", true), ("C<O'key'>", true)],
            ),
            (
                "C'alice''wall'+L",
                Dialect::Osl,
                &[
                    ("C<RD'alice'><RD'mwall'><TS'wall'>L", true),
                    ("C<RD'alice'>L", false),
                ],
            ),
        ];
        for (text, dialect, paths) in cases {
            let parsed = parse(text, *dialect).unwrap_or_else(|e| panic!("{text}: {e}"));
            let mut a = Alphabet::new();
            for (path, want) in paths.iter() {
                let ev = EventString::parse(path, &mut a).unwrap();
                assert_eq!(
                    matches(&parsed.expr, ev.events(), &a),
                    *want,
                    "{text} on {path}"
                );
            }
        }
    }

    #[test]
    fn empty_path_is_matched_only_by_nullable_expressions() {
        let a = Alphabet::new();
        assert!(matches(&p(star(dot())), &[], &a));
        assert!(!matches(&p(dot()), &[], &a));
        assert!(matches(&PathExpr::Not(Box::new(p(dot()))), &[], &a));
    }
}
