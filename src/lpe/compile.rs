//! Lowering the AST to `regex_syntax::hir::Hir` over a fixed-width byte encoding of events.
//!
//! ## The encoding
//! Each event becomes `1 + wA + 2·wM` bytes, where the widths depend only on the alphabet:
//!
//! | bytes | meaning |
//! |---|---|
//! | 1 | kind code: `type << 3 \| scattering` ([`Encoding::code`]) |
//! | wA | slot A, big-endian: `object id + 1` (`light id + 1` on `L`), 0 for none |
//! | wM | slot B: `material id + 1`, 0 for none |
//! | wM | slot C: `lobe id + 1` (material namespace), 0 for none |
//!
//! A width is 0 bytes when its table is empty, 1 up to 255 labels, 2 up to 65,535, and so
//! on, so scenes with more than 255 labels of a kind work. Big-endian makes each range of
//! ids a short union of byte-range sequences (as UTF-8 does for code points). Classes only
//! admit values that occur in the alphabet, so every byte string a DFA accepts is a sequence
//! of well-formed events; labels an expression does not name merge into one byte class, so a
//! DFA's size depends on the expression, not on the scene.

use regex_syntax::hir::{Class, ClassBytes, ClassBytesRange, Hir, Look};

use crate::diag::Warning;
use crate::event::{Alphabet, Event, EventType, Scatter, is_valid_kind};
use crate::lpe::ast::{
    EventPat, EventTerm, LabelClause, LabelNs, LabelRef, LabelSpelling, Regex, ScatterSet, TypeSet,
};

/// Bytes needed to write values `0..=max`.
fn width_for(max: u32) -> usize {
    match max {
        0 => 0,
        1..=0xff => 1,
        0x100..=0xffff => 2,
        0x1_0000..=0xff_ffff => 3,
        _ => 4,
    }
}

/// The byte layout of events for one alphabet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Encoding {
    /// Number of object labels (slot A's domain on non-`L` events is `0..=objects`).
    pub objects: u32,
    /// Number of lights (slot A's domain on `L` events is `0..=lights`).
    pub lights: u32,
    /// Number of material-namespace labels (slots B and C: `0..=materials`).
    pub materials: u32,
    pub a_width: usize,
    pub m_width: usize,
}

/// The longest encoded event: 1 + 4 + 4 + 4 bytes.
pub const MAX_EVENT_BYTES: usize = 13;

impl Encoding {
    pub fn new(alphabet: &Alphabet) -> Encoding {
        let objects = alphabet.objects.len() as u32;
        let lights = alphabet.lights.len() as u32;
        let materials = alphabet.materials.len() as u32;
        Encoding {
            objects,
            lights,
            materials,
            a_width: width_for(objects.max(lights)),
            m_width: width_for(materials),
        }
    }

    /// The kind byte of a (type, scattering) pair.
    pub fn code(ty: EventType, scatter: Scatter) -> u8 {
        ((ty as u8) << 3) | scatter as u8
    }

    /// Bytes per event.
    pub fn event_len(&self) -> usize {
        1 + self.a_width + 2 * self.m_width
    }

    /// Writes `e` into `out[..self.event_len()]` and returns that slice.
    pub fn encode<'b>(&self, e: &Event, out: &'b mut [u8; MAX_EVENT_BYTES]) -> &'b [u8] {
        out[0] = Encoding::code(e.ty, e.scatter);
        let a = match e.ty {
            EventType::Light => e.light.map_or(0, |l| l.0 + 1),
            _ => e.object.map_or(0, |o| o.0 + 1),
        };
        let mut at = 1;
        put_be(&mut out[at..at + self.a_width], a);
        at += self.a_width;
        put_be(
            &mut out[at..at + self.m_width],
            e.material.map_or(0, |m| m.0 + 1),
        );
        at += self.m_width;
        put_be(
            &mut out[at..at + self.m_width],
            e.lobe.map_or(0, |m| m.0 + 1),
        );
        at += self.m_width;
        &out[..at]
    }
}

fn put_be(out: &mut [u8], v: u32) {
    let n = out.len();
    for (i, b) in out.iter_mut().enumerate() {
        *b = (v >> (8 * (n - 1 - i))) as u8;
    }
}

