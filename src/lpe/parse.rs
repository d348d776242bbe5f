//! Parser: Light Path Expression text → [`PathExpr`], with errors that point at the column
//! and warnings for expressions that are well-formed but can never match.
//!
//! ```
//! use pathlog::lpe::ast::{print, Dialect};
//! use pathlog::lpe::parse::parse;
//!
//! let parsed = parse("C<RD>L", Dialect::VRay).unwrap();
//! assert_eq!(print(&parsed.expr, Dialect::VRay), "(<C.> <RD> <L.>)");
//! assert!(parsed.warnings.is_empty());
//!
//! let err = parse("C<RD", Dialect::VRay).unwrap_err();
//! assert_eq!(err.column(), 5);
//! ```
//!
//! # Grammar
//!
//! Precedence, loosest first: `|`, `-` (left-associative), `&`, prefix `^`, concatenation,
//! postfix. Whitespace outside quotes is ignored everywhere, also inside `<…>`, `[…]` and
//! `{…}`.
//!
//! ```text
//! union   := diff ('|' diff)*
//! diff    := inter ('-' inter)*
//! inter   := unary ('&' unary)*
//! unary   := '^' unary | seq
//! seq     := item+
//! item    := primary postfix?
//! primary := atom qualifier* | '(' union ')' | label qualifier*
//! atom    := C R T V L O B | D G S s | '.' | '<' slots '>' | '[' members ']' | '[^' members ']'
//! postfix := '*' | '+' | '?' | '{' n '}' | '{' n ',' '}' | '{' n ',' m '}'
//! label   := "'" name "'" | "o'" name "'" | "m'" name "'"
//! ```
//!
//! # Lowering
//!
//! - A union whose operands are all plain paths is one [`Regex::Alt`] inside a
//!   [`PathExpr::Path`]; otherwise a [`PathExpr::Union`]. `a & b & c` is one
//!   [`PathExpr::Inter`], `a - b - c` is `Diff(Diff(a, b), c)`, `^a` is `Not(a)`.
//! - A parenthesised group that is a whole operand (the only item of its sequence, no
//!   postfix) is its own [`PathExpr`]. Anywhere else (one of several items, or under a
//!   postfix) it must be a plain regex: a boolean operator inside is an error at that
//!   operator.
//! - `Concat` and `Alt` are only built with at least two members; nothing is flattened, so
//!   the printed tree shows exactly how the text was read.
//!
//! # Labels
//!
//! VRay dialect: `'x'` is the object label (the light's name on `L`), `'mx'` (longer than
//! `m`) the material label `x`. OSL dialect: `'x'` is any label of the event. Both dialects:
//! `o'x'` is explicitly the object/light label, `m'x'` explicitly the material label.
//!
//! In the VRay dialect, labels and label sets written after an atom (or after a standalone
//! label) qualify that atom's event; a label anywhere else is an event of its own. In the
//! OSL dialect every label outside `<…>` is an event of its own. Inside `<…>` labels always
//! belong to that event.
//!
//! # Limits
//!
//! `(`, `<`, `[` and `^` nest at most [`MAX_NESTING`] deep. Groups are read with an explicit
//! stack, not by recursion, so no input can overflow the native stack; the limits bound the
//! tree handed to the (recursive) printer and compiler. The tree may be at most
//! [`MAX_TREE_HEIGHT`] deep (long `a-b-c-…` chains nest to the left); repetition counts are
//! at most [`MAX_REPEAT`]; qualifying a set of events with labels may copy at most
//! [`MAX_LABEL_COPIES`] label references. Parsing is linear in the input (and in the size
//! of the tree it builds).

use std::fmt::Write as _;

use crate::diag::{ParseError, Warning};
use crate::event::{EventType, Scatter, is_valid_kind};
use crate::lpe::ast::{
    Dialect, EventPat, EventTerm, LabelClause, LabelNs, LabelRef, LabelSpelling, MAX_NESTING,
    MAX_REPEAT, PathExpr, Regex, ScatterSet, Span, TypeSet, write_term,
};

/// The deepest tree the parser builds (each node of [`PathExpr`] and [`Regex`] is a level).
/// Parenthesis nesting alone stays well below it; only very long `-` chains reach it.
pub const MAX_TREE_HEIGHT: usize = 4 * MAX_NESTING;

/// The most label references that qualifying one set of events may produce (a set of `n`
/// members qualified by labels holding `k` references copies `n × k` of them).
pub const MAX_LABEL_COPIES: usize = 1 << 20;

/// A parsed expression and the warnings about it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Parsed {
    pub expr: PathExpr,
    /// Well-formed parts that can never match, and other things a user could misread.
    pub warnings: Vec<Warning>,
}

/// Parses an expression in the given dialect.
///
/// Errors carry character offsets into `text` and say what was found and what was expected.
pub fn parse(text: &str, dialect: Dialect) -> Result<Parsed, ParseError> {
    let mut parser = Parser {
        text,
        chars: text.chars().collect(),
        pos: 0,
        dialect,
        depth: 0,
        groups: Vec::new(),
        warnings: Vec::new(),
    };
    let expr = parser.top()?;
    Ok(Parsed {
        expr,
        warnings: parser.warnings,
    })
}

/// What the user may write where an event is expected.
const EVENT_EXPECTED: &str =
    "an event (C R T V L O B, D G S s, `.`, `<…>` or `[…]`), a label `'…'` or `(`";

/// What precedes the operand being parsed: decides the message for an empty operand.
#[derive(Debug, Clone, Copy)]
enum Ctx {
    /// The start of the expression.
    Start,
    /// Right after the `(` at this offset.
    Group(usize),
    /// Right after the operator at this offset.
    Op(char, usize),
}

/// A parsed whole-path expression with what its parent needs to know about it.
struct Node {
    expr: PathExpr,
    /// The first boolean operator (`&`, `-`, `^`) in it, with its offset. A node that is
    /// not a plain [`PathExpr::Path`] always has one.
    bool_op: Option<(char, usize)>,
    height: usize,
}

/// One item of a concatenation.
enum Item {
    /// An event or a repetition, with its tree height.
    Plain(Regex, usize),
    /// A parenthesised group without postfix: its own expression if it stands alone.
    Group(Node),
}

/// A sequence being read: its first item (kept apart, since a lone group is its own
/// expression) or, from the second item on, all items as regexes.
#[derive(Default)]
struct Seq {
    start: usize,
    first: Option<Item>,
    rest: Vec<Regex>,
    max_height: usize,
}

impl Seq {
    fn new(start: usize) -> Seq {
        Seq {
            start,
            ..Seq::default()
        }
    }

    fn is_empty(&self) -> bool {
        self.first.is_none() && self.rest.is_empty()
    }
}

/// The state of one open `(` (or of the whole expression) while it is read.
struct Level {
    /// The offset of the `(`, or `None` for the whole expression.
    open: Option<usize>,
    /// What precedes the operand being read.
    ctx: Ctx,
    /// Finished operands of `|`, and the last `|`.
    alts: Vec<Node>,
    last_bar: usize,
    /// The `-` chain so far, and the `-` before the operand being read.
    diff: Option<Node>,
    minus: usize,
    /// Finished operands of `&` in the current `-` operand, and the first `&`.
    inters: Vec<Node>,
    first_amp: usize,
    /// The `^`s before the sequence being read.
    carets: Vec<usize>,
    seq: Seq,
}

impl Level {
    fn new(open: Option<usize>, ctx: Ctx, start: usize) -> Level {
        Level {
            open,
            ctx,
            alts: Vec::new(),
            last_bar: 0,
            diff: None,
            minus: 0,
            inters: Vec::new(),
            first_amp: 0,
            carets: Vec::new(),
            seq: Seq::new(start),
        }
    }
}

/// The kinds of member a negated set may hold (one kind per set).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Type,
    Scatter,
    Label,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Type => "an event type",
            Kind::Scatter => "a scattering type",
            Kind::Label => "a label",
        }
    }
}

/// The two letter slots of `<…>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Type,
    Scatter,
}

struct Parser<'a> {
    text: &'a str,
    chars: Vec<char>,
    pos: usize,
    dialect: Dialect,
    /// Current nesting of `(`, `<`, `[` and `^`.
    depth: usize,
    /// Offsets of the open `(`, innermost last.
    groups: Vec<usize>,
    warnings: Vec<Warning>,
}

/// A character as shown in a message (control characters escaped).
fn show(c: char) -> String {
    if c.is_control() {
        c.escape_default().collect()
    } else {
        c.to_string()
    }
}

/// A string shortened for quoting in a message.
fn short(s: &str) -> String {
    const MAX: usize = 60;
    match s.char_indices().nth(MAX) {
        None => s.to_string(),
        Some((i, _)) => format!("{}…", &s[..i]),
    }
}

fn is_postfix_char(c: char) -> bool {
    matches!(c, '*' | '+' | '?' | '{')
}

fn label_term(label: LabelRef) -> EventTerm {
    EventTerm {
        labels: vec![LabelClause::AnyOf(vec![label])],
        ..EventTerm::any()
    }
}

