//! The shared vocabulary of the tracer, the log and the LPE compiler: events, scattering
//! types, labels and the label alphabet.
//!
//! An event string is one contribution's path, camera first: `C`, then scattering events
//! (`R`/`T`/`V` with a scattering type), then exactly one terminator (`L`, `O` or `B`).
//!
//! Labels are interned per kind in an [`Alphabet`]: object labels, material labels (which
//! also hold lobe labels such as `coat` and `sheen`, as in V-Ray's material namespace) and
//! light names. Each event carries at most one object label, one material label and one
//! lobe label; an `L` event carries its light's name instead.
//!
//! Text form (used by `pathlog check` and printed everywhere): `C<RD'floor''mwhite'><TS><L'key'>B`.
//! Inside `<…>` come the type, the scattering type (for `R`/`T`/`V`), then labels:
//! `'x'` is the object label (the light name on `L`), `'mx'` a material label (V-Ray's `m`
//! prefix); the first material label is the material, a second one the lobe. `o'x'` and
//! `m'x'` name the object or material label explicitly (needed for object labels that begin
//! with `m`). An event without scattering type or labels may be written bare (`C`, `L`,
//! `O`, `B`; `L'key'` is also accepted); scattering events always need `<…>`.

use std::collections::HashMap;
use std::fmt;

use crate::diag::ParseError;

/// The type of an event (the first slot of `<…>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[repr(u8)]
pub enum EventType {
    /// `C`: the camera, always the first event.
    Camera = 0,
    /// `R`: reflection.
    Reflect = 1,
    /// `T`: transmission.
    Transmit = 2,
    /// `V`: volume scattering.
    Volume = 3,
    /// `L`: a light source (sampled by next-event estimation or hit).
    Light = 4,
    /// `O`: an emissive object that is not a light.
    Emissive = 5,
    /// `B`: the background / environment.
    Background = 6,
}

impl EventType {
    pub const ALL: [EventType; 7] = [
        EventType::Camera,
        EventType::Reflect,
        EventType::Transmit,
        EventType::Volume,
        EventType::Light,
        EventType::Emissive,
        EventType::Background,
    ];

    pub fn from_char(c: char) -> Option<EventType> {
        Some(match c {
            'C' => EventType::Camera,
            'R' => EventType::Reflect,
            'T' => EventType::Transmit,
            'V' => EventType::Volume,
            'L' => EventType::Light,
            'O' => EventType::Emissive,
            'B' => EventType::Background,
            _ => return None,
        })
    }

    pub fn as_char(self) -> char {
        b"CRTVLOB"[self as usize] as char
    }

    /// `L`, `O` and `B` end a path.
    pub fn is_terminator(self) -> bool {
        matches!(
            self,
            EventType::Light | EventType::Emissive | EventType::Background
        )
    }

    /// `R`, `T` and `V` carry a scattering type; the others never do.
    pub fn has_scatter(self) -> bool {
        matches!(
            self,
            EventType::Reflect | EventType::Transmit | EventType::Volume
        )
    }