// ---------------------------------------------------------------------------------------
// Value sets over one slot.

/// A set of slot values as sorted, disjoint, non-adjacent inclusive ranges.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct ValueSet(Vec<(u32, u32)>);

impl ValueSet {
    fn range(lo: u32, hi: u32) -> ValueSet {
        ValueSet(vec![(lo, hi)])
    }
    fn single(v: u32) -> ValueSet {
        ValueSet(vec![(v, v)])
    }
    #[cfg(test)]
    fn empty() -> ValueSet {
        ValueSet(Vec::new())
    }
    fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    fn from_values(mut vs: Vec<u32>) -> ValueSet {
        vs.sort_unstable();
        vs.dedup();
        let mut out: Vec<(u32, u32)> = Vec::new();
        for v in vs {
            match out.last_mut() {
                Some((_, hi)) if *hi + 1 == v => *hi = v,
                _ => out.push((v, v)),
            }
        }
        ValueSet(out)
    }
    fn intersect(&self, other: &ValueSet) -> ValueSet {
        let mut out = Vec::new();
        let (mut i, mut j) = (0, 0);
        while i < self.0.len() && j < other.0.len() {
            let (a0, a1) = self.0[i];
            let (b0, b1) = other.0[j];
            let lo = a0.max(b0);
            let hi = a1.min(b1);
            if lo <= hi {
                out.push((lo, hi));
            }
            if a1 < b1 {
                i += 1;
            } else {
                j += 1;
            }
        }
        ValueSet(out)
    }
    /// The complement within `0..=max`.
    fn complement(&self, max: u32) -> ValueSet {
        let mut out = Vec::new();
        let mut next = 0u64;
        for &(lo, hi) in &self.0 {
            if u64::from(lo) > u64::from(max) {
                break;
            }
            if u64::from(lo) > next {
                out.push((next as u32, lo - 1));
            }
            next = u64::from(hi) + 1;
        }
        if next <= u64::from(max) {
            out.push((next as u32, max));
        }
        ValueSet(out)
    }
}

/// Byte-range sequences for `lo..=hi` written big-endian in `w` bytes.
fn byte_sequences(lo: u32, hi: u32, w: usize, out: &mut Vec<Vec<(u8, u8)>>, prefix: &[(u8, u8)]) {
    if w == 1 {
        let mut s = prefix.to_vec();
        s.push((lo as u8, hi as u8));
        out.push(s);
        return;
    }
    let shift = 8 * (w as u32 - 1);
    let mask: u32 = if shift >= 32 {
        u32::MAX
    } else {
        (1u32 << shift) - 1
    };
    let (lo_h, hi_h) = ((lo >> shift) as u8, (hi >> shift) as u8);
    let (lo_r, hi_r) = (lo & mask, hi & mask);
    let with = |b: u8| {
        let mut p = prefix.to_vec();
        p.push((b, b));
        p
    };
    if lo_h == hi_h {
        byte_sequences(lo_r, hi_r, w - 1, out, &with(lo_h));
        return;
    }
    let mut first = lo_h as u32;
    let mut last = hi_h as u32;
    if lo_r != 0 {
        byte_sequences(lo_r, mask, w - 1, out, &with(lo_h));
        first += 1;
    }
    let tail = hi_r != mask;
    if tail {
        last -= 1;
    }
    if first <= last {
        let mut s = prefix.to_vec();
        s.push((first as u8, last as u8));
        s.extend(std::iter::repeat_n((0u8, 0xffu8), w - 1));
        out.push(s);
    }
    if tail {
        byte_sequences(0, hi_r, w - 1, out, &with(hi_h));
    }
}

fn class(ranges: impl IntoIterator<Item = (u8, u8)>) -> Hir {
    Hir::class(Class::Bytes(ClassBytes::new(
        ranges.into_iter().map(|(a, b)| ClassBytesRange::new(a, b)),
    )))
}