impl Parser<'_> {
    // ---------------------------------------------------------------------------------
    // Low-level helpers.

    fn err(&self, start: usize, end: usize, message: impl Into<String>) -> ParseError {
        ParseError::new("expression", self.text, start, end, message)
    }

    /// An error spanning the character at `i` (or the end of the input).
    fn err_at(&self, i: usize, message: impl Into<String>) -> ParseError {
        let end = if i < self.chars.len() { i + 1 } else { i };
        self.err(i, end, message)
    }

    fn peek(&self) -> Option<char> {
        self.chars.get(self.pos).copied()
    }

    fn at(&self, i: usize) -> Option<char> {
        self.chars.get(i).copied()
    }

    fn skip_ws(&mut self) {
        self.pos = self.skip_ws_from(self.pos);
    }

    fn skip_ws_from(&self, mut i: usize) -> usize {
        while i < self.chars.len() && self.chars[i].is_whitespace() {
            i += 1;
        }
        i
    }

    /// The text at `span`, shortened for quoting in a message.
    fn text_of(&self, span: Span) -> String {
        const MAX: usize = 40;
        let part = &self.chars[span.start..span.end];
        if part.len() <= MAX {
            part.iter().collect()
        } else {
            part[..MAX].iter().collect::<String>() + "…"
        }
    }

    /// `'`, or `o`/`m` immediately followed by `'`.
    fn is_label_start(&self, i: usize) -> bool {
        match self.at(i) {
            Some('\'') => true,
            Some('o' | 'm') => self.at(i + 1) == Some('\''),
            _ => false,
        }
    }

    /// A `[` whose first member (after an optional `^`) is a label.
    fn is_label_set_start(&self, i: usize) -> bool {
        if self.at(i) != Some('[') {
            return false;
        }
        let mut j = self.skip_ws_from(i + 1);
        if self.at(j) == Some('^') {
            j = self.skip_ws_from(j + 1);
        }
        self.is_label_start(j)
    }

    /// Whether an item can begin at `i`.
    fn starts_primary(&self, i: usize) -> bool {
        match self.at(i) {
            Some(c) if EventType::from_char(c).is_some() || Scatter::from_char(c).is_some() => true,
            Some('.' | '<' | '[' | '(' | '\'') => true,
            Some(_) => self.is_label_start(i),
            None => false,
        }
    }

    /// Enters one level of `(`, `<`, `[` or `^` written at `i`.
    fn enter(&mut self, i: usize) -> Result<(), ParseError> {
        if self.depth >= MAX_NESTING {
            return Err(self.err_at(
                i,
                format!(
                    "nesting deeper than {MAX_NESTING} levels: `(`, `<`, `[` and `^` may nest \
                     at most {MAX_NESTING} deep"
                ),
            ));
        }
        self.depth += 1;
        Ok(())
    }

    fn leave(&mut self) {
        self.depth -= 1;
    }

    fn check_height(&self, height: usize, at: usize, what: &str) -> Result<(), ParseError> {
        if height > MAX_TREE_HEIGHT {
            return Err(self.err_at(
                at,
                format!("the expression nests deeper than {MAX_TREE_HEIGHT} levels here{what}"),
            ));
        }
        Ok(())
    }

    /// "unexpected `c`: expected …", with a hint for common slips.
    fn unexpected(&self, i: usize, expected: &str) -> ParseError {
        let Some(c) = self.at(i) else {
            return self.err_at(
                i,
                format!("unexpected end of the expression: expected {expected}"),
            );
        };
        let mut msg = format!("unexpected `{}`: expected {expected}", show(c));
        match c {
            'o' | 'm' => {
                let j = self.skip_ws_from(i + 1);
                if self.at(j) == Some('\'') {
                    let _ = write!(
                        msg,
                        " (write `{c}'…'` with no space before the quote to name {} label)",
                        if c == 'o' { "an object" } else { "a material" }
                    );
                } else {
                    msg.push_str(" (`o'…'` names an object label and `m'…'` a material label)");
                }
            }
            '"' => msg.push_str(" (labels use single quotes: `'name'`)"),
            ')' if self.groups.is_empty() => msg.push_str(" (no `(` is open here)"),
            '>' => msg.push_str(" (no `<` is open here)"),
            ']' => msg.push_str(" (no `[` is open here)"),
            '}' => msg.push_str(" (no `{` is open here)"),
            c if c.is_alphanumeric()
                && EventType::from_char(c).is_none()
                && Scatter::from_char(c).is_none() =>
            {
                let _ = write!(msg, " (labels are written in quotes, e.g. `'{c}'`)");
            }
            _ => {}
        }
        self.err_at(i, msg)
    }

    /// "unexpected `c`: expected …" inside `{…}`, where no hint about labels applies.
    fn unexpected_in_braces(&self, i: usize, expected: &str) -> ParseError {
        match self.at(i) {
            Some(c) => self.err_at(
                i,
                format!("unexpected `{}` in `{{…}}`: expected {expected}", show(c)),
            ),
            None => self.unexpected(i, expected),
        }
    }

    // ---------------------------------------------------------------------------------
    // Whole-path expressions.
    //
    // Groups are parsed with an explicit stack of [`Level`]s rather than by recursion, so
    // the native stack stays flat however deeply the input nests (the nesting limit bounds
    // the tree handed to the printer and compiler, which do recurse).

    fn top(&mut self) -> Result<PathExpr, ParseError> {
        let mut stack: Vec<Level> = Vec::new();
        let mut cur = Level::new(None, Ctx::Start, 0);
        'operand: loop {
            // A unary operand: `^`s, then a sequence.
            loop {
                self.skip_ws();
                if self.peek() != Some('^') {
                    break;
                }
                self.enter(self.pos)?;
                cur.carets.push(self.pos);
                cur.ctx = Ctx::Op('^', self.pos);
                self.pos += 1;
            }
            self.check_operand_start(cur.ctx)?;
            cur.seq = Seq::new(self.pos);
            loop {
                if self.seq_continues(cur.seq.is_empty())? {
                    if self.peek() == Some('(') {
                        let open = self.pos;
                        self.enter(open)?;
                        self.groups.push(open);
                        self.pos += 1;
                        let inner = Level::new(Some(open), Ctx::Group(open), self.pos);
                        stack.push(std::mem::replace(&mut cur, inner));
                        continue 'operand;
                    }
                    let item = self.atom_item()?;
                    self.push_item(&mut cur.seq, item)?;
                    continue;
                }
                // The sequence ends at an operator, `)` or the end of the input.
                let node = self.finish_unary(&mut cur)?;
                if self.peek() == Some('&') {
                    if cur.inters.is_empty() {
                        cur.first_amp = self.pos;
                    }
                    cur.inters.push(node);
                    cur.ctx = Ctx::Op('&', self.pos);
                    self.pos += 1;
                    continue 'operand;
                }
                let inter = self.finish_inter(&mut cur, node)?;
                let diff = match cur.diff.take() {
                    None => inter,
                    Some(acc) => self.diff_node(acc, inter, cur.minus)?,
                };
                if self.peek() == Some('-') {
                    cur.diff = Some(diff);
                    cur.minus = self.pos;
                    cur.ctx = Ctx::Op('-', self.pos);
                    self.pos += 1;
                    continue 'operand;
                }
                cur.alts.push(diff);
                if self.peek() == Some('|') {
                    cur.last_bar = self.pos;
                    cur.ctx = Ctx::Op('|', self.pos);
                    self.pos += 1;
                    continue 'operand;
                }
                let node = self.finish_union(&mut cur)?;
                match (self.peek(), cur.open) {
                    (Some(')'), Some(_)) => {
                        self.pos += 1;
                        self.groups.pop();
                        self.leave();
                        cur = stack.pop().expect("an open group has a parent level");
                        let item = self.group_item(node)?;
                        self.push_item(&mut cur.seq, item)?;
                    }
                    (None, Some(open)) => {
                        return Err(self.err_at(
                            self.pos,
                            format!(
                                "expected `)` to close the `(` opened at column {}",
                                open + 1
                            ),
                        ));
                    }
                    (None, None) => return Ok(node.expr),
                    (Some(')'), None) => {
                        return Err(self.err_at(self.pos, "unmatched `)`: no `(` is open here"));
                    }
                    (Some(_), _) => {
                        // `seq_continues` stops only at operators, `)` or the end.
                        return Err(self.unexpected(self.pos, "an operator, `)` or the end"));
                    }
                }
            }
        }
    }

    /// Errors for an operand that is missing or begins with a postfix.
    fn check_operand_start(&self, ctx: Ctx) -> Result<(), ParseError> {
        match self.peek() {
            None | Some('|' | '-' | '&' | ')') => Err(self.empty_operand(ctx)),
            Some(c) if is_postfix_char(c) => Err(self.err_at(
                self.pos,
                format!("`{c}` has nothing to repeat: expected {EVENT_EXPECTED} before it"),
            )),
            _ => Ok(()),
        }
    }

    /// Adds an item to a sequence; once there are two, groups must be plain regexes.
    fn push_item(&self, seq: &mut Seq, item: Item) -> Result<(), ParseError> {
        if seq.first.is_none() && seq.rest.is_empty() {
            seq.first = Some(item);
            return Ok(());
        }
        if let Some(first) = seq.first.take() {
            let (r, h) = self.item_regex(first)?;
            seq.rest.push(r);
            seq.max_height = seq.max_height.max(h);
        }
        let (r, h) = self.item_regex(item)?;
        seq.rest.push(r);
        seq.max_height = seq.max_height.max(h);
        Ok(())
    }

    /// The current sequence with its `^`s applied.
    fn finish_unary(&mut self, cur: &mut Level) -> Result<Node, ParseError> {
        let seq = std::mem::take(&mut cur.seq);
        let mut node = match seq.first {
            Some(Item::Group(node)) => node,
            Some(Item::Plain(r, h)) => Node {
                expr: PathExpr::Path(r),
                bool_op: None,
                height: h + 1,
            },
            None => {
                debug_assert!(seq.rest.len() >= 2, "an operand has at least one item");
                // One level for the Concat, one for the Path around it.
                let height = seq.max_height + 2;
                self.check_height(height, seq.start, "")?;
                Node {
                    expr: PathExpr::Path(Regex::Concat(seq.rest)),
                    bool_op: None,
                    height,
                }
            }
        };
        while let Some(caret) = cur.carets.pop() {
            let height = node.height + 1;
            self.check_height(height, caret, "")?;
            node = Node {
                expr: PathExpr::Not(Box::new(node.expr)),
                bool_op: Some(('^', caret)),
                height,
            };
            self.leave();
        }
        Ok(node)
    }

    /// The `&` operands so far and the last one, as one node.
    fn finish_inter(&self, cur: &mut Level, last: Node) -> Result<Node, ParseError> {
        if cur.inters.is_empty() {
            return Ok(last);
        }
        let mut ops = std::mem::take(&mut cur.inters);
        ops.push(last);
        let height = 1 + ops.iter().map(|n| n.height).max().unwrap_or(0);
        self.check_height(height, cur.first_amp, "")?;
        let bool_op = ops[0].bool_op.or(Some(('&', cur.first_amp)));
        Ok(Node {
            expr: PathExpr::Inter(ops.into_iter().map(|n| n.expr).collect()),
            bool_op,
            height,
        })
    }

    fn diff_node(&self, acc: Node, rhs: Node, minus: usize) -> Result<Node, ParseError> {
        let height = 1 + acc.height.max(rhs.height);
        self.check_height(
            height,
            minus,
            " (`a-b-c` nests to the left as `(a-b)-c`: combine the subtracted parts with `|`, \
             e.g. `a-(b|c)`)",
        )?;
        Ok(Node {
            bool_op: acc.bool_op.or(Some(('-', minus))),
            expr: PathExpr::Diff(Box::new(acc.expr), Box::new(rhs.expr)),
            height,
        })
    }

    /// The `|` operands of a level as one node.
    fn finish_union(&self, cur: &mut Level) -> Result<Node, ParseError> {
        let mut ops = std::mem::take(&mut cur.alts);
        if ops.len() == 1 {
            return Ok(ops.pop().expect("one"));
        }
        let height = 1 + ops.iter().map(|n| n.height).max().unwrap_or(0);
        self.check_height(height, cur.last_bar, "")?;
        let bool_op = ops.iter().find_map(|n| n.bool_op);
        let expr = if ops.iter().all(|n| n.expr.is_plain()) {
            let alts = ops
                .into_iter()
                .map(|n| match n.expr {
                    PathExpr::Path(r) => r,
                    _ => unreachable!("checked plain"),
                })
                .collect();
            PathExpr::Path(Regex::Alt(alts))
        } else {
            PathExpr::Union(ops.into_iter().map(|n| n.expr).collect())
        };
        Ok(Node {
            expr,
            bool_op,
            height,
        })
    }

    /// The error for an operand that is missing before the current position.
    fn empty_operand(&self, ctx: Ctx) -> ParseError {
        let here = self.pos;
        let found = self.peek();
        let msg = match (ctx, found) {
            (Ctx::Start, None) => format!("empty expression: expected {EVENT_EXPECTED}"),
            (Ctx::Group(open), None) => format!(
                "expected {EVENT_EXPECTED} after the `(` at column {}, and a `)` to close it",
                open + 1
            ),
            (Ctx::Group(_), Some(')')) => {
                format!("empty group `()`: expected {EVENT_EXPECTED} inside the parentheses")
            }
            (Ctx::Start, Some(')')) => {
                format!("unmatched `)`: no `(` is open here; expected {EVENT_EXPECTED}")
            }
            (Ctx::Op('|', at), _) => format!(
                "empty alternative after the `|` at column {}: expected {EVENT_EXPECTED}",
                at + 1
            ),
            (Ctx::Op('^', at), _) => format!(
                "the `^` at column {} needs an expression to complement: expected \
                 {EVENT_EXPECTED}",
                at + 1
            ),
            (Ctx::Op(op, at), _) => format!(
                "missing right operand of the `{op}` at column {}: expected {EVENT_EXPECTED}",
                at + 1
            ),
            (_, Some('|')) => format!("empty alternative before `|`: expected {EVENT_EXPECTED}"),
            (_, Some(op)) => {
                format!("missing left operand of `{op}`: expected {EVENT_EXPECTED}")
            }
        };
        self.err_at(here, msg)
    }

    /// The error for a boolean operator inside a group that is not a whole operand.
    fn bool_inside(&self, op: (char, usize), context: &str) -> ParseError {
        let example = match op.0 {
            '&' => "`(C<RD>L)&(C.*'cube'.*L)`",
            '-' => "`(C<RD>L)-(C<RD'cube'>L)`",
            _ => "`^(C<RD>L)`",
        };
        self.err_at(
            op.1,
            format!(
                "boolean operator `{}` inside {context} is not supported: boolean operations \
                 apply to whole path expressions, e.g. {example}",
                op.0
            ),
        )
    }

    /// The regex of a group used inside a concatenation or under a postfix.
    fn node_regex(&self, node: Node, context: &str) -> Result<(Regex, usize), ParseError> {
        match node.expr {
            PathExpr::Path(r) => Ok((r, node.height.saturating_sub(1).max(1))),
            _ => {
                let op = node
                    .bool_op
                    .expect("a non-plain expression has a boolean operator");
                Err(self.bool_inside(op, context))
            }
        }
    }

    fn item_regex(&self, item: Item) -> Result<(Regex, usize), ParseError> {
        match item {
            Item::Plain(r, h) => Ok((r, h)),
            Item::Group(node) => self.node_regex(node, "a concatenation"),
        }
    }

    // ---------------------------------------------------------------------------------
    // Concatenation, items, postfix.

    /// Whether another item follows (cursor on it), or the sequence ends at an operator,
    /// `)` or the end. Anything else is an error. `first`: no item has been read yet.
    fn seq_continues(&mut self, first: bool) -> Result<bool, ParseError> {
        self.skip_ws();
        let Some(c) = self.peek() else {
            return Ok(false);
        };
        if self.starts_primary(self.pos) {
            return Ok(true);
        }
        match c {
            '|' | '-' | '&' | ')' => Ok(false),
            '^' => Err(self.err_at(
                self.pos,
                "`^` complements a whole path expression; it may only begin one: at the start, \
                 or after `(`, `|`, `-`, `&`",
            )),
            _ if first => Err(self.unexpected(self.pos, EVENT_EXPECTED)),
            _ => {
                let close = if self.groups.is_empty() {
                    "the end of the expression"
                } else {
                    "`)`"
                };
                Err(self.unexpected(
                    self.pos,
                    &format!(
                        "an event (C R T V L O B, D G S s, `.`, `<…>`, `[…]`), a label, `(`, \
                         an operator (`|` `-` `&`) or {close}"
                    ),
                ))
            }
        }
    }

    /// An atom (with its labels) and its optional postfix.
    fn atom_item(&mut self) -> Result<Item, ParseError> {
        let pat = self.event(self.pos)?;
        let r = Regex::Event(pat);
        Ok(match self.postfix()? {
            None => Item::Plain(r, 1),
            Some((min, max, span)) => Item::Plain(
                Regex::Repeat {
                    inner: Box::new(r),
                    min,
                    max,
                    span,
                },
                2,
            ),
        })
    }

    /// A closed group and its optional postfix.
    fn group_item(&mut self, node: Node) -> Result<Item, ParseError> {
        match self.postfix()? {
            None => Ok(Item::Group(node)),
            Some((min, max, span)) => {
                let (inner, h) = self.node_regex(node, "a repetition")?;
                self.check_height(h + 1, span.start, "")?;
                Ok(Item::Plain(
                    Regex::Repeat {
                        inner: Box::new(inner),
                        min,
                        max,
                        span,
                    },
                    h + 1,
                ))
            }
        }
    }

    /// An optional postfix and its span; a second one is an error.
    fn postfix(&mut self) -> Result<Option<(u32, Option<u32>, Span)>, ParseError> {
        let save = self.pos;
        self.skip_ws();
        let start = self.pos;
        let (min, max) = match self.peek() {
            Some('*') => {
                self.pos += 1;
                (0, None)
            }
            Some('+') => {
                self.pos += 1;
                (1, None)
            }
            Some('?') => {
                self.pos += 1;
                (0, Some(1))
            }
            Some('{') => self.braces()?,
            _ => {
                self.pos = save;
                return Ok(None);
            }
        };
        let span = Span::new(start, self.pos);
        let next = self.skip_ws_from(self.pos);
        if self.at(next).is_some_and(is_postfix_char) {
            return Err(self.err_at(
                next,
                "at most one `*`, `+`, `?` or `{…}` per item: parenthesise to stack them, \
                 e.g. `(D*)+`",
            ));
        }
        Ok(Some((min, max, span)))
    }

    /// `{n}`, `{n,}` or `{n,m}` at the cursor.
    fn braces(&mut self) -> Result<(u32, Option<u32>), ParseError> {
        let open = self.pos;
        self.pos += 1;
        let unclosed = |p: &Self| {
            p.err_at(
                p.pos,
                format!(
                    "expected `}}` to close the `{{` opened at column {}",
                    open + 1
                ),
            )
        };
        self.skip_ws();
        let min = self.count(open)?;
        self.skip_ws();
        let max = match self.peek() {
            Some('}') => Some(min),
            Some(',') => {
                self.pos += 1;
                self.skip_ws();
                if self.peek() == Some('}') {
                    None
                } else {
                    let max = self.count(open)?;
                    self.skip_ws();
                    match self.peek() {
                        Some('}') => {}
                        None => return Err(unclosed(self)),
                        Some(_) => {
                            return Err(self.unexpected_in_braces(self.pos, "a digit or `}`"));
                        }
                    }
                    Some(max)
                }
            }
            None => return Err(unclosed(self)),
            Some(_) => return Err(self.unexpected_in_braces(self.pos, "a digit, `,` or `}`")),
        };
        self.pos += 1;
        if let Some(max) = max {
            if min > max {
                return Err(self.err(
                    open,
                    self.pos,
                    format!(
                        "the minimum {min} is above the maximum {max} in `{{{min},{max}}}`: \
                         write `{{{max},{min}}}`"
                    ),
                ));
            }
        }
        Ok((min, max))
    }

    /// A repetition count at the cursor, at most [`MAX_REPEAT`].
    fn count(&mut self, open: usize) -> Result<u32, ParseError> {
        let start = self.pos;
        while self.peek().is_some_and(|c| c.is_ascii_digit()) {
            self.pos += 1;
        }
        if start == self.pos {
            return Err(match self.peek() {
                None => self.err_at(
                    self.pos,
                    format!(
                        "expected `}}` to close the `{{` opened at column {}",
                        open + 1
                    ),
                ),
                Some(',') => self.err_at(
                    self.pos,
                    "expected a repetition count (a number) before `,`: for at most m \
                     repetitions write `{0,m}`",
                ),
                Some('}') => self.err_at(
                    self.pos,
                    "expected a repetition count (a number) between `{` and `}`",
                ),
                Some(_) => self.unexpected_in_braces(self.pos, "a repetition count (a number)"),
            });
        }
        let digits = &self.chars[start..self.pos];
        let significant: Vec<char> = digits
            .iter()
            .copied()
            .skip_while(|&c| c == '0')
            .take(11)
            .collect();
        let value = if significant.len() > 10 {
            None
        } else {
            // At most 10 digits: fits in a u64.
            Some(
                significant
                    .iter()
                    .fold(0u64, |v, &c| v * 10 + u64::from(c as u8 - b'0')),
            )
        };
        match value {
            Some(v) if v <= u64::from(MAX_REPEAT) => Ok(v as u32),
            _ => {
                let shown: String = if digits.len() > 20 {
                    digits[..20].iter().collect::<String>() + "…"
                } else {
                    digits.iter().collect()
                };
                Err(self.err(
                    start,
                    self.pos,
                    format!("repetition count {shown} is above the limit of {MAX_REPEAT}"),
                ))
            }
        }
    }

    // ---------------------------------------------------------------------------------
    // Events.

    /// An atom or standalone label with its qualifying labels (VRay dialect).
    fn event(&mut self, start: usize) -> Result<EventPat, ParseError> {
        let Some(c) = self.peek() else {
            return Err(self.unexpected(start, EVENT_EXPECTED));
        };
        let mut pat = if c == '<' {
            self.angle()?
        } else if c == '[' {
            self.set()?
        } else if self.is_label_start(start) {
            let label = self.label()?;
            EventPat {
                terms: vec![label_term(label)],
                span: Span::new(start, self.pos),
            }
        } else {
            let term = if let Some(t) = EventType::from_char(c) {
                EventTerm {
                    types: TypeSet::single(t),
                    ..EventTerm::any()
                }
            } else if let Some(s) = Scatter::from_char(c) {
                EventTerm {
                    scatters: ScatterSet::single(s),
                    ..EventTerm::any()
                }
            } else if c == '.' {
                EventTerm::any()
            } else {
                return Err(self.unexpected(start, EVENT_EXPECTED));
            };
            self.pos += 1;
            EventPat {
                terms: vec![term],
                span: Span::new(start, self.pos),
            }
        };
        if self.dialect == Dialect::VRay {
            let mut copies = 0usize;
            loop {
                let i = self.skip_ws_from(self.pos);
                if self.is_label_start(i) {
                    self.pos = i;
                    let label = self.label()?;
                    let span = label.span;
                    self.qualify(&mut pat, LabelClause::AnyOf(vec![label]), span, &mut copies)?;
                } else if self.is_label_set_start(i) {
                    self.pos = i;
                    let clause = self.label_set()?;
                    self.qualify(&mut pat, clause, Span::new(i, self.pos), &mut copies)?;
                } else {
                    break;
                }
                pat.span.end = self.pos;
            }
        }
        light_names_keep_their_m(&mut pat);
        self.check_pat(&pat);
        Ok(pat)
    }

    /// Adds a label clause to every term of an atom written before it; `copies` counts the
    /// label references copied so far onto the atom's terms.
    fn qualify(
        &self,
        pat: &mut EventPat,
        clause: LabelClause,
        span: Span,
        copies: &mut usize,
    ) -> Result<(), ParseError> {
        let camera = TypeSet::single(EventType::Camera);
        if pat.terms.iter().any(|t| t.types == camera) {
            let written = self.text_of(span);
            let msg = if pat.terms.iter().all(|t| t.types == camera) {
                match &clause {
                    LabelClause::AnyOf(refs) if refs.len() == 1 => format!(
                        "the camera event carries no labels: write `C.{written}` for the first \
                         surface hit labelled {}",
                        short(&refs[0].name)
                    ),
                    _ => format!(
                        "the camera event carries no labels: write `C.{written}` to constrain \
                         the first surface hit"
                    ),
                }
            } else {
                format!(
                    "the camera event carries no labels, so `{written}` cannot qualify a set \
                     that holds `C`: label the other members inside `<…>`, e.g. \
                     `[C <R.{written}>]`"
                )
            };
            return Err(self.err(span.start, span.end, msg));
        }
        let refs = match &clause {
            LabelClause::AnyOf(r) | LabelClause::NoneOf(r) => r.len(),
        };
        *copies = copies.saturating_add(pat.terms.len().saturating_mul(refs));
        // One term gains one clause per qualifier: linear, never limited.
        if pat.terms.len() > 1 && *copies > MAX_LABEL_COPIES {
            return Err(self.err(
                span.start,
                span.end,
                format!(
                    "qualifying a set of {} events with these labels copies more than \
                     {MAX_LABEL_COPIES} label references: split the set or label its members \
                     inside `<…>`",
                    pat.terms.len()
                ),
            ));
        }
        for term in &mut pat.terms {
            term.labels.push(clause.clone());
        }
        Ok(())
    }

    /// `'name'`, `o'name'` or `m'name'` at the cursor.
    fn label(&mut self) -> Result<LabelRef, ParseError> {
        let start = self.pos;
        let explicit = match self.peek() {
            Some('o') => Some(LabelNs::ObjectOrLight),
            Some('m') => Some(LabelNs::Material),
            _ => None,
        };
        if explicit.is_some() {
            self.pos += 1;
        }
        let quote = self.pos;
        debug_assert_eq!(self.peek(), Some('\''));
        let Some((name, end)) = crate::event::scan_quoted(&self.chars, quote) else {
            return Err(self.err(
                quote,
                self.chars.len(),
                "unterminated label: expected a closing `'`",
            ));
        };
        self.pos = end;
        let span = Span::new(start, self.pos);
        if name.is_empty() {
            return Err(self.err(
                start,
                self.pos,
                "empty label `''`: expected a name between the quotes",
            ));
        }
        let (name, ns, spelling) = match (explicit, self.dialect) {
            (Some(ns), _) => (name, ns, LabelSpelling::Explicit),
            (None, Dialect::Osl) => (name, LabelNs::Any, LabelSpelling::Plain),
            (None, Dialect::VRay) => {
                let mut cs = name.chars();
                if cs.next() == Some('m') && cs.as_str().chars().next().is_some() {
                    (
                        cs.as_str().to_string(),
                        LabelNs::Material,
                        LabelSpelling::MPrefix,
                    )
                } else {
                    (name, LabelNs::ObjectOrLight, LabelSpelling::Plain)
                }
            }
        };
        Ok(LabelRef {
            name,
            ns,
            spelling,
            span,
        })
    }

    /// `[labels]` or `[^labels]` at the cursor (only labels inside).
    fn label_set(&mut self) -> Result<LabelClause, ParseError> {
        let open = self.pos;
        self.enter(open)?;
        self.pos += 1;
        self.skip_ws();
        let negated = self.peek() == Some('^');
        if negated {
            self.pos += 1;
        }
        let mut refs = Vec::new();
        loop {
            self.skip_ws();
            match self.peek() {
                None => {
                    return Err(self.err_at(
                        self.pos,
                        format!(
                            "expected `]` to close the `[` opened at column {}",
                            open + 1
                        ),
                    ));
                }
                Some(']') => break,
                Some(_) if self.is_label_start(self.pos) => refs.push(self.label()?),
                Some(_) => {
                    return Err(self.unexpected(
                        self.pos,
                        "a label `'name'` or `]` (a set of labels holds only labels)",
                    ));
                }
            }
        }
        if refs.is_empty() {
            return Err(self.err_at(
                self.pos,
                "empty label set: expected a label `'name'` before `]`",
            ));
        }
        self.pos += 1;
        self.leave();
        Ok(if negated {
            LabelClause::NoneOf(refs)
        } else {
            LabelClause::AnyOf(refs)
        })
    }

    /// `<type scatter labels…>` at the cursor.
    fn angle(&mut self) -> Result<EventPat, ParseError> {
        let open = self.pos;
        self.enter(open)?;
        self.pos += 1;
        let unclosed = |p: &Self| {
            p.err_at(
                p.pos,
                format!(
                    "expected `>` to close the `<` opened at column {}",
                    open + 1
                ),
            )
        };
        const TYPE_EXPECTED: &str = "an event type (C R T V L O B), `.` or a set after `<`";

        // Slot 1: the event type.
        self.skip_ws();
        let i = self.pos;
        let types = match self.peek() {
            None => return Err(unclosed(self)),
            Some('.') => {
                self.pos += 1;
                TypeSet::ALL
            }
            Some('[') if !self.is_label_set_start(i) => TypeSet(self.slot_set(Slot::Type)?),
            Some('>') => {
                return Err(self.err_at(i, format!("empty `<>`: expected {TYPE_EXPECTED}")));
            }
            Some(c) => {
                if let Some(t) = EventType::from_char(c) {
                    self.pos += 1;
                    TypeSet::single(t)
                } else if Scatter::from_char(c).is_some() {
                    return Err(self.err_at(
                        i,
                        format!(
                            "`{c}` is a scattering type, but the first slot of `<…>` is the \
                             event type: write `<.{c}>` or just `{c}` for any event with that \
                             scattering"
                        ),
                    ));
                } else if self.is_label_start(i) || c == '[' {
                    if c == '[' {
                        self.label_set()?;
                    } else {
                        self.label()?;
                    }
                    let written = self.text_of(Span::new(i, self.pos));
                    return Err(self.err_at(
                        i,
                        format!(
                            "a label cannot fill the first slot of `<…>`, which is the event \
                             type: write `<..{written}>` or just `{written}`"
                        ),
                    ));
                } else if c == '<' {
                    return Err(self.err_at(
                        i,
                        format!("unexpected `<`: `<…>` does not nest; expected {TYPE_EXPECTED}"),
                    ));
                } else {
                    return Err(self.unexpected(i, TYPE_EXPECTED));
                }
            }
        };

        // Slot 2: the scattering type (optional).
        self.skip_ws();
        let i = self.pos;
        let mut scatter_written = true;
        let scatters = match self.peek() {
            Some('.') => {
                self.pos += 1;
                ScatterSet::ALL
            }
            Some('[') if !self.is_label_set_start(i) => ScatterSet(self.slot_set(Slot::Scatter)?),
            Some(c) if Scatter::from_char(c).is_some() => {
                self.pos += 1;
                ScatterSet::single(Scatter::from_char(c).expect("checked"))
            }
            _ => {
                scatter_written = false;
                ScatterSet::ALL
            }
        };

        // Labels, then `>`.
        let camera = types == TypeSet::single(EventType::Camera);
        let mut labels = Vec::new();
        loop {
            self.skip_ws();
            let i = self.pos;
            let expected = if scatter_written || !labels.is_empty() {
                "a label, a label set or `>`"
            } else {
                "a scattering type (D G S s), `.`, a set, a label or `>`"
            };
            let clause = match self.peek() {
                None => return Err(unclosed(self)),
                Some('>') => {
                    self.pos += 1;
                    break;
                }
                Some(_) if self.is_label_start(i) => LabelClause::AnyOf(vec![self.label()?]),
                Some('[') if self.is_label_set_start(i) => self.label_set()?,
                Some(c) => {
                    let hint = if EventType::from_char(c).is_some() {
                        format!(
                            " (`{c}` is an event type and the type slot is already filled: for \
                             several types write a set, e.g. `<[RT]…>`)"
                        )
                    } else if Scatter::from_char(c).is_some() {
                        if labels.is_empty() {
                            " (the scattering slot is already filled: for several scattering \
                             types write a set, e.g. `<R[GS]>`)"
                                .to_string()
                        } else {
                            " (the scattering type comes before the labels, e.g. `<RD'1'>`)"
                                .to_string()
                        }
                    } else if is_postfix_char(c) {
                        " (a postfix goes after the closing `>`)".to_string()
                    } else if c == '<' {
                        " (`<…>` does not nest)".to_string()
                    } else if c == '[' {
                        " (the type and scattering slots are already filled)".to_string()
                    } else {
                        String::new()
                    };
                    let mut e = self.unexpected(i, &format!("{expected} inside `<…>`"));
                    e.message.push_str(&hint);
                    return Err(e);
                }
            };
            if camera {
                let written = self.text_of(Span::new(i, self.pos));
                return Err(self.err(
                    i,
                    self.pos,
                    format!(
                        "the camera event carries no labels; to constrain the first surface \
                         hit write `C.{written}`"
                    ),
                ));
            }
            labels.push(clause);
        }
        self.leave();
        Ok(EventPat {
            terms: vec![EventTerm {
                types,
                scatters,
                labels,
            }],
            span: Span::new(open, self.pos),
        })
    }

    /// `[letters]` or `[^letters]` in a slot of `<…>`; returns the bit mask.
    fn slot_set(&mut self, slot: Slot) -> Result<u8, ParseError> {
        let open = self.pos;
        self.enter(open)?;
        self.pos += 1;
        self.skip_ws();
        let negated = self.peek() == Some('^');
        if negated {
            self.pos += 1;
        }
        let (slot_name, which) = match slot {
            Slot::Type => ("event types (C R T V L O B)", "first"),
            Slot::Scatter => ("scattering types (D G S s)", "second"),
        };
        let mut mask = 0u8;
        let mut any = false;
        loop {
            self.skip_ws();
            let i = self.pos;
            let Some(c) = self.peek() else {
                return Err(self.err_at(
                    i,
                    format!(
                        "expected `]` to close the `[` opened at column {}",
                        open + 1
                    ),
                ));
            };
            if c == ']' {
                break;
            }
            let bit = match slot {
                Slot::Type => EventType::from_char(c).map(|t| TypeSet::single(t).0),
                Slot::Scatter => Scatter::from_char(c).map(|s| ScatterSet::single(s).0),
            };
            if let Some(bit) = bit {
                mask |= bit;
                any = true;
                self.pos += 1;
                continue;
            }
            let msg = if slot == Slot::Type && Scatter::from_char(c).is_some() {
                format!(
                    "`{c}` is a scattering type, but this set is in the {which} slot of `<…>`, \
                     which takes {slot_name}"
                )
            } else if slot == Slot::Scatter && EventType::from_char(c).is_some() {
                format!(
                    "`{c}` is an event type, but this set is in the {which} slot of `<…>`, \
                     which takes {slot_name}"
                )
            } else if self.is_label_start(i) {
                format!(
                    "a label cannot be in this set, which takes {slot_name}: labels come after \
                     the type and scattering slots, e.g. `<RD'1'>`"
                )
            } else {
                return Err(self.unexpected(i, &format!("{slot_name} or `]`")));
            };
            return Err(self.err_at(i, msg));
        }
        if !any {
            return Err(self.err_at(
                self.pos,
                format!(
                    "empty set `[{}]`: expected {slot_name} before `]`",
                    if negated { "^" } else { "" }
                ),
            ));
        }
        self.pos += 1;
        self.leave();
        if !negated {
            return Ok(mask);
        }
        let mask = match slot {
            Slot::Type => TypeSet(mask).complement().0,
            Slot::Scatter => ScatterSet(mask).complement().0,
        };
        if mask == 0 {
            return Err(self.err(
                open,
                self.pos,
                format!("`{}` excludes every event type, so it can match nothing", {
                    self.text_of(Span::new(open, self.pos))
                }),
            ));
        }
        Ok(mask)
    }

    /// `[…]` or `[^…]` outside `<…>` at the cursor.
    fn set(&mut self) -> Result<EventPat, ParseError> {
        let open = self.pos;
        self.enter(open)?;
        self.pos += 1;
        self.skip_ws();
        let negated = self.peek() == Some('^');
        if negated {
            self.pos += 1;
        }
        let term = if negated {
            vec![self.negated_set_body(open)?]
        } else {
            self.positive_set_body(open)?
        };
        self.leave();
        Ok(EventPat {
            terms: term,
            span: Span::new(open, self.pos),
        })
    }

    fn unclosed_set(&self, open: usize) -> ParseError {
        self.err_at(
            self.pos,
            format!(
                "expected `]` to close the `[` opened at column {}",
                open + 1
            ),
        )
    }

    fn positive_set_body(&mut self, open: usize) -> Result<Vec<EventTerm>, ParseError> {
        const MEMBER: &str =
            "a set member (C R T V L O B, D G S s, `.`, `<…>` or a label `'…'`) or `]`";
        let mut terms = Vec::new();
        let mut first_label: Option<(Span, String)> = None;
        let mut has_other = false;
        loop {
            self.skip_ws();
            let i = self.pos;
            let Some(c) = self.peek() else {
                return Err(self.unclosed_set(open));
            };
            if c == ']' {
                break;
            }
            if self.is_label_start(i) {
                let label = self.label()?;
                if first_label.is_none() {
                    first_label = Some((label.span, label.name.clone()));
                }
                terms.push(label_term(label));
                continue;
            }
            has_other = true;
            if c == '<' {
                terms.extend(self.angle()?.terms);
                continue;
            }
            let term = if let Some(t) = EventType::from_char(c) {
                EventTerm {
                    types: TypeSet::single(t),
                    ..EventTerm::any()
                }
            } else if let Some(s) = Scatter::from_char(c) {
                EventTerm {
                    scatters: ScatterSet::single(s),
                    ..EventTerm::any()
                }
            } else if c == '.' {
                EventTerm::any()
            } else if c == '[' {
                return Err(self.err_at(
                    i,
                    "unexpected `[` inside a set: sets do not nest; list all members in one \
                     set, e.g. `[RT]`",
                ));
            } else if c == '^' {
                return Err(
                    self.err_at(i, "`^` negates a set only right after its `[`, e.g. `[^O]`")
                );
            } else {
                return Err(self.unexpected(i, MEMBER));
            };
            self.pos += 1;
            terms.push(term);
        }
        if terms.is_empty() {
            return Err(self.err_at(self.pos, format!("empty set `[]`: expected {MEMBER}")));
        }
        self.pos += 1;
        if let (Some((label, name)), true) = (first_label, has_other) {
            let written = self.text_of(label);
            self.warnings.push(Warning {
                span: Some((label.start, label.end)),
                message: format!(
                    "in `{}`, the label `{written}` is a member of its own (any event labelled \
                     {}), not a label of the other members: write e.g. `<R.{written}>` inside \
                     the set for a reflection with that label",
                    self.text_of(Span::new(open, self.pos)),
                    short(&name),
                ),
                expression: None,
            });
        }
        Ok(terms)
    }

    fn negated_set_body(&mut self, open: usize) -> Result<EventTerm, ParseError> {
        const MEMBER: &str = "event types (C R T V L O B), scattering types (D G S s) or \
                              labels (one kind per negated set), or `]`";
        let mut first: Option<(Kind, String, usize)> = None;
        let mut types = 0u8;
        let mut scatters = 0u8;
        let mut refs = Vec::new();
        loop {
            self.skip_ws();
            let i = self.pos;
            let Some(c) = self.peek() else {
                return Err(self.unclosed_set(open));
            };
            if c == ']' {
                break;
            }
            let (kind, written, end) = if self.is_label_start(i) {
                let label = self.label()?;
                let written = self.text_of(label.span);
                refs.push(label);
                (Kind::Label, written, self.pos)
            } else if let Some(t) = EventType::from_char(c) {
                self.pos += 1;
                types |= TypeSet::single(t).0;
                (Kind::Type, c.to_string(), self.pos)
            } else if let Some(s) = Scatter::from_char(c) {
                self.pos += 1;
                scatters |= ScatterSet::single(s).0;
                (Kind::Scatter, c.to_string(), self.pos)
            } else {
                let msg = match c {
                    '.' => "`.` (any event) cannot be in a negated set: `[^.]` would match \
                            nothing"
                        .to_string(),
                    '<' => "`<…>` cannot be in a negated set, which lists event types, \
                            scattering types or labels: for \"none of these events\" use `^` on \
                            a whole expression"
                        .to_string(),
                    '[' => "unexpected `[` inside a set: sets do not nest".to_string(),
                    _ => return Err(self.unexpected(i, MEMBER)),
                };
                return Err(self.err_at(i, msg));
            };
            match &first {
                None => first = Some((kind, written, i)),
                Some((k0, w0, p0)) if *k0 != kind => {
                    let hint = match (k0, kind) {
                        (Kind::Label, _) | (_, Kind::Label) => {
                            "to exclude labels of certain events, qualify them, e.g. \
                             `R[^'1']` or `<[^R].[^'1']>`"
                        }
                        _ => {
                            "to exclude both, write them in the slots of `<…>`, e.g. \
                             `<[^R][^D]>`"
                        }
                    };
                    return Err(self.err(
                        i,
                        end,
                        format!(
                            "`{written}` is {}, but this negated set began with {} (`{w0}` at \
                             column {}): a negated set excludes one kind only — event types, \
                             scattering types or labels; {hint}",
                            kind.name(),
                            k0.name(),
                            p0 + 1
                        ),
                    ));
                }
                Some(_) => {}
            }
        }
        let Some((kind, _, _)) = first else {
            return Err(self.err_at(
                self.pos,
                "empty set `[^]`: expected event types (C R T V L O B), scattering types \
                 (D G S s) or labels to exclude before `]`",
            ));
        };
        self.pos += 1;
        Ok(match kind {
            Kind::Type => {
                let types = TypeSet(types).complement();
                if types.is_empty() {
                    return Err(self.err(
                        open,
                        self.pos,
                        format!(
                            "`{}` excludes every event type, so it can match nothing",
                            self.text_of(Span::new(open, self.pos))
                        ),
                    ));
                }
                EventTerm {
                    types,
                    ..EventTerm::any()
                }
            }
            Kind::Scatter => EventTerm {
                scatters: ScatterSet(scatters).complement(),
                ..EventTerm::any()
            },
            Kind::Label => EventTerm {
                labels: vec![LabelClause::NoneOf(refs)],
                ..EventTerm::any()
            },
        })
    }

    // ---------------------------------------------------------------------------------
    // Structural warnings.

    fn check_pat(&mut self, pat: &EventPat) {
        for term in &pat.terms {
            if let Some(reason) = never_matches(term) {
                let mut shown = String::new();
                let _ = write_term(&mut shown, term, self.dialect);
                self.warnings.push(Warning {
                    span: Some((pat.span.start, pat.span.end)),
                    message: format!("`{}` never matches: {reason}", short(&shown)),
                    expression: None,
                });
            }
        }
    }
}