    /// Which label slots an event of this type can carry.
    pub fn carries_object_labels(self) -> bool {
        matches!(
            self,
            EventType::Reflect | EventType::Transmit | EventType::Volume | EventType::Emissive
        )
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

/// The scattering type of an event (the second slot of `<…>`).
///
/// Volume events carry the scattering type of their phase function: `D` for isotropic,
/// `G` for anisotropic (Henyey–Greenstein with g ≠ 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[repr(u8)]
pub enum Scatter {
    /// No scattering type (`C`, `L`, `O`, `B`).
    None = 0,
    /// `D`: diffuse.
    Diffuse = 1,
    /// `G`: glossy (rough, lobed).
    Glossy = 2,
    /// `S`: singular (delta: mirror, smooth glass).
    Singular = 3,
    /// `s`: straight, passes through without changing direction (only with `T`).
    Straight = 4,
}

impl Scatter {
    pub const ALL: [Scatter; 5] = [
        Scatter::None,
        Scatter::Diffuse,
        Scatter::Glossy,
        Scatter::Singular,
        Scatter::Straight,
    ];
    /// The four scattering types that can be written.
    pub const WRITTEN: [Scatter; 4] = [
        Scatter::Diffuse,
        Scatter::Glossy,
        Scatter::Singular,
        Scatter::Straight,
    ];

    pub fn from_char(c: char) -> Option<Scatter> {
        Some(match c {
            'D' => Scatter::Diffuse,
            'G' => Scatter::Glossy,
            'S' => Scatter::Singular,
            's' => Scatter::Straight,
            _ => return None,
        })
    }

    /// The letter, or `None` for [`Scatter::None`].
    pub fn as_char(self) -> Option<char> {
        match self {
            Scatter::None => None,
            Scatter::Diffuse => Some('D'),
            Scatter::Glossy => Some('G'),
            Scatter::Singular => Some('S'),
            Scatter::Straight => Some('s'),
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

/// Whether a (type, scattering) pair is one the tracer can produce.
pub fn is_valid_kind(ty: EventType, scatter: Scatter) -> bool {
    match ty {
        EventType::Reflect => matches!(
            scatter,
            Scatter::Diffuse | Scatter::Glossy | Scatter::Singular
        ),
        EventType::Transmit => scatter != Scatter::None,
        EventType::Volume => matches!(scatter, Scatter::Diffuse | Scatter::Glossy),
        _ => scatter == Scatter::None,
    }
}

macro_rules! label_id {
    ($(#[$m:meta])* $name:ident) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
        pub struct $name(pub u32);
        impl $name {
            pub fn index(self) -> usize {
                self.0 as usize
            }
        }
    };
}

label_id!(
    /// An index into [`Alphabet::objects`].
    ObjectId
);
label_id!(
    /// An index into [`Alphabet::materials`] (material and lobe labels).
    MaterialId
);
label_id!(
    /// An index into [`Alphabet::lights`].
    LightId
);

/// One event of a path: type, scattering type and labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Event {
    pub ty: EventType,
    pub scatter: Scatter,
    /// The object label (scattering events and `O`).
    pub object: Option<ObjectId>,
    /// The material label (scattering events and `O`).
    pub material: Option<MaterialId>,
    /// The lobe label of a layered material (`coat`, `sheen`), in the material namespace.
    pub lobe: Option<MaterialId>,
    /// The light's name (`L` only).
    pub light: Option<LightId>,
}

impl Event {
    /// An event with no labels.
    pub fn new(ty: EventType, scatter: Scatter) -> Event {
        Event {
            ty,
            scatter,
            object: None,
            material: None,
            lobe: None,
            light: None,
        }
    }

    pub fn camera() -> Event {
        Event::new(EventType::Camera, Scatter::None)
    }

    pub fn background() -> Event {
        Event::new(EventType::Background, Scatter::None)
    }

    pub fn light(light: Option<LightId>) -> Event {
        Event {
            light,
            ..Event::new(EventType::Light, Scatter::None)
        }
    }

    /// The material-namespace labels of the event (material, then lobe).
    pub fn material_labels(&self) -> impl Iterator<Item = MaterialId> {
        self.material.into_iter().chain(self.lobe)
    }

    /// Checks the event against the rules of the event model.
    pub fn validate(&self) -> Result<(), String> {
        if !is_valid_kind(self.ty, self.scatter) {
            return Err(match (self.ty.has_scatter(), self.scatter.as_char()) {
                (true, None) => format!(
                    "a {} event needs a scattering type (D, G, S{})",
                    self.ty.as_char(),
                    if self.ty == EventType::Transmit {
                        " or s"
                    } else {
                        ""
                    }
                ),
                (true, Some(s)) => format!(
                    "{}{s} is not an event the model has ({})",
                    self.ty.as_char(),
                    match self.ty {
                        EventType::Reflect => "straight scattering `s` only occurs with T",
                        _ => "volume events are D (isotropic) or G (anisotropic)",
                    }
                ),
                (false, _) => format!("{} events have no scattering type", self.ty.as_char()),
            });
        }
        if self.light.is_some() && self.ty != EventType::Light {
            return Err("only L events carry a light name".into());
        }
        let has_surface_labels =
            self.object.is_some() || self.material.is_some() || self.lobe.is_some();
        if has_surface_labels && !self.ty.carries_object_labels() {
            return Err(format!(
                "{} events carry no object or material labels",
                self.ty.as_char()
            ));
        }
        if self.lobe.is_some() && self.material.is_none() {
            return Err("a lobe label needs a material label before it".into());
        }
        Ok(())
    }
}

/// An interned table of label names of one kind. Ids are dense, in insertion order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LabelTable {
    names: Vec<String>,
    index: HashMap<String, u32>,
}

impl LabelTable {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn from_names<I: IntoIterator<Item = S>, S: Into<String>>(names: I) -> Self {
        let mut t = Self::new();
        for n in names {
            t.intern(&n.into());
        }
        t
    }

    /// The id of `name`, adding it if new.
    pub fn intern(&mut self, name: &str) -> u32 {
        if let Some(&id) = self.index.get(name) {
            return id;
        }
        let id = u32::try_from(self.names.len()).expect("more than 2^32 labels");
        self.names.push(name.to_string());
        self.index.insert(name.to_string(), id);
        id
    }

    pub fn get(&self, name: &str) -> Option<u32> {
        self.index.get(name).copied()
    }

    pub fn name(&self, id: u32) -> Option<&str> {
        self.names.get(id as usize).map(String::as_str)
    }

    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }
}

/// The label tables of one log (or of the paths given on a command line). DFAs are built
/// over exactly these labels.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Alphabet {
    pub objects: LabelTable,
    pub materials: LabelTable,
    pub lights: LabelTable,
}

impl Alphabet {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn object_name(&self, id: ObjectId) -> &str {
        self.objects.name(id.0).unwrap_or("?")
    }

    pub fn material_name(&self, id: MaterialId) -> &str {
        self.materials.name(id.0).unwrap_or("?")
    }

    pub fn light_name(&self, id: LightId) -> &str {
        self.lights.name(id.0).unwrap_or("?")
    }
}

/// A whole path, camera first. Built with [`EventString::parse`] or by a tracer.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub struct EventString(pub Vec<Event>);

impl EventString {
    pub fn events(&self) -> &[Event] {
        &self.0
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Checks that this is a complete path: `C`, scattering events, one terminator.
    pub fn validate(&self) -> Result<(), (usize, String)> {
        let ev = &self.0;
        if ev.is_empty() {
            return Err((
                0,
                "a path needs at least C and a terminator (L, O or B)".into(),
            ));
        }
        for (i, e) in ev.iter().enumerate() {
            e.validate().map_err(|m| (i, m))?;
            if i == 0 && e.ty != EventType::Camera {
                return Err((0, "a path begins with the camera event C".into()));
            }
            if i > 0 && e.ty == EventType::Camera {
                return Err((i, "the camera event C only begins a path".into()));
            }
            if e.ty.is_terminator() && i + 1 != ev.len() {
                return Err((
                    i,
                    format!("{} ends a path; nothing may follow it", e.ty.as_char()),
                ));
            }
        }
        if !ev[ev.len() - 1].ty.is_terminator() {
            return Err((
                ev.len() - 1,
                "a path ends with a terminator: L, O or B".into(),
            ));
        }
        Ok(())
    }

    /// Parses a complete path in LPE notation, interning its labels into `alphabet`.
    pub fn parse(text: &str, alphabet: &mut Alphabet) -> Result<EventString, ParseError> {
        PathParser::new(text, alphabet).parse()
    }

    /// Prints the path in the notation [`EventString::parse`] reads.
    pub fn display<'a>(&'a self, alphabet: &'a Alphabet) -> DisplayPath<'a> {
        DisplayPath {
            path: self,
            alphabet,
        }
    }
}

/// Writes a label so that [`EventString::parse`] and the LPE parser read it back as the same
/// namespace: object labels that begin with `m` need the explicit `o'…'` form.
pub fn write_label(f: &mut impl fmt::Write, namespace: LabelKind, name: &str) -> fmt::Result {
    match namespace {
        LabelKind::Object if name.starts_with('m') && name.len() > 1 => write!(f, "o'{name}'"),
        LabelKind::Object | LabelKind::Light => write!(f, "'{name}'"),
        LabelKind::Material => write!(f, "'m{name}'"),
    }
}

/// The namespace of a label.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum LabelKind {
    Object,
    Material,
    Light,
}

pub struct DisplayPath<'a> {
    path: &'a EventString,
    alphabet: &'a Alphabet,
}

impl fmt::Display for DisplayPath<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for e in &self.path.0 {
            write_event(f, e, self.alphabet)?;
        }
        Ok(())
    }
}