/// The Hir matching one slot whose value is in `set`, in `w` bytes.
fn slot_hir(set: &ValueSet, w: usize) -> Hir {
    if w == 0 {
        // The only value is 0 (no label).
        return if set.0.first().is_some_and(|&(lo, _)| lo == 0) {
            Hir::empty()
        } else {
            Hir::fail()
        };
    }
    let mut seqs = Vec::new();
    for &(lo, hi) in &set.0 {
        byte_sequences(lo, hi, w, &mut seqs, &[]);
    }
    Hir::alternation(
        seqs.into_iter()
            .map(|s| Hir::concat(s.into_iter().map(|r| class([r])).collect()))
            .collect(),
    )
}

// ---------------------------------------------------------------------------------------
// Lowering.

/// Why a label constraint could not be lowered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LowerError {
    /// The conjunction of label clauses on one event expands to too many alternatives.
    TooComplex,
}

/// The most alternatives the label constraints of one event may expand to.
const MAX_PRODUCTS: usize = 4096;

/// One conjunct of a label constraint in disjunctive normal form.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct Product {
    a: ValueSet,
    b: ValueSet,
    c: ValueSet,
}

impl Product {
    fn intersect(&self, o: &Product) -> Product {
        Product {
            a: self.a.intersect(&o.a),
            b: self.b.intersect(&o.b),
            c: self.c.intersect(&o.c),
        }
    }
    fn is_empty(&self) -> bool {
        self.a.is_empty() || self.b.is_empty() || self.c.is_empty()
    }
}

/// The event kinds that share one meaning of labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    /// `C`, `B`: no labels.
    Bare,
    /// `L`: slot A is the light's name.
    Light,
    /// `R`, `T`, `V`, `O`: object, material, lobe.
    Surface,
}

impl Part {
    fn of(t: EventType) -> Part {
        match t {
            EventType::Camera | EventType::Background => Part::Bare,
            EventType::Light => Part::Light,
            _ => Part::Surface,
        }
    }
}

/// Lowers regexes to Hir for one alphabet, collecting label warnings on the way.
pub struct Lowerer<'a> {
    alphabet: &'a Alphabet,
    enc: Encoding,
    pub warnings: Vec<Warning>,
}

impl<'a> Lowerer<'a> {
    pub fn new(alphabet: &'a Alphabet) -> Self {
        Lowerer {
            alphabet,
            enc: Encoding::new(alphabet),
            warnings: Vec::new(),
        }
    }

    pub fn encoding(&self) -> Encoding {
        self.enc
    }

    /// The Hir of a whole-path regex, anchored at the end with `$` (searches are anchored
    /// at the start).
    pub fn lower_path(&mut self, r: &Regex) -> Result<Hir, LowerError> {
        Ok(Hir::concat(vec![self.lower(r)?, Hir::look(Look::End)]))
    }

    pub fn lower(&mut self, r: &Regex) -> Result<Hir, LowerError> {
        Ok(match r {
            Regex::Event(p) => self.lower_event(p)?,
            Regex::Concat(xs) => Hir::concat(
                xs.iter()
                    .map(|x| self.lower(x))
                    .collect::<Result<Vec<_>, _>>()?,
            ),
            Regex::Alt(xs) => Hir::alternation(
                xs.iter()
                    .map(|x| self.lower(x))
                    .collect::<Result<Vec<_>, _>>()?,
            ),
            Regex::Repeat {
                inner, min, max, ..
            } => Hir::repetition(regex_syntax::hir::Repetition {
                min: *min,
                max: *max,
                greedy: true,
                sub: Box::new(self.lower(inner)?),
            }),
        })
    }