/// Whether a label reference can hold on some event of type `ty`.
fn ref_can_hold(r: &LabelRef, ty: EventType) -> bool {
    use EventType::*;
    match r.ns {
        LabelNs::ObjectOrLight | LabelNs::Any => {
            matches!(ty, Reflect | Transmit | Volume | Emissive | Light)
        }
        LabelNs::Material => matches!(ty, Reflect | Transmit | Volume | Emissive),
    }
}

fn clause_can_hold(c: &LabelClause, ty: EventType) -> bool {
    match c {
        // Events without such labels pass.
        LabelClause::NoneOf(_) => true,
        LabelClause::AnyOf(refs) => refs.iter().any(|r| ref_can_hold(r, ty)),
    }
}

fn push_unique(reasons: &mut Vec<String>, r: String) {
    if !reasons.contains(&r) {
        reasons.push(r);
    }
}

/// Why a term can match no event the model has, if it cannot.
fn never_matches(t: &EventTerm) -> Option<String> {
    use EventType::*;
    if t.types.is_empty() {
        return Some("it names no event type".into());
    }
    if t.scatters.is_empty() {
        return Some("it names no scattering type".into());
    }
    let kinds: Vec<EventType> = t
        .types
        .iter()
        .filter(|&ty| t.scatters.iter().any(|s| is_valid_kind(ty, s)))
        .collect();
    let mut reasons = Vec::new();
    if kinds.is_empty() {
        let bare: Vec<char> = t
            .types
            .iter()
            .filter(|ty| !ty.has_scatter())
            .map(EventType::as_char)
            .collect();
        if !bare.is_empty() {
            let list: Vec<String> = bare.iter().map(|c| format!("`{c}`")).collect();
            push_unique(
                &mut reasons,
                format!(
                    "{} {} no scattering type",
                    list.join(", "),
                    if bare.len() == 1 { "has" } else { "have" }
                ),
            );
        }
        for ty in t.types.iter() {
            let none = t.scatters.contains(Scatter::None);
            match ty {
                Reflect => {
                    if t.scatters.contains(Scatter::Straight) {
                        push_unique(
                            &mut reasons,
                            "straight scattering `s` only occurs with T".into(),
                        );
                    }
                    if none {
                        push_unique(
                            &mut reasons,
                            "R events always have a scattering type (D, G or S)".into(),
                        );
                    }
                }
                Transmit => push_unique(
                    &mut reasons,
                    "T events always have a scattering type (D, G, S or s)".into(),
                ),
                Volume => {
                    if t.scatters.contains(Scatter::Singular)
                        || t.scatters.contains(Scatter::Straight)
                    {
                        push_unique(
                            &mut reasons,
                            "volume events are D (isotropic) or G (anisotropic)".into(),
                        );
                    }
                    if none {
                        push_unique(
                            &mut reasons,
                            "V events always have a scattering type (D or G)".into(),
                        );
                    }
                }
                _ => {}
            }
        }
        return Some(reasons.join("; "));
    }
    if kinds
        .iter()
        .any(|&ty| t.labels.iter().all(|c| clause_can_hold(c, ty)))
    {
        return None;
    }
    for &ty in &kinds {
        match ty {
            Camera => push_unique(&mut reasons, "the camera event C carries no labels".into()),
            Background => push_unique(&mut reasons, "the background B carries no labels".into()),
            Light => {
                let mut r =
                    "an L event carries only its light's name, never a material label".to_string();
                let mprefixed = t.labels.iter().find_map(|c| match c {
                    LabelClause::AnyOf(refs) if !refs.iter().any(|r| ref_can_hold(r, ty)) => {
                        refs.iter().find(|r| r.spelling == LabelSpelling::MPrefix)
                    }
                    _ => None,
                });
                if let Some(m) = mprefixed {
                    let n = &short(&m.name);
                    let _ = write!(
                        r,
                        " (`'m{n}'` reads as material label `{n}`: write `o'm{n}'` for a light \
                         named m{n})"
                    );
                }
                push_unique(&mut reasons, r);
            }
            _ => {}
        }
    }
    Some(reasons.join("; "))
}