/// Writes one event in path notation.
pub fn write_event(f: &mut impl fmt::Write, e: &Event, a: &Alphabet) -> fmt::Result {
    let bare = e.scatter == Scatter::None
        && e.object.is_none()
        && e.material.is_none()
        && e.light.is_none();
    if bare {
        return f.write_char(e.ty.as_char());
    }
    f.write_char('<')?;
    f.write_char(e.ty.as_char())?;
    if let Some(s) = e.scatter.as_char() {
        f.write_char(s)?;
    }
    if let Some(o) = e.object {
        write_label(f, LabelKind::Object, a.object_name(o))?;
    }
    for m in e.material_labels() {
        write_label(f, LabelKind::Material, a.material_name(m))?;
    }
    if let Some(l) = e.light {
        write_label(f, LabelKind::Light, a.light_name(l))?;
    }
    f.write_char('>')
}

/// The text of a quoted label whose opening `'` is at `chars[quote]`, and the position after
/// its closing quote; `None` when it is not closed. Shared by the path and LPE parsers.
pub(crate) fn scan_quoted(chars: &[char], quote: usize) -> Option<(String, usize)> {
    let body = quote + 1;
    let close = body + chars.get(body..)?.iter().position(|&c| c == '\'')?;
    Some((chars[body..close].iter().collect(), close + 1))
}