    fn lower_event(&mut self, p: &EventPat) -> Result<Hir, LowerError> {
        let mut alts = Vec::new();
        let warnings_before = self.warnings.len();
        let mut any_kind = false;
        // Members of a set that have a kind but whose labels exclude each other.
        let mut dead = Vec::new();
        for t in &p.terms {
            let parts: Vec<Part> = [Part::Bare, Part::Light, Part::Surface]
                .into_iter()
                .filter(|&part| !term_codes(t, part).is_empty())
                .collect();
            any_kind |= !parts.is_empty();
            let (alts_before, term_warnings_before) = (alts.len(), self.warnings.len());
            for c in &t.labels {
                let (LabelClause::AnyOf(refs) | LabelClause::NoneOf(refs)) = c;
                let negated = matches!(c, LabelClause::NoneOf(_));
                for r in refs {
                    self.check_label(r, &parts, negated);
                }
            }
            let has_kind = !parts.is_empty();
            for part in parts {
                self.lower_term_part(t, part, &mut alts)?;
            }
            if has_kind && alts.len() == alts_before && self.warnings.len() == term_warnings_before
            {
                dead.push(t);
            }
        }
        // Kinds that never occur are the parser's warning; labels the log lacks were just
        // warned about. What is left: label constraints that exclude each other.
        const WHY: &str = "an event has one object label, one material and one lobe label, \
                           and an L event one light name";
        if alts.is_empty() && any_kind && self.warnings.len() == warnings_before {
            let mut shown = String::new();
            let _ = crate::lpe::ast::write_event_pat(&mut shown, p, crate::lpe::ast::Dialect::VRay);
            self.warnings.push(Warning {
                span: Some((p.span.start, p.span.end)),
                message: format!("`{shown}` matches no event over the log's labels: {WHY}"),
                expression: None,
            });
        } else if p.terms.len() > 1 && !alts.is_empty() {
            let mut set = String::new();
            let _ = crate::lpe::ast::write_event_pat(&mut set, p, crate::lpe::ast::Dialect::VRay);
            for t in dead {
                let mut shown = String::new();
                let _ = crate::lpe::ast::write_term(&mut shown, t, crate::lpe::ast::Dialect::VRay);
                self.warnings.push(Warning {
                    span: Some((p.span.start, p.span.end)),
                    message: format!(
                        "`{shown}`, a member of the set `{set}`, matches no event over the \
                         log's labels: {WHY}"
                    ),
                    expression: None,
                });
            }
        }
        Ok(Hir::alternation(alts))
    }

    fn domain(&self, part: Part) -> Product {
        let zero = ValueSet::single(0);
        match part {
            Part::Bare => Product {
                a: zero.clone(),
                b: zero.clone(),
                c: zero,
            },
            Part::Light => Product {
                a: ValueSet::range(0, self.enc.lights),
                b: zero.clone(),
                c: zero,
            },
            Part::Surface => Product {
                a: ValueSet::range(0, self.enc.objects),
                b: ValueSet::range(0, self.enc.materials),
                c: ValueSet::range(0, self.enc.materials),
            },
        }
    }

    /// The values slot A/B/C must take for `r` to hold, as (A, material) sets: the label
    /// holds when A ∈ first, or B ∈ second, or C ∈ second.
    fn ref_values(&self, r: &LabelRef, part: Part) -> (Vec<u32>, Vec<u32>) {
        let a = self.alphabet;
        let obj = a.objects.get(&r.name).map(|i| i + 1);
        let light = a.lights.get(&r.name).map(|i| i + 1);
        let mat = a.materials.get(&r.name).map(|i| i + 1);
        let slot_a = match part {
            Part::Light => light,
            _ => obj,
        };
        match r.ns {
            LabelNs::ObjectOrLight => (slot_a.into_iter().collect(), vec![]),
            LabelNs::Material => (vec![], mat.into_iter().collect()),
            LabelNs::Any => (slot_a.into_iter().collect(), mat.into_iter().collect()),
        }
    }

    fn clause_products(&self, c: &LabelClause, part: Part, dom: &Product) -> Vec<Product> {
        match c {
            LabelClause::AnyOf(refs) => {
                let mut out = Vec::new();
                for r in refs {
                    let (av, mv) = self.ref_values(r, part);
                    if !av.is_empty() {
                        out.push(Product {
                            a: ValueSet::from_values(av).intersect(&dom.a),
                            ..dom.clone()
                        });
                    }
                    if !mv.is_empty() {
                        let m = ValueSet::from_values(mv);
                        out.push(Product {
                            b: m.intersect(&dom.b),
                            ..dom.clone()
                        });
                        out.push(Product {
                            c: m.intersect(&dom.c),
                            ..dom.clone()
                        });
                    }
                }
                out
            }
            LabelClause::NoneOf(refs) => {
                let (mut av, mut mv) = (Vec::new(), Vec::new());
                for r in refs {
                    let (a, m) = self.ref_values(r, part);
                    av.extend(a);
                    mv.extend(m);
                }
                let m = ValueSet::from_values(mv);
                vec![Product {
                    a: ValueSet::from_values(av)
                        .complement(u32::MAX)
                        .intersect(&dom.a),
                    b: m.complement(u32::MAX).intersect(&dom.b),
                    c: m.complement(u32::MAX).intersect(&dom.c),
                }]
            }
        }
    }