/// An L event carries only its light's name, so on a term that can only be `L` a quoted
/// `'mx'` is the light named `mx`, not material `x`: `<L'moon'>`, as pathlog prints paths,
/// reads back as the light moon. `m'x'` written explicitly stays a material label.
fn light_names_keep_their_m(pat: &mut EventPat) {
    let light = TypeSet::single(EventType::Light);
    for t in pat.terms.iter_mut().filter(|t| t.types == light) {
        for c in &mut t.labels {
            let (LabelClause::AnyOf(refs) | LabelClause::NoneOf(refs)) = c;
            for r in refs
                .iter_mut()
                .filter(|r| r.spelling == LabelSpelling::MPrefix)
            {
                r.name.insert(0, 'm');
                r.ns = LabelNs::ObjectOrLight;
                r.spelling = LabelSpelling::Plain;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lpe::ast::print;

    fn tree(text: &str, d: Dialect) -> String {
        match parse(text, d) {
            Ok(p) => print(&p.expr, d),
            Err(e) => panic!("{text:?} should parse:\n{e}"),
        }
    }

    fn vray(text: &str) -> String {
        tree(text, Dialect::VRay)
    }

    fn osl(text: &str) -> String {
        tree(text, Dialect::Osl)
    }

    fn err(text: &str, d: Dialect) -> ParseError {
        match parse(text, d) {
            Ok(p) => panic!("{text:?} should not parse, got {}", print(&p.expr, d)),
            Err(e) => e,
        }
    }

    fn warnings(text: &str, d: Dialect) -> Vec<Warning> {
        match parse(text, d) {
            Ok(p) => p.warnings,
            Err(e) => panic!("{text:?} should parse:\n{e}"),
        }
    }

    /// print → parse → print is a fixed point, and parsing the print gives the same tree
    /// (spans and label spellings aside, which printing normalises).
    fn assert_fixed_point(text: &str, d: Dialect) {
        let once = tree(text, d);
        let twice = tree(&once, d);
        assert_eq!(once, twice, "{text:?} in {d:?}");
    }

    /// The expressions of lpe-reference.md sections 2–4 (default dialect) and the trees
    /// they must parse to.
    const REFERENCE_VRAY: &[(&str, &str)] = &[
        // Section 2: atoms and labels.
        ("R", "<R.>"),
        ("<R.>", "<R.>"),
        ("<R>", "<R.>"),
        ("D", "<.D>"),
        ("<.D>", "<.D>"),
        (".", "<..>"),
        ("<L'key'>", "<L.'key'>"),
        ("<L.'key'>", "<L.'key'>"),
        ("C<RD>", "(<C.> <RD>)"),
        ("C<RD>L", "(<C.> <RD> <L.>)"),
        ("R'1'", "<R.'1'>"),
        ("<R.'1'>", "<R.'1'>"),
        ("C.'m1'.*", "(<C.> <..m'1'> <..>*)"),
        ("C<R[GS]'m1'>.'m1'+L", "(<C.> <R[GS]m'1'> <..m'1'>+ <L.>)"),
        ("R'1''mred'", "<R.'1'm'red'>"),
        ("R['1''2']", "<R.['1''2']>"),
        ("R[^'1''2']", "<R.[^'1''2']>"),
        ("[^'1''m2']", "<..[^'1'm'2']>"),
        ("'1'", "<..'1'>"),
        ("<..'1'>", "<..'1'>"),
        ("CD*'wall'L", "(<C.> <.D>* <..'wall'> <L.>)"),
        ("'key'", "<..'key'>"),
        ("C.'1'L", "(<C.> <..'1'> <L.>)"),
        // Section 4: presets.
        ("C.*", "(<C.> <..>*)"),
        ("C[OL]", "(<C.> [<O.> <L.>])"),
        ("CB", "(<C.> <B.>)"),
        ("C<R[GS]>L", "(<C.> <R[GS]> <L.>)"),
        (
            "C<RD>(.+L|.*[OB])",
            "(<C.> <RD> ((<..>+ <L.>) | (<..>* [<O.> <B.>])))",
        ),
        ("C<TD>.+L", "(<C.> <TD> <..>+ <L.>)"),
        ("C<R[GS]>.+L", "(<C.> <R[GS]> <..>+ <L.>)"),
        ("C<T[GS]>.+L", "(<C.> <T[GS]> <..>+ <L.>)"),
        ("CV.*", "(<C.> <V.> <..>*)"),
        ("CRL", "(<C.> <R.> <L.>)"),
        ("C.*L", "(<C.> <..>* <L.>)"),
        ("CR.+L", "(<C.> <R.> <..>+ <L.>)"),
        ("C<RD>.+L", "(<C.> <RD> <..>+ <L.>)"),
        ("CO", "(<C.> <O.>)"),
        ("C<RD>.*O", "(<C.> <RD> <..>* <O.>)"),
        ("C<RD>.*B", "(<C.> <RD> <..>* <B.>)"),
        ("CR'X'.+L", "(<C.> <R.'X'> <..>+ <L.>)"),
        ("CR[^'X''Y'].+L", "(<C.> <R.[^'X''Y']> <..>+ <L.>)"),
        ("CR[^'1''2'].+L", "(<C.> <R.[^'1''2']> <..>+ <L.>)"),
        ("C.'mX'.*", "(<C.> <..m'X'> <..>*)"),
        ("C<R[GS]'mX'>.'mX'+L", "(<C.> <R[GS]m'X'> <..m'X'>+ <L.>)"),
        ("C<[RT][SG]>+<TD>.+L", "(<C.> <[RT][GS]>+ <TD> <..>+ <L.>)"),
        ("C<[RT][SG]>*<TD>.+L", "(<C.> <[RT][GS]>* <TD> <..>+ <L.>)"),
        ("C<R[GS]'mcoat'>L", "(<C.> <R[GS]m'coat'> <L.>)"),
        ("C<R[GS]'mcoat'>.+L", "(<C.> <R[GS]m'coat'> <..>+ <L.>)"),
        ("C<R[GS]'msheen'>L", "(<C.> <R[GS]m'sheen'> <L.>)"),
        ("C<R[GS]'msheen'>.+L", "(<C.> <R[GS]m'sheen'> <..>+ <L.>)"),
        ("C<RD>.*[LO]", "(<C.> <RD> <..>* [<L.> <O.>])"),
        // Section 3: boolean operations.
        (
            "(C<RD>L)-(C<RD'cube'>L)",
            "((<C.> <RD> <L.>) - (<C.> <RD'cube'> <L.>))",
        ),
        (
            "C<RD>(.+L|.*[OB])-(C<RD>.*B)",
            "((<C.> <RD> ((<..>+ <L.>) | (<..>* [<O.> <B.>]))) - (<C.> <RD> <..>* <B.>))",
        ),
        ("(C<RD>.*O)|(CO)", "((<C.> <RD> <..>* <O.>) | (<C.> <O.>))"),
        ("^(C<RD>L)", "(^(<C.> <RD> <L.>))"),
        ("^C<RD>L", "(^(<C.> <RD> <L.>))"),
        (
            "(C<RD>L)&(C.*'cube'.*L)",
            "((<C.> <RD> <L.>) & (<C.> <..>* <..'cube'> <..>* <L.>))",
        ),
    ];

    #[test]
    fn reference_examples_parse_to_the_intended_trees() {
        for (text, want) in REFERENCE_VRAY {
            assert_eq!(vray(text), *want, "{text}");
            assert_fixed_point(text, Dialect::VRay);
        }
    }

    #[test]
    fn boolean_lowering() {
        let e = parse("C<RD>(.+L|.*[OB])-(C<RD>.*B)", Dialect::VRay)
            .unwrap()
            .expr;
        assert!(matches!(e, PathExpr::Diff(..)), "{e:?}");
        let e = parse("(C<RD>.*O)|(CO)", Dialect::VRay).unwrap().expr;
        match e {
            PathExpr::Path(Regex::Alt(xs)) => assert_eq!(xs.len(), 2),
            other => panic!("{other:?}"),
        }
        let e = parse("(C<RD>L)-(C<RD'cube'>L)", Dialect::VRay)
            .unwrap()
            .expr;
        match e {
            PathExpr::Diff(a, b) => {
                assert!(matches!(*a, PathExpr::Path(Regex::Concat(_))));
                assert!(matches!(*b, PathExpr::Path(Regex::Concat(_))));
            }
            other => panic!("{other:?}"),
        }
        // `-` is left-associative and binds looser than `&`, `&` looser than `^`.
        assert_eq!(
            vray("CL-CO-CB"),
            "(((<C.> <L.>) - (<C.> <O.>)) - (<C.> <B.>))"
        );
        assert_eq!(
            vray("CL&CO&CB"),
            "((<C.> <L.>) & (<C.> <O.>) & (<C.> <B.>))"
        );
        assert_eq!(
            vray("C.*-CL&^CO"),
            "((<C.> <..>*) - ((<C.> <L.>) & (^(<C.> <O.>))))"
        );
        // `|` is loosest; a union with a boolean operand is a Union, not an Alt.
        let e = parse("CL|CO-CB", Dialect::VRay).unwrap().expr;
        assert!(matches!(&e, PathExpr::Union(xs) if xs.len() == 2), "{e:?}");
        assert_eq!(
            print(&e, Dialect::VRay),
            "((<C.> <L.>) | ((<C.> <O.>) - (<C.> <B.>)))"
        );
        assert_eq!(vray("^^CL"), "(^(^(<C.> <L.>)))");
        assert_eq!(vray("CL|^CL"), "((<C.> <L.>) | (^(<C.> <L.>)))");
        // A whole-operand group keeps its own expression, however deeply parenthesised.
        assert_eq!(vray("(((CL-CO)))"), "((<C.> <L.>) - (<C.> <O.>))");
        assert_eq!(
            vray("((CL)|(CO))&CB"),
            "(((<C.> <L.>) | (<C.> <O.>)) & (<C.> <B.>))"
        );
        // Plain groups inside a concatenation and under a postfix.
        assert_eq!(vray("C(R|T)L"), "(<C.> (<R.> | <T.>) <L.>)");
        assert_eq!(vray("C(RD)*L"), "(<C.> (<R.> <.D>)* <L.>)");
        assert_eq!(vray("C((R))L"), "(<C.> <R.> <L.>)");
        assert_eq!(vray("(C)"), "<C.>");
        assert_eq!(vray("(C*)+"), "(<C.>*)+");
        // `|` has ordinary regex precedence (OSL binds it to the items beside it).
        assert_eq!(osl("CDL|CSL"), "((<C.> <.D> <L.>) | (<C.> <.S> <L.>))");
        // A leading `(` never truncates the expression (an OSL bug).
        assert_eq!(osl("(C)DL"), "(<C.> <.D> <L.>)");
    }

    #[test]
    fn single_items_are_not_wrapped() {
        let e = parse("C", Dialect::VRay).unwrap().expr;
        assert!(matches!(e, PathExpr::Path(Regex::Event(_))), "{e:?}");
        let e = parse("(C)|(L)", Dialect::VRay).unwrap().expr;
        match e {
            PathExpr::Path(Regex::Alt(xs)) => {
                assert!(xs.iter().all(|x| matches!(x, Regex::Event(_))))
            }
            other => panic!("{other:?}"),
        }
        let e = parse("C*", Dialect::VRay).unwrap().expr;
        assert!(matches!(e, PathExpr::Path(Regex::Repeat { .. })), "{e:?}");
    }

    #[test]
    fn osl_dialect() {
        // A bare label is always an event of its own, also right after C.
        assert_eq!(
            osl("C'alice''wall'+L"),
            "(<C.> <..'alice'> <..'wall'>+ <L.>)"
        );
        let e = parse("C'alice''wall'+L", Dialect::Osl).unwrap().expr;
        let PathExpr::Path(Regex::Concat(items)) = e else {
            panic!("not a concatenation")
        };
        // Camera, alice, (wall)+, light.
        assert_eq!(items.len(), 4);
        let Regex::Repeat {
            inner, min, max, ..
        } = &items[2]
        else {
            panic!("{:?}", items[2])
        };
        assert_eq!((*min, *max), (1, None));
        let Regex::Event(p) = &**inner else {
            panic!("{inner:?}")
        };
        let LabelClause::AnyOf(refs) = &p.terms[0].labels[0] else {
            panic!()
        };
        assert_eq!(refs[0].name, "wall");
        assert_eq!(refs[0].ns, LabelNs::Any);
        assert_eq!(osl("C.*'white'L"), "(<C.> <..>* <..'white'> <L.>)");
        assert_eq!(first_label("C.*'white'L", Dialect::Osl).ns, LabelNs::Any);
        // One namespace: `'m…'` is not special.
        assert_eq!(osl("C.'mred'L"), "(<C.> <..> <..'mred'> <L.>)");
        assert_eq!(osl("C<.'mred'>L"), "(<C.> <..'mred'> <L.>)");
        // Label sets outside `<…>` are events of their own too.
        assert_eq!(
            osl("CR[^'1''2'].+L"),
            "(<C.> <R.> <..[^'1''2']> <..>+ <L.>)"
        );
        assert_eq!(osl("CR['1''2']L"), "(<C.> <R.> [<..'1'> <..'2'>] <L.>)");
        // The explicit forms keep their namespace.
        assert_eq!(osl("C<.o'x'm'y'>L"), "(<C.> <..o'x'm'y'> <L.>)");
        // Booleans as in the default dialect.
        assert_eq!(
            osl("(C<RD>L)-(C<RD'cube'>L)"),
            "((<C.> <RD> <L.>) - (<C.> <RD'cube'> <L.>))"
        );
        // The camera rule holds inside `<…>` in both dialects.
        assert_eq!(err("<C'1'>", Dialect::Osl).column(), 3);
    }

    fn first_label(text: &str, d: Dialect) -> LabelRef {
        fn find(r: &Regex) -> Option<LabelRef> {
            match r {
                Regex::Event(p) => p.terms.iter().find_map(|t| {
                    t.labels.iter().find_map(|c| match c {
                        LabelClause::AnyOf(r) | LabelClause::NoneOf(r) => r.first().cloned(),
                    })
                }),
                Regex::Concat(xs) | Regex::Alt(xs) => xs.iter().find_map(find),
                Regex::Repeat { inner, .. } => find(inner),
            }
        }
        match parse(text, d).unwrap().expr {
            PathExpr::Path(r) => find(&r).expect("a label"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn label_namespaces() {
        use LabelNs::*;
        use LabelSpelling::*;
        let cases: &[(&str, Dialect, &str, LabelNs, LabelSpelling)] = &[
            ("C.'mred'", Dialect::VRay, "red", Material, MPrefix),
            ("C.'m'", Dialect::VRay, "m", ObjectOrLight, Plain),
            ("C.'red'", Dialect::VRay, "red", ObjectOrLight, Plain),
            (
                "C.o'mirror'",
                Dialect::VRay,
                "mirror",
                ObjectOrLight,
                Explicit,
            ),
            ("C.m'red'", Dialect::VRay, "red", Material, Explicit),
            ("C.m'mred'", Dialect::VRay, "mred", Material, Explicit),
            ("C'mred'", Dialect::Osl, "mred", Any, Plain),
            ("C o'x'", Dialect::Osl, "x", ObjectOrLight, Explicit),
            ("C m'x'", Dialect::Osl, "x", Material, Explicit),
            ("C<R m'x'>", Dialect::VRay, "x", Material, Explicit),
            (
                "C.' with space '",
                Dialect::VRay,
                " with space ",
                ObjectOrLight,
                Plain,
            ),
        ];
        for &(text, d, name, ns, spelling) in cases {
            let l = first_label(text, d);
            assert_eq!(
                (l.name.as_str(), l.ns, l.spelling),
                (name, ns, spelling),
                "{text}"
            );
        }
        let l = first_label("C.o'mirror'", Dialect::VRay);
        assert_eq!(l.span, Span::new(2, 11));
        // Object labels that begin with `m` print explicitly and read back the same.
        assert_eq!(vray("C.o'mirror'L"), "(<C.> <..o'mirror'> <L.>)");
    }

    #[test]
    fn qualification() {
        // Labels after any atom qualify it; consecutive labels all constrain that event.
        assert_eq!(vray("C<RD>'1'L"), "(<C.> <RD'1'> <L.>)");
        assert_eq!(vray("CD'1'L"), "(<C.> <.D'1'> <L.>)");
        assert_eq!(vray("C[RT]'1'L"), "(<C.> [<R.'1'> <T.'1'>] <L.>)");
        assert_eq!(vray("C[^R]'1'L"), "(<C.> <[^R].'1'> <L.>)");
        // A standalone label takes the labels after it.
        assert_eq!(vray("C.*'1''mred'L"), "(<C.> <..>* <..'1'm'red'> <L.>)");
        assert_eq!(vray("C.*'1'['2''3']L"), "(<C.> <..>* <..'1'['2''3']> <L.>)");
        // Whitespace between an atom and its labels is ignored.
        assert_eq!(vray("C R '1' [^ '2'] L"), "(<C.> <R.'1'[^'2']> <L.>)");
        // A `[` after an atom is a label set only when its first member is a label.
        assert_eq!(vray("C[OL]"), "(<C.> [<O.> <L.>])");
        assert_eq!(vray("CR[ ^ m'x']L"), "(<C.> <R.[^m'x']> <L.>)");
        // After `(`, `)`, a postfix or an operator, a label is an event of its own.
        assert_eq!(vray("C(R)'1'L"), "(<C.> <R.> <..'1'> <L.>)");
        assert_eq!(vray("CR*'1'L"), "(<C.> <R.>* <..'1'> <L.>)");
        assert_eq!(vray("C('1')L"), "(<C.> <..'1'> <L.>)");
        assert_eq!(vray("CL|'1'"), "((<C.> <L.>) | <..'1'>)");
        // Postfix binds after qualification.
        let e = parse("C.'m1'+", Dialect::VRay).unwrap().expr;
        let PathExpr::Path(Regex::Concat(items)) = e else {
            panic!()
        };
        let Regex::Repeat { inner, .. } = &items[1] else {
            panic!()
        };
        assert!(matches!(&**inner, Regex::Event(p) if p.terms[0].labels.len() == 1));
        // A positive set's labels are members of their own.
        assert_eq!(vray("C[O 'lamp']"), "(<C.> [<O.> <..'lamp'>])");
    }

    #[test]
    fn sets_and_slots() {
        // `[^D]` in the scattering slot includes "no scattering type".
        let e = parse("<R[^D]>", Dialect::VRay).unwrap().expr;
        let PathExpr::Path(Regex::Event(p)) = e else {
            panic!()
        };
        assert_eq!(
            p.terms[0].scatters,
            ScatterSet::single(Scatter::Diffuse).complement()
        );
        assert!(p.terms[0].scatters.contains(Scatter::None));
        assert_eq!(vray("<R[GS]>"), "<R[GS]>");
        assert_eq!(vray("<[^C]D>"), "<[^C]D>");
        assert_eq!(vray("C[^D]L"), "(<C.> <.[^D]> <L.>)");
        assert_eq!(vray("C[^RT]L"), "(<C.> <[^RT].> <L.>)");
        assert_eq!(vray("C[^CRTV]L"), "(<C.> <[LOB].> <L.>)");
        assert_eq!(vray("C.*[^'1' m'2']L"), "(<C.> <..>* <..[^'1'm'2']> <L.>)");
        assert_eq!(
            vray("C[<RD> <T[GS]> . S]L"),
            "(<C.> [<RD> <T[GS]> <..> <.S>] <L.>)"
        );
        assert_eq!(vray("C[^DGSs]"), "(<C.> <.[^DGSs]>)");
        assert_eq!(vray("<R ['1' '2']>"), "<R.['1''2']>");
        assert_eq!(vray("<R[GS]['1']>"), "<R[GS]'1'>");
    }

    #[test]
    fn whitespace_is_ignored() {
        assert_eq!(vray("C <R D> . + L"), vray("C<RD>.+L"));
        assert_eq!(
            vray(" C\t< R [ G S ] 'm1' >\n. 'm1' + L "),
            vray("C<R[GS]'m1'>.'m1'+L")
        );
        assert_eq!(vray("C . { 2 , 3 } L"), vray("C.{2,3}L"));
        assert_eq!(vray("( C L ) - ( C O )"), vray("(CL)-(CO)"));
        assert_eq!(vray("^ C L"), vray("^CL"));
        assert_eq!(vray("C [ ^ R T ] L"), vray("C[^RT]L"));
    }

    #[test]
    fn repetition_counts() {
        assert_eq!(vray("C.{2}L"), "(<C.> <..>{2} <L.>)");
        assert_eq!(vray("C.{2,}L"), "(<C.> <..>{2,} <L.>)");
        assert_eq!(vray("C.{2,5}L"), "(<C.> <..>{2,5} <L.>)");
        assert_eq!(vray("C.{0,1}L"), "(<C.> <..>? <L.>)");
        assert_eq!(vray("C.?L"), "(<C.> <..>? <L.>)");
        assert_eq!(vray("C.{256}L"), "(<C.> <..>{256} <L.>)");
        assert_eq!(vray("C.{000256}L"), "(<C.> <..>{256} <L.>)");
        assert_eq!(vray("C.{0}L"), "(<C.> <..>{0} <L.>)");
        assert_eq!(vray("C(RD){1,3}L"), "(<C.> (<R.> <.D>){1,3} <L.>)");
    }

    /// Malformed expressions: (text, dialect, 1-based column, part of the message).
    const ERRORS: &[(&str, Dialect, usize, &str)] = &[
        // The garbled rows of V-Ray's table.
        ("C<RD>(.+L).*[OB])", Dialect::VRay, 17, "unmatched `)`"),
        // The stray `2` between the two labels: labels are quoted.
        ("CR[^'1'2'].+L", Dialect::VRay, 8, "unexpected `2`"),
        ("CR[^'1'2'].+L", Dialect::Osl, 8, "unexpected `2`"),
        (
            "C<RD",
            Dialect::VRay,
            5,
            "expected `>` to close the `<` opened at column 2",
        ),
        ("C<<R>>L", Dialect::VRay, 3, "`<…>` does not nest"),
        ("", Dialect::VRay, 1, "empty expression"),
        ("   ", Dialect::VRay, 4, "empty expression"),
        (
            "C'unterminated",
            Dialect::VRay,
            2,
            "unterminated label: expected a closing `'`",
        ),
        ("C'unterminated", Dialect::Osl, 2, "unterminated label"),
        ("C[^]L", Dialect::VRay, 4, "empty set `[^]`"),
        ("C[]L", Dialect::VRay, 3, "empty set `[]`"),
        ("C<R*D>L", Dialect::VRay, 4, "unexpected `*`"),
        (
            "C[^RD]L",
            Dialect::VRay,
            5,
            "`D` is a scattering type, but this negated set began with an event type (`R` at column 4)",
        ),
        (
            "C[^R'1']L",
            Dialect::VRay,
            5,
            "is a label, but this negated set began with an event type",
        ),
        ("C<RX>L", Dialect::VRay, 4, "unexpected `X`"),
        (
            "C^<RD>L",
            Dialect::VRay,
            2,
            "`^` complements a whole path expression; it may only begin one: at the start, or after `(`, `|`, `-`, `&`",
        ),
        (
            "(^C)L",
            Dialect::VRay,
            2,
            "boolean operator `^` inside a concatenation",
        ),
        (
            "C'1'L",
            Dialect::VRay,
            2,
            "the camera event carries no labels: write `C.'1'` for the first surface hit labelled 1",
        ),
        (
            "C['1']L",
            Dialect::VRay,
            2,
            "the camera event carries no labels: write `C.['1']`",
        ),
        (
            "[C R]'1'",
            Dialect::VRay,
            6,
            "cannot qualify a set that holds `C`",
        ),
        (
            "<C'1'>",
            Dialect::VRay,
            3,
            "the camera event carries no labels; to constrain the first surface hit write `C.'1'`",
        ),
        (
            "C<[^RTVLOB]'x'>",
            Dialect::VRay,
            12,
            "the camera event carries no labels",
        ),
        (
            "D*+",
            Dialect::VRay,
            3,
            "at most one `*`, `+`, `?` or `{…}` per item: parenthesise to stack them, e.g. `(D*)+`",
        ),
        ("D??", Dialect::VRay, 3, "at most one"),
        ("D{2}*", Dialect::VRay, 5, "at most one"),
        ("D* {2}", Dialect::VRay, 4, "at most one"),
        (
            "C.{1000000}",
            Dialect::VRay,
            4,
            "repetition count 1000000 is above the limit of 256",
        ),
        (
            "C.{257}",
            Dialect::VRay,
            4,
            "repetition count 257 is above the limit of 256",
        ),
        (
            "C.{99999999999999999999999999}",
            Dialect::VRay,
            4,
            "repetition count 99999999999999999999… is above the limit of 256",
        ),
        (
            "C.{1,4294967297}",
            Dialect::VRay,
            6,
            "repetition count 4294967297 is above",
        ),
        (
            "C.{3,2}L",
            Dialect::VRay,
            3,
            "the minimum 3 is above the maximum 2 in `{3,2}`",
        ),
        ("C.{}L", Dialect::VRay, 4, "expected a repetition count"),
        ("C.{,3}L", Dialect::VRay, 4, "`{0,m}`"),
        (
            "C.{3",
            Dialect::VRay,
            5,
            "expected `}` to close the `{` opened at column 3",
        ),
        ("C.{3,x}", Dialect::VRay, 6, "unexpected `x`"),
        ("C()L", Dialect::VRay, 3, "empty group `()`"),
        (
            "C(|<RD>)L",
            Dialect::VRay,
            3,
            "empty alternative before `|`",
        ),
        (
            "C||L",
            Dialect::VRay,
            3,
            "empty alternative after the `|` at column 2",
        ),
        (
            "CL|",
            Dialect::VRay,
            4,
            "empty alternative after the `|` at column 3",
        ),
        ("|CL", Dialect::VRay, 1, "empty alternative before `|`"),
        (
            "CL-",
            Dialect::VRay,
            4,
            "missing right operand of the `-` at column 3",
        ),
        ("-CL", Dialect::VRay, 1, "missing left operand of `-`"),
        (
            "CL&&CO",
            Dialect::VRay,
            4,
            "missing right operand of the `&` at column 3",
        ),
        (
            "CL|^",
            Dialect::VRay,
            5,
            "the `^` at column 4 needs an expression",
        ),
        (
            "C(<RD>&<RG>)L",
            Dialect::VRay,
            7,
            "boolean operator `&` inside a concatenation is not supported: boolean operations apply to whole path expressions, e.g. `(C<RD>L)&(C.*'cube'.*L)`",
        ),
        (
            "C((CL)-(CO))L",
            Dialect::VRay,
            7,
            "boolean operator `-` inside a concatenation",
        ),
        (
            "C(((CL)-(CO)))L",
            Dialect::VRay,
            8,
            "boolean operator `-` inside a concatenation",
        ),
        (
            "(CL-CO)*",
            Dialect::VRay,
            4,
            "boolean operator `-` inside a repetition",
        ),
        ("C(R|T&V)L", Dialect::VRay, 6, "boolean operator `&`"),
        ("A", Dialect::VRay, 1, "unexpected `A`: expected an event"),
        ("C''L", Dialect::VRay, 2, "empty label `''`"),
        ("*L", Dialect::VRay, 1, "`*` has nothing to repeat"),
        ("(*)", Dialect::VRay, 2, "`*` has nothing to repeat"),
        ("C|{2}", Dialect::VRay, 3, "`{` has nothing to repeat"),
        ("C<D>L", Dialect::VRay, 3, "write `<.D>` or just `D`"),
        ("C<'x'>L", Dialect::VRay, 3, "write `<..'x'>` or just `'x'`"),
        (
            "C<['x']>L",
            Dialect::VRay,
            3,
            "a label cannot fill the first slot",
        ),
        (
            "C<>L",
            Dialect::VRay,
            3,
            "empty `<>`: expected an event type (C R T V L O B), `.` or a set after `<`",
        ),
        (
            "C<RT>L",
            Dialect::VRay,
            4,
            "the type slot is already filled",
        ),
        (
            "C<RDG>L",
            Dialect::VRay,
            5,
            "the scattering slot is already filled",
        ),
        (
            "C<R'1'D>L",
            Dialect::VRay,
            7,
            "the scattering type comes before the labels",
        ),
        (
            "C<R[D'1']>L",
            Dialect::VRay,
            6,
            "a label cannot be in this set",
        ),
        (
            "C<[D]>L",
            Dialect::VRay,
            4,
            "`D` is a scattering type, but this set is in the first slot",
        ),
        (
            "C<R[R]>L",
            Dialect::VRay,
            5,
            "`R` is an event type, but this set is in the second slot",
        ),
        ("C<R[]>L", Dialect::VRay, 5, "empty set `[]`"),
        (
            "C<[^CRTVLOB]>L",
            Dialect::VRay,
            3,
            "excludes every event type",
        ),
        (
            "C[^CRTVLOB]L",
            Dialect::VRay,
            2,
            "excludes every event type",
        ),
        ("C<R[GS]>L)", Dialect::VRay, 10, "unmatched `)`"),
        (")", Dialect::VRay, 1, "unmatched `)`"),
        (
            "(C<RD>L",
            Dialect::VRay,
            8,
            "expected `)` to close the `(` opened at column 1",
        ),
        ("(", Dialect::VRay, 2, "after the `(` at column 1"),
        ("C[[R]]L", Dialect::VRay, 3, "sets do not nest"),
        (
            "C[R^T]L",
            Dialect::VRay,
            4,
            "`^` negates a set only right after its `[`",
        ),
        (
            "C[^.]L",
            Dialect::VRay,
            4,
            "`.` (any event) cannot be in a negated set",
        ),
        (
            "C[^<RD>]L",
            Dialect::VRay,
            4,
            "`<…>` cannot be in a negated set",
        ),
        (
            "C[RL",
            Dialect::VRay,
            5,
            "expected `]` to close the `[` opened at column 2",
        ),
        (
            "CR['1'",
            Dialect::VRay,
            7,
            "expected `]` to close the `[` opened at column 3",
        ),
        (
            "CR['1' D]L",
            Dialect::VRay,
            8,
            "a set of labels holds only labels",
        ),
        ("C m 'x'", Dialect::VRay, 3, "unexpected `m`"),
        ("C.m 'x'", Dialect::Osl, 3, "no space before the quote"),
        ("C.oL", Dialect::VRay, 3, "unexpected `o`"),
        ("C<RD>x", Dialect::VRay, 6, "unexpected `x`"),
        ("C\"x\"L", Dialect::VRay, 2, "labels use single quotes"),
        ("C>L", Dialect::VRay, 2, "no `<` is open here"),
        ("C]L", Dialect::VRay, 2, "no `[` is open here"),
        ("C}", Dialect::VRay, 2, "no `{` is open here"),
        ("C,L", Dialect::VRay, 2, "unexpected `,`"),
        ("C<RD>L\u{1}", Dialect::VRay, 7, "unexpected `\\u{1}`"),
        ("Cé", Dialect::VRay, 2, "unexpected `é`"),
    ];

    #[test]
    fn errors_point_at_the_column() {
        for &(text, d, col, msg) in ERRORS {
            let e = err(text, d);
            assert_eq!(e.column(), col, "{text:?} in {d:?}:\n{e}");
            assert!(
                e.message.contains(msg),
                "{text:?}: message {:?} lacks {msg:?}",
                e.message
            );
            assert_eq!(e.what, "expression");
            assert_eq!(e.input, text);
            assert!(
                e.start <= e.end && e.end <= text.chars().count(),
                "{text:?}: {e:?}"
            );
        }
    }

    #[test]
    fn exact_error_messages() {
        let e = err("C<RD", Dialect::VRay);
        assert_eq!(
            e.to_string(),
            "malformed expression at column 5: expected `>` to close the `<` opened at column 2\n  C<RD\n      ^"
        );
        let e = err("C'unterminated", Dialect::VRay);
        assert_eq!((e.start, e.end), (1, 14));
        let e = err("C(<RD>&<RG>)L", Dialect::VRay);
        assert_eq!(
            e.message,
            "boolean operator `&` inside a concatenation is not supported: boolean operations apply to whole path expressions, e.g. `(C<RD>L)&(C.*'cube'.*L)`"
        );
        let e = err("CR[^'1'2'].+L", Dialect::VRay);
        assert_eq!(
            e.message,
            "unexpected `2`: expected a label `'name'` or `]` (a set of labels holds only labels) (labels are written in quotes, e.g. `'2'`)"
        );
        let e = err("C.{3,2}L", Dialect::VRay);
        assert_eq!((e.start, e.end), (2, 7));
        assert_eq!(
            e.message,
            "the minimum 3 is above the maximum 2 in `{3,2}`: write `{2,3}`"
        );
    }

    #[test]
    fn error_columns_count_characters_not_bytes() {
        let e = err("C.'é'é", Dialect::VRay);
        assert_eq!(e.column(), 6);
    }

    #[test]
    fn deep_nesting_is_bounded() {
        let deep = "(".repeat(100_000) + "C" + &")".repeat(100_000);
        let e = err(&deep, Dialect::VRay);
        assert_eq!(e.column(), MAX_NESTING + 1);
        assert!(
            e.message.contains("nesting deeper than 256 levels"),
            "{}",
            e.message
        );
        // Exactly at the limit is fine.
        let ok = "(".repeat(MAX_NESTING) + "C" + &")".repeat(MAX_NESTING);
        assert_eq!(vray(&ok), "<C.>");
        let ok = "(C".repeat(MAX_NESTING) + &"*)".repeat(MAX_NESTING);
        assert!(parse(&ok, Dialect::VRay).is_ok());
        let ok = "(C|".repeat(MAX_NESTING) + "L" + &")*".repeat(MAX_NESTING);
        assert!(parse(&ok, Dialect::VRay).is_ok());
        // `^` counts as a level, so a long run of carets cannot recurse without bound.
        let carets = "^".repeat(100_000) + "CL";
        assert_eq!(err(&carets, Dialect::VRay).column(), MAX_NESTING + 1);
        let mixed = "(^".repeat(50_000) + "CL" + &")".repeat(50_000);
        assert!(err(&mixed, Dialect::Osl).message.contains("nesting deeper"));
        // A long `-` chain nests to the left: bounded by the tree height.
        let chain = "CL".to_string() + &"-CL".repeat(100_000);
        let e = err(&chain, Dialect::VRay);
        assert!(
            e.message.contains("nests deeper than 1024 levels"),
            "{}",
            e.message
        );
        let chain = "CL".to_string() + &"-CL".repeat(1000);
        assert!(parse(&chain, Dialect::VRay).is_ok());
        let unclosed = "(".repeat(100_000);
        assert_eq!(err(&unclosed, Dialect::VRay).column(), MAX_NESTING + 1);
        let angles = "<".repeat(100_000);
        assert!(parse(&angles, Dialect::VRay).is_err());
        let sets = "[".repeat(100_000);
        assert!(parse(&sets, Dialect::VRay).is_err());
    }

    #[test]
    fn megabyte_inputs_parse_in_linear_time() {
        const N: usize = 1 << 20;
        let start = std::time::Instant::now();
        let cases: Vec<String> = vec![
            "C".repeat(N),
            "C".to_string() + &"|C".repeat(N / 2),
            "CL".to_string() + &"&CL".repeat(N / 3),
            "C".to_string() + &" ".repeat(N) + "L",
            "C".to_string() + &"<R[GS]'m1'>".repeat(N / 11),
            "C.".to_string() + &"'a'".repeat(N / 3),
            "C[".to_string() + &"R".repeat(N) + "]",
            "C[^".to_string() + &"'a'".repeat(N / 3) + "]",
            "C.*[^".to_string() + &"'a'".repeat(N / 3) + "]",
            "C.*[".to_string() + &"'a'".repeat(N / 3) + "]",
            "C['".to_string() + &"a".repeat(N),
            "C.{".to_string() + &"9".repeat(N) + "}",
            "C".to_string() + &"(R)*".repeat(N / 4),
            "C[".to_string() + &"<R>".repeat(N / 6) + "]" + &"'a'".repeat(N / 6),
            "C[".to_string() + &"R".repeat(N / 2) + "][" + &"'a'".repeat(N / 6) + "]",
            "'".repeat(N),
            ")".repeat(N),
            "C".to_string() + &"[R'x']".repeat(N / 6),
        ];
        for text in &cases {
            for d in [Dialect::VRay, Dialect::Osl] {
                // Messages quote the input, but never all of a huge one.
                if let Err(e) = parse(text, d) {
                    assert!(e.message.len() < 1000, "{}", &e.message[..1000]);
                }
            }
        }
        // Generous: linear parsing of these takes well under a second even unoptimised.
        assert!(start.elapsed().as_secs() < 60, "{:?}", start.elapsed());
    }

    fn assert_warns(text: &str, d: Dialect, want: &str, span: (usize, usize)) {
        let w = warnings(text, d);
        assert_eq!(w.len(), 1, "{text}: {w:?}");
        assert_eq!(w[0].message, want, "{text}");
        assert_eq!(w[0].span, Some(span), "{text}");
    }

    #[test]
    fn never_matching_terms_warn() {
        assert_warns(
            "C<Rs>L",
            Dialect::VRay,
            "`<Rs>` never matches: straight scattering `s` only occurs with T",
            (1, 5),
        );
        assert_warns(
            "C<LD>",
            Dialect::VRay,
            "`<LD>` never matches: `L` has no scattering type",
            (1, 5),
        );
        assert_warns(
            "C<CD>",
            Dialect::VRay,
            "`<CD>` never matches: `C` has no scattering type",
            (1, 5),
        );
        assert_warns(
            "C<VS>L",
            Dialect::Osl,
            "`<VS>` never matches: volume events are D (isotropic) or G (anisotropic)",
            (1, 5),
        );
        assert_warns(
            "C<[LO]D>",
            Dialect::VRay,
            "`<[LO]D>` never matches: `L`, `O` have no scattering type",
            (1, 8),
        );
        assert_warns(
            "C<R[^DGSs]>L",
            Dialect::VRay,
            "`<R[^DGSs]>` never matches: R events always have a scattering type (D, G or S)",
            (1, 11),
        );
        assert_warns(
            "CB'sky'",
            Dialect::VRay,
            "`<B.'sky'>` never matches: the background B carries no labels",
            (1, 7),
        );
        assert_warns(
            "C.*<Lm'key'>",
            Dialect::VRay,
            "`<L.m'key'>` never matches: an L event carries only its light's name, never a \
             material label",
            (3, 12),
        );
        assert_warns(
            "C.*<Lm'key'>",
            Dialect::Osl,
            "`<L.m'key'>` never matches: an L event carries only its light's name, never a \
             material label",
            (3, 12),
        );
        // One member of a set.
        assert_warns(
            "C[<Rs> <Ts>]L",
            Dialect::VRay,
            "`<Rs>` never matches: straight scattering `s` only occurs with T",
            (1, 12),
        );
        // A set's label members are events of their own.
        assert_warns(
            "C[R'1']L",
            Dialect::VRay,
            "in `[R'1']`, the label `'1'` is a member of its own (any event labelled 1), not a \
             label of the other members: write e.g. `<R.'1'>` inside the set for a reflection \
             with that label",
            (3, 6),
        );
        // Light names, object labels, negated labels and OSL's single namespace are fine.
        for (text, d) in [
            ("C.*<L'key'>", Dialect::VRay),
            ("C.*'key'", Dialect::VRay),
            ("C.*<L'key'>", Dialect::Osl),
            ("C.*<L'mkey'>", Dialect::Osl),
            ("C.*<L'mkey'>", Dialect::VRay),
            ("C.*B[^'x']", Dialect::VRay),
            ("C.*<[LB]'key'>", Dialect::VRay),
            ("C<Ts>L", Dialect::VRay),
            ("C<V[^S]>L", Dialect::VRay),
        ] {
            assert_eq!(warnings(text, d), vec![], "{text}");
        }
    }

    #[test]
    fn presets_and_reference_examples_do_not_warn() {
        for (text, _) in REFERENCE_VRAY {
            assert_eq!(warnings(text, Dialect::VRay), vec![], "{text}");
        }
    }

    /// Varied expressions whose printed form must read back to the same print.
    const VARIED: &[&str] = &[
        "C.*",
        "C<RD>L",
        "C<R[GS]'m1'>.'m1'+L",
        "CR[^'1''2'].+L",
        "C[^D]+L",
        "C[^RT]*[LO]",
        "C<[^RT][^D]>?B",
        "C<T s>+<TD>.+L",
        "C<.[GS]>{2,5}L",
        "C<.[GS]>{3,}L",
        "C<.[GS]>{4}L",
        "C(<RD>|<TS>)*L",
        "C((RD)+T)?L",
        "C(((R)))L",
        "(C<RD>L)-(C<RD'cube'>L)",
        "(C<RD>L)-(C<RD'cube'>L)-(CRL)",
        "CL|CO-CB&CL",
        "^(C.*L)|CB",
        "^^C.*",
        "(C<RD>.*O)|(CO)",
        "((CL|CO)-CB)&^(C.*'x'.*L)",
        "C.o'mirror'.*L",
        "C.m'red'o'floor'.*L",
        "C<R.o'm'>L",
        "C<R.[^o'a'm'b''c']>L",
        "C.*'a''b'L",
        "C.*['a''b']L",
        "C.*[^'a''mb']L",
        "C[O 'lamp' <RD'x'>]",
        "C<L'key'>",
        "C.*<L'key'>",
        "C.'wall'+L",
        "CD*'wall'L",
        "C<V[DG]>+B",
        "C<[CR]S>L",
        "C[<R.> <T.> <V.>]L",
        "C.{0}L",
        "C.{0,1}L",
        "C(.{2}){3}L",
        "C<Rs>L",
        "C (R | T D | V) + L",
        "'x'",
        "(C)",
    ];

    #[test]
    fn print_parse_print_is_a_fixed_point() {
        for d in [Dialect::VRay, Dialect::Osl] {
            for text in VARIED {
                assert_fixed_point(text, d);
            }
            for (text, _) in REFERENCE_VRAY {
                assert_fixed_point(text, d);
            }
        }
        // Labels right after `C` are events of their own in the OSL dialect only.
        for text in [
            "C'a''b'L",
            "C['a''b']L",
            "C[^'a''mb']L",
            "C'alice''wall'+L",
            "C'1'L",
            "C'wall'+L",
        ] {
            assert_fixed_point(text, Dialect::Osl);
        }
    }

    #[test]
    fn parsing_the_print_gives_the_same_tree_modulo_spans() {
        /// Clears spans and spellings, which printing normalises.
        fn norm(text: &str, d: Dialect) -> String {
            let printed = print(&parse(text, d).unwrap().expr, d);
            print(&parse(&printed, d).unwrap().expr, d)
        }
        for d in [Dialect::VRay, Dialect::Osl] {
            for text in VARIED {
                let a = parse(text, d).unwrap().expr;
                let b = parse(&print(&a, d), d).unwrap().expr;
                assert_eq!(print(&a, d), print(&b, d));
                assert_eq!(norm(text, d), print(&b, d));
                assert!(is_same_shape(&a, &b), "{text}");
            }
        }
    }

    /// Same tree up to spans and label spellings.
    fn is_same_shape(a: &PathExpr, b: &PathExpr) -> bool {
        fn pat(a: &EventPat, b: &EventPat) -> bool {
            a.terms.len() == b.terms.len()
                && a.terms.iter().zip(&b.terms).all(|(x, y)| {
                    x.types == y.types
                        && x.scatters == y.scatters
                        && x.labels.len() == y.labels.len()
                        && x.labels.iter().zip(&y.labels).all(|(c, e)| match (c, e) {
                            (LabelClause::AnyOf(r), LabelClause::AnyOf(s))
                            | (LabelClause::NoneOf(r), LabelClause::NoneOf(s)) => {
                                r.len() == s.len()
                                    && r.iter()
                                        .zip(s)
                                        .all(|(r, s)| r.name == s.name && r.ns == s.ns)
                            }
                            _ => false,
                        })
                })
        }
        fn re(a: &Regex, b: &Regex) -> bool {
            match (a, b) {
                (Regex::Event(x), Regex::Event(y)) => pat(x, y),
                (Regex::Concat(x), Regex::Concat(y)) | (Regex::Alt(x), Regex::Alt(y)) => {
                    x.len() == y.len() && x.iter().zip(y).all(|(x, y)| re(x, y))
                }
                (
                    Regex::Repeat {
                        inner: i,
                        min: m,
                        max: n,
                        ..
                    },
                    Regex::Repeat {
                        inner: j,
                        min: o,
                        max: p,
                        ..
                    },
                ) => m == o && n == p && re(i, j),
                _ => false,
            }
        }
        match (a, b) {
            (PathExpr::Path(x), PathExpr::Path(y)) => re(x, y),
            (PathExpr::Union(x), PathExpr::Union(y)) | (PathExpr::Inter(x), PathExpr::Inter(y)) => {
                x.len() == y.len() && x.iter().zip(y).all(|(x, y)| is_same_shape(x, y))
            }
            (PathExpr::Diff(a, b), PathExpr::Diff(c, d)) => {
                is_same_shape(a, c) && is_same_shape(b, d)
            }
            (PathExpr::Not(a), PathExpr::Not(b)) => is_same_shape(a, b),
            _ => false,
        }
    }

    #[test]
    fn spans() {
        let e = parse("C <RD'1'> 'x' (R) *", Dialect::VRay).unwrap().expr;
        let PathExpr::Path(Regex::Concat(items)) = e else {
            panic!()
        };
        let Regex::Event(p) = &items[1] else { panic!() };
        // An atom's span runs to its last qualifying label.
        assert_eq!(p.span, Span::new(2, 13));
        assert_eq!(p.terms[0].labels.len(), 2);
        let Regex::Repeat { span, .. } = &items[2] else {
            panic!()
        };
        // A repetition's span is its postfix operator.
        assert_eq!(*span, Span::new(18, 19));
    }
}