struct PathParser<'a> {
    text: &'a str,
    chars: Vec<char>,
    pos: usize,
    alphabet: &'a mut Alphabet,
}

impl<'a> PathParser<'a> {
    fn new(text: &'a str, alphabet: &'a mut Alphabet) -> Self {
        PathParser {
            text,
            chars: text.chars().collect(),
            pos: 0,
            alphabet,
        }
    }

    fn err(&self, start: usize, end: usize, msg: impl Into<String>) -> ParseError {
        ParseError::new("path", self.text, start, end, msg)
    }

    fn skip_ws(&mut self) {
        while self.pos < self.chars.len() && self.chars[self.pos].is_whitespace() {
            self.pos += 1;
        }
    }

    fn peek(&self) -> Option<char> {
        self.chars.get(self.pos).copied()
    }

    fn parse(mut self) -> Result<EventString, ParseError> {
        let mut events = Vec::new();
        let mut starts = Vec::new();
        loop {
            self.skip_ws();
            let Some(c) = self.peek() else { break };
            let start = self.pos;
            let ev = match c {
                '<' => self.bracketed()?,
                c if EventType::from_char(c).is_some() => {
                    let ty = EventType::from_char(c).expect("checked");
                    self.pos += 1;
                    if ty.has_scatter() {
                        return Err(self.err(
                            start,
                            self.pos,
                            format!(
                                "a {c} event needs its scattering type: write it as <{c}D>, <{c}G>, <{c}S>{}",
                                if ty == EventType::Transmit { " or <Ts>" } else { "" }
                            ),
                        ));
                    }
                    let mut e = Event::new(ty, Scatter::None);
                    // A bare L may be followed by its light name: L'key'.
                    if ty == EventType::Light && self.peek() == Some('\'') {
                        let (name, _, _) = self.quoted()?;
                        e.light = Some(LightId(self.alphabet.lights.intern(&name)));
                    }
                    e
                }
                _ => {
                    return Err(self.err(
                        start,
                        start + 1,
                        format!(
                            "unexpected `{c}` in a path: expected an event (C, <RD…>, <T…>, <V…>, L, O, B)"
                        ),
                    ));
                }
            };
            starts.push((start, self.pos));
            events.push(ev);
        }
        let path = EventString(events);
        if let Err((i, msg)) = path.validate() {
            let (s, e) = starts
                .get(i)
                .copied()
                .unwrap_or((self.chars.len(), self.chars.len()));
            return Err(self.err(s, e, msg));
        }
        Ok(path)
    }

    /// `'name'` at the cursor; returns the name and its span.
    fn quoted(&mut self) -> Result<(String, usize, usize), ParseError> {
        let start = self.pos;
        debug_assert_eq!(self.peek(), Some('\''));
        let Some((name, end)) = scan_quoted(&self.chars, start) else {
            return Err(self.err(
                start,
                self.chars.len(),
                "unterminated label: expected a closing `'`",
            ));
        };
        self.pos = end;
        if name.is_empty() {
            return Err(self.err(start, self.pos, "empty label ''"));
        }
        Ok((name, start, self.pos))
    }