    fn lower_term_part(
        &mut self,
        t: &EventTerm,
        part: Part,
        alts: &mut Vec<Hir>,
    ) -> Result<(), LowerError> {
        let codes = term_codes(t, part);
        if codes.is_empty() {
            return Ok(());
        }
        let dom = self.domain(part);
        let mut products = vec![dom.clone()];
        for c in &t.labels {
            let cp = self.clause_products(c, part, &dom);
            let mut next = Vec::new();
            for p in &products {
                for q in &cp {
                    let r = p.intersect(q);
                    if !r.is_empty() && !next.contains(&r) {
                        next.push(r);
                    }
                }
            }
            if next.len() > MAX_PRODUCTS {
                return Err(LowerError::TooComplex);
            }
            products = next;
        }
        let code_class = class(codes.iter().map(|&c| (c, c)));
        for p in products {
            alts.push(Hir::concat(vec![
                code_class.clone(),
                slot_hir(&p.a, self.enc.a_width),
                slot_hir(&p.b, self.enc.m_width),
                slot_hir(&p.c, self.enc.m_width),
            ]));
        }
        Ok(())
    }

    fn warn(&mut self, r: &LabelRef, message: String) {
        let w = Warning {
            span: Some((r.span.start, r.span.end)),
            message,
            expression: None,
        };
        if !self.warnings.contains(&w) {
            self.warnings.push(w);
        }
    }

    /// Warns about labels the alphabet does not have for the event kinds `parts` of the
    /// term they constrain, or that the tables suggest reading otherwise.
    fn check_label(&mut self, r: &LabelRef, parts: &[Part], negated: bool) {
        let a = self.alphabet;
        let name = r.name.as_str();
        let is_obj = a.objects.get(name).is_some();
        let is_light = a.lights.get(name).is_some();
        let is_mat = a.materials.get(name).is_some();
        let surface = parts.contains(&Part::Surface);
        let light = parts.contains(&Part::Light);
        let effect = if negated {
            "so it excludes nothing"
        } else {
            "so it matches nothing"
        };
        match (r.ns, r.spelling) {
            (LabelNs::Material, _) if !surface => {} // the parser warned: no such event kind
            (LabelNs::Material, LabelSpelling::MPrefix) => {
                let whole = format!("m{name}");
                let whole_obj = a.objects.get(&whole).is_some() || a.lights.get(&whole).is_some();
                if is_mat && whole_obj {
                    self.warn(
                        r,
                        format!(
                            "'{whole}' is read as material label `{name}` (V-Ray's m prefix); \
                             the log also has an object or light label `{whole}`: write o'{whole}' \
                             for that one, or m'{name}' to silence this warning"
                        ),
                    );
                } else if !is_mat && whole_obj {
                    self.warn(
                        r,
                        format!(
                            "'{whole}' is read as material label `{name}` (V-Ray's m prefix), \
                             which the log does not have, {effect}; it has an object or light \
                             label `{whole}`: write o'{whole}' to mean it"
                        ),
                    );
                } else if !is_mat {
                    let near = self.nearest(name);
                    self.warn(
                        r,
                        format!(
                            "material label `{name}` (written '{whole}') is in no label table \
                             of the log, {effect}{near}"
                        ),
                    );
                }
            }
            (LabelNs::Material, _) if !is_mat => {
                let near = self.nearest(name);
                self.warn(
                    r,
                    format!(
                        "material label `{name}` is in no label table of the log, {effect}{near}"
                    ),
                );
            }
            (LabelNs::Material, _) => {}
            (LabelNs::ObjectOrLight, _) => {
                if (surface && is_obj) || (light && is_light) {
                    return;
                }
                let msg = if light && !surface && is_obj {
                    format!(
                        "on an L event a label is the light's name, and the log has no light \
                         named `{name}` ({effect}); `{name}` is an object label: to select \
                         paths that hit that object write it on a scattering or O event"
                    )
                } else if surface && !light && is_light {
                    format!(
                        "`{name}` is a light's name, not an object label, {effect} here: \
                         write <L'{name}'> for paths that end at that light"
                    )
                } else if is_mat {
                    format!(
                        "no object label or light is named `{name}`, {effect}; \
                         the log has a material label `{name}`: write 'm{name}' (or m'{name}')"
                    )
                } else {
                    let near = self.nearest(name);
                    format!("label `{name}` is in no label table of the log, {effect}{near}")
                };
                self.warn(r, msg);
            }
            (LabelNs::Any, _) => {
                if (surface && (is_obj || is_mat)) || (light && is_light) {
                    return;
                }
                let near = self.nearest(name);
                self.warn(
                    r,
                    format!("label `{name}` is in no label table of the log, {effect}{near}"),
                );
            }
        }
    }