    fn bracketed(&mut self) -> Result<Event, ParseError> {
        let open = self.pos;
        self.pos += 1;
        self.skip_ws();
        let ty_pos = self.pos;
        let ty = match self.peek().and_then(EventType::from_char) {
            Some(t) => t,
            None => {
                return Err(self.err(
                    ty_pos,
                    ty_pos + 1,
                    "expected an event type (C R T V L O B) after `<`",
                ));
            }
        };
        self.pos += 1;
        self.skip_ws();
        let mut scatter = Scatter::None;
        if let Some(s) = self.peek().and_then(Scatter::from_char) {
            scatter = s;
            self.pos += 1;
        }
        let mut e = Event::new(ty, scatter);
        loop {
            self.skip_ws();
            match self.peek() {
                Some('>') => {
                    self.pos += 1;
                    break;
                }
                Some('\'') => {
                    let (name, s, end) = self.quoted()?;
                    if ty == EventType::Light {
                        if e.light.is_some() {
                            return Err(self.err(s, end, "an L event has one light name"));
                        }
                        e.light = Some(LightId(self.alphabet.lights.intern(&name)));
                    } else if let Some(m) = name.strip_prefix('m').filter(|m| !m.is_empty()) {
                        self.add_material(&mut e, m, s, end)?;
                    } else {
                        self.add_object(&mut e, &name, s, end)?;
                    }
                }
                Some(p @ ('o' | 'm')) if self.chars.get(self.pos + 1) == Some(&'\'') => {
                    self.pos += 1;
                    let (name, s, end) = self.quoted()?;
                    if p == 'o' && ty == EventType::Light {
                        // `o'x'` is the object/light namespace: on L, the light's name.
                        if e.light.is_some() {
                            return Err(self.err(s - 1, end, "an L event has one light name"));
                        }
                        e.light = Some(LightId(self.alphabet.lights.intern(&name)));
                    } else if p == 'o' {
                        self.add_object(&mut e, &name, s - 1, end)?;
                    } else {
                        self.add_material(&mut e, &name, s - 1, end)?;
                    }
                }
                Some(c) => {
                    return Err(self.err(
                        self.pos,
                        self.pos + 1,
                        format!("unexpected `{c}` inside <…>: expected a label 'name' or `>`"),
                    ));
                }
                None => {
                    return Err(self.err(open, self.chars.len(), "unclosed `<`: expected `>`"));
                }
            }
        }
        Ok(e)
    }

    fn add_object(
        &mut self,
        e: &mut Event,
        name: &str,
        s: usize,
        end: usize,
    ) -> Result<(), ParseError> {
        if e.object.is_some() {
            return Err(self.err(s, end, "an event has at most one object label"));
        }
        e.object = Some(ObjectId(self.alphabet.objects.intern(name)));
        Ok(())
    }

    fn add_material(
        &mut self,
        e: &mut Event,
        name: &str,
        s: usize,
        end: usize,
    ) -> Result<(), ParseError> {
        let id = MaterialId(self.alphabet.materials.intern(name));
        if e.material.is_none() {
            e.material = Some(id);
        } else if e.lobe.is_none() {
            e.lobe = Some(id);
        } else {
            return Err(self.err(
                s,
                end,
                "an event has at most two material-namespace labels (material, then lobe)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_print_round_trip() {
        let mut a = Alphabet::new();
        let text = "C<RD'floor''mwhite'><TS><RG'mred''mcoat'><L'key'>";
        let p = EventString::parse(text, &mut a).unwrap();
        assert_eq!(p.len(), 5);
        assert_eq!(p.0[1].object, Some(ObjectId(0)));
        assert_eq!(a.material_name(p.0[3].lobe.unwrap()), "coat");
        assert_eq!(a.light_name(p.0[4].light.unwrap()), "key");
        assert_eq!(p.display(&a).to_string(), text);
    }

    #[test]
    fn object_labels_beginning_with_m_round_trip() {
        let mut a = Alphabet::new();
        let p = EventString::parse("C<RS o'mirror'>B", &mut a).unwrap();
        assert_eq!(a.object_name(p.0[1].object.unwrap()), "mirror");
        let shown = p.display(&a).to_string();
        assert_eq!(shown, "C<RSo'mirror'>B");
        let mut b = Alphabet::new();
        assert_eq!(
            EventString::parse(&shown, &mut b)
                .unwrap()
                .display(&b)
                .to_string(),
            shown
        );
    }

    #[test]
    fn rejects_incomplete_or_invalid_paths() {
        for (bad, col) in [
            ("", 0),
            ("<RD>L", 0),
            ("C<RD>", 1),
            ("CLB", 1),
            ("C<RD'x'", 1),
            ("C<Rs>L", 1),
            ("C<VS>L", 1),
            ("CRL", 1),
            ("C<LD>", 1),
            ("C<RD'x>L", 4),
            ("C<B'x'>", 1),
            ("CX", 1),
        ] {
            let mut a = Alphabet::new();
            let e = EventString::parse(bad, &mut a).unwrap_err();
            assert_eq!(e.start, col, "{bad}: {e}");
        }
    }

    #[test]
    fn many_labels_intern() {
        let mut t = LabelTable::new();
        for i in 0..1000 {
            assert_eq!(t.intern(&format!("l{i}")), i);
        }
        assert_eq!(t.get("l999"), Some(999));
        assert_eq!(t.intern("l5"), 5);
    }
}