    /// "; nearest known labels: …" or a summary of the tables.
    fn nearest(&self, name: &str) -> String {
        nearest_labels(self.alphabet, name)
    }
}

/// The kind bytes of the (type, scattering) pairs of `t` in `part` that the model has.
fn term_codes(t: &EventTerm, part: Part) -> Vec<u8> {
    t.types
        .iter()
        .filter(|&ty| Part::of(ty) == part)
        .flat_map(|ty| {
            t.scatters
                .iter()
                .filter(move |&s| is_valid_kind(ty, s))
                .map(move |s| Encoding::code(ty, s))
        })
        .collect()
}

/// A suffix for warnings naming the known labels nearest to `name`.
pub fn nearest_labels(a: &Alphabet, name: &str) -> String {
    let mut cands: Vec<(f64, String)> = Vec::new();
    for (kind, table, prefix) in [
        ("object", &a.objects, ""),
        ("material", &a.materials, "m"),
        ("light", &a.lights, ""),
    ] {
        for n in table.names() {
            // Jaro-Winkler favours shared prefixes; Damerau-Levenshtein catches
            // transpositions such as `kye` for `key`.
            let jw = strsim::jaro_winkler(name, n);
            let dl = strsim::normalized_damerau_levenshtein(name, n);
            let score = jw.max(dl);
            if jw >= 0.7 || dl >= 0.5 {
                cands.push((score, format!("{kind} '{prefix}{n}'")));
            }
        }
    }
    cands.sort_by(|x, y| y.0.total_cmp(&x.0).then_with(|| x.1.cmp(&y.1)));
    cands.truncate(3);
    if cands.is_empty() {
        let n =
            |k: usize, one: &str, many: &str| format!("{k} {}", if k == 1 { one } else { many });
        format!(
            " (the log has {}, {} and {})",
            n(a.objects.len(), "object label", "object labels"),
            n(a.materials.len(), "material label", "material labels"),
            n(a.lights.len(), "light", "lights")
        )
    } else {
        let list: Vec<String> = cands.into_iter().map(|c| c.1).collect();
        format!("; nearest known labels: {}", list.join(", "))
    }
}

/// The universe of complement: every complete path `C (R|T|V)* (L|O|B)`.
pub fn universe_regex() -> Regex {
    let term = |types: &[EventType]| {
        let mut ts = TypeSet::EMPTY;
        for &t in types {
            ts.insert(t);
        }
        Regex::Event(EventPat {
            terms: vec![EventTerm {
                types: ts,
                scatters: ScatterSet::ALL,
                labels: vec![],
            }],
            span: Default::default(),
        })
    };
    Regex::Concat(vec![
        term(&[EventType::Camera]),
        Regex::Repeat {
            inner: Box::new(term(&[
                EventType::Reflect,
                EventType::Transmit,
                EventType::Volume,
            ])),
            min: 0,
            max: None,
            span: Default::default(),
        },
        term(&[EventType::Light, EventType::Emissive, EventType::Background]),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(bytes: &[u8]) -> u32 {
        bytes.iter().fold(0, |v, &b| (v << 8) | b as u32)
    }

    fn in_seqs(seqs: &[Vec<(u8, u8)>], bytes: &[u8]) -> bool {
        seqs.iter().any(|s| {
            s.len() == bytes.len()
                && s.iter()
                    .zip(bytes)
                    .all(|(&(lo, hi), &b)| lo <= b && b <= hi)
        })
    }

    #[test]
    fn byte_sequences_cover_exactly_the_range() {
        for (lo, hi) in [
            (0u32, 0u32),
            (3, 700),
            (255, 256),
            (1, 65535),
            (256, 511),
            (300, 300),
        ] {
            let mut seqs = Vec::new();
            byte_sequences(lo, hi, 2, &mut seqs, &[]);
            for v in 0..=1000u32.max(hi + 2).min(65535) {
                let bytes = [(v >> 8) as u8, v as u8];
                assert_eq!(
                    in_seqs(&seqs, &bytes),
                    (lo..=hi).contains(&v),
                    "{lo}..={hi} at {v}"
                );
                assert_eq!(decode(&bytes), v);
            }
        }
    }

    #[test]
    fn value_set_complement() {
        let s = ValueSet::from_values(vec![0, 2, 3, 7]);
        assert_eq!(s.complement(8).0, vec![(1, 1), (4, 6), (8, 8)]);
        assert_eq!(ValueSet::single(0).complement(0).0, vec![]);
        assert_eq!(ValueSet::empty().complement(5).0, vec![(0, 5)]);
        assert_eq!(
            ValueSet::range(0, 9).complement(u32::MAX).0,
            vec![(10, u32::MAX)]
        );
        assert_eq!(ValueSet::range(10, 20).complement(5).0, vec![(0, 5)]);
        assert_eq!(ValueSet::range(0, u32::MAX).complement(u32::MAX).0, vec![]);
    }

    #[test]
    fn widths() {
        let mut a = Alphabet::new();
        assert_eq!(Encoding::new(&a).event_len(), 1);
        for i in 0..1000 {
            a.objects.intern(&format!("o{i}"));
        }
        a.materials.intern("m");
        let e = Encoding::new(&a);
        assert_eq!((e.a_width, e.m_width), (2, 1));
    }
}

/// Prints a Hir as a `(?-u)` pattern with every byte as `\xNN`, so that event bytes never
/// print as stray whitespace or punctuation. `regex_syntax` reads it back to the same Hir.
pub fn print_byte_pattern(hir: &Hir) -> String {
    let mut s = String::from("(?-u)");
    write_hir(&mut s, hir);
    s
}

fn write_hir(s: &mut String, hir: &Hir) {
    use regex_syntax::hir::HirKind;
    use std::fmt::Write as _;
    match hir.kind() {
        HirKind::Empty => s.push_str("(?:)"),
        HirKind::Literal(lit) => {
            for b in lit.0.iter() {
                let _ = write!(s, "\\x{b:02X}");
            }
        }
        HirKind::Class(c) => {
            // regex-syntax turns all-ASCII byte classes into Unicode classes: print both
            // kinds as byte ranges.
            let ranges: Vec<(u32, u32)> = match c {
                Class::Bytes(b) => b
                    .ranges()
                    .iter()
                    .map(|r| (u32::from(r.start()), u32::from(r.end())))
                    .collect(),
                Class::Unicode(u) => u
                    .ranges()
                    .iter()
                    .map(|r| (u32::from(r.start()), u32::from(r.end())))
                    .collect(),
            };
            let byte = |v: u32| {
                if v <= 0xFF {
                    format!("\\x{v:02X}")
                } else {
                    format!("\\x{{{v:X}}}")
                }
            };
            if ranges.len() == 1 && ranges[0].0 == ranges[0].1 {
                s.push_str(&byte(ranges[0].0));
            } else {
                s.push('[');
                for &(lo, hi) in &ranges {
                    if lo == hi {
                        s.push_str(&byte(lo));
                    } else {
                        let _ = write!(s, "{}-{}", byte(lo), byte(hi));
                    }
                }
                if ranges.is_empty() {
                    // An empty class matches nothing; regex syntax has no literal for it.
                    s.push_str("^\\x00-\\xFF");
                }
                s.push(']');
            }
        }
        HirKind::Look(Look::End) => s.push_str("\\z"),
        HirKind::Look(_) => s.push_str(&hir.to_string()),
        HirKind::Repetition(r) => {
            s.push_str("(?:");
            write_hir(s, &r.sub);
            s.push(')');
            match (r.min, r.max) {
                (0, None) => s.push('*'),
                (1, None) => s.push('+'),
                (0, Some(1)) => s.push('?'),
                (n, None) => {
                    let _ = write!(s, "{{{n},}}");
                }
                (n, Some(m)) if n == m => {
                    let _ = write!(s, "{{{n}}}");
                }
                (n, Some(m)) => {
                    let _ = write!(s, "{{{n},{m}}}");
                }
            }
        }
        HirKind::Capture(c) => write_hir(s, &c.sub),
        HirKind::Concat(xs) => {
            for x in xs {
                write_hir(s, x);
            }
        }
        HirKind::Alternation(xs) => {
            s.push_str("(?:");
            for (i, x) in xs.iter().enumerate() {
                if i > 0 {
                    s.push('|');
                }
                write_hir(s, x);
            }
            s.push(')');
        }
    }
}

#[cfg(test)]
mod print_tests {
    use super::*;
    use crate::lpe::ast::Dialect;

    #[test]
    fn byte_patterns_read_back_to_the_same_language() {
        let mut a = Alphabet::new();
        for i in 0..300 {
            a.objects.intern(&format!("o{i}"));
        }
        a.materials.intern("red");
        a.lights.intern("key");
        for text in [
            "C<RD>L",
            "C<RD'o7'>.*[OB]",
            "C.[^'o1''o299'].+<L'key'>",
            "C.'mred'{2,5}L",
            "C<R[GS]>?T*B",
        ] {
            let expr = crate::lpe::parse::parse(text, Dialect::VRay).unwrap().expr;
            let crate::lpe::ast::PathExpr::Path(r) = expr else {
                panic!("plain")
            };
            let hir = Lowerer::new(&a).lower_path(&r).unwrap();
            let printed = print_byte_pattern(&hir);
            assert!(printed.is_ascii());
            // Every byte is written as an escape: no stray literal characters.
            let stripped = printed
                .replace("(?-u)", "")
                .replace("(?:", "")
                .replace("\\z", "");
            assert!(
                stripped
                    .split("\\x")
                    .skip(1)
                    .all(|chunk| chunk.len() >= 2
                        && chunk[..2].chars().all(|c| c.is_ascii_hexdigit())),
                "{printed}"
            );
            assert!(
                stripped
                    .chars()
                    .all(|c| c.is_ascii_hexdigit() || "\\x[]-|)*+?{},^".contains(c)),
                "{text}: {printed}"
            );
            let back = regex_syntax::ParserBuilder::new()
                .utf8(false)
                .build()
                .parse(&printed)
                .unwrap_or_else(|e| panic!("{text}: {printed}: {e}"));
            // Same language: the canonical Hir printers agree.
            assert_eq!(back.to_string(), hir.to_string(), "{text}");
        }
    }
}

#[cfg(test)]
mod warning_tests {
    use super::*;
    use crate::lpe::ast::Dialect;

    fn warnings_of(text: &str) -> Vec<String> {
        let mut a = Alphabet::new();
        a.objects.intern("back");
        a.objects.intern("floor");
        a.lights.intern("key");
        let expr = crate::lpe::parse::parse(text, Dialect::VRay).unwrap().expr;
        let crate::lpe::ast::PathExpr::Path(r) = expr else {
            panic!("plain")
        };
        let mut low = Lowerer::new(&a);
        low.lower_path(&r).unwrap();
        low.warnings.into_iter().map(|w| w.message).collect()
    }

    /// A member whose labels exclude each other is warned about like the same alternative
    /// of an alternation; a set of only such members is printed as a set.
    #[test]
    fn a_set_member_that_never_matches_is_warned_about() {
        let w = warnings_of("C[<RD'back'> <R>]'floor'.*");
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].contains(
                "`<RD'back''floor'>`, a member of the set `[<RD'back''floor'> <R.'floor'>]`"
            ),
            "{w:?}"
        );
        let w = warnings_of("C[<RD'back'> <RG'back'>]'floor'.*");
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].starts_with("`[<RD'back''floor'> <RG'back''floor'>]` matches no event"),
            "{w:?}"
        );
        assert!(warnings_of("C[<RD'back'> <R>].*").is_empty());
    }
}
