//! The canonical printer: `parse(print(f)) == f` for every formula.
//!
//! Output uses the symbol syntax, explicit intervals (`[0,inf]` included), predicates in their
//! normalised form `a·s > c`, and only the parentheses that precedence and the shape of the
//! tree need: a chain `a & b & c` is written flat when it is exactly the balanced tree the
//! parser builds for it, and grouped with parentheses where it is not.
//!
//! Printing is linear in the size of the arena, however much is shared. A shared subformula
//! of more than 8 printed nodes (`ast::INLINE_PRINT_SIZE`) is written once, as
//! `let _f7 = …;` before the formula (named by its node index, with more underscores if a
//! channel could clash), and by name where it is used; smaller ones are repeated. Re-parsing
//! the text gives the same arena, so printing is a fixed point. The text re-parses whenever
//! it names at most [`crate::MAX_LETS`] subformulas.
//!
//! Recursion depth is the tree height, which the parser bounds by [`crate::MAX_NESTING`].

use core::fmt::{self, Write};

use crate::ast::{Comparison, Formula, Interval, Node, NodeId};
use crate::parse::prec;

impl<const N: usize> Formula<N> {
    /// A [`fmt::Display`] of the formula in canonical text, naming channels from `channels`
    /// (the list it was parsed against).
    ///
    /// # Examples
    /// ```
    /// let channels = ["x", "y"];
    /// let phi = pastel_stl::parse("always[0,3] (x < 1 and not y >= 2)", &channels).unwrap();
    /// let text = phi.display(&channels).to_string();
    /// assert_eq!(text, "G[0,3] (-x > -1.0 & !y >= 2.0)");
    /// assert_eq!(pastel_stl::parse(&text, &channels).unwrap(), phi);
    ///
    /// // A large subformula used twice is printed once.
    /// let spec = "let box = x >= 1 & x <= 3 & y >= 7 & y <= 9;
    ///             F[0,5] box & G[0,9] (y > 0 -> box)";
    /// let phi = pastel_stl::parse(spec, &channels).unwrap();
    /// let text = phi.display(&channels).to_string();
    /// assert!(text.starts_with("let _f6 = x >= 1.0 & -x >= -3.0 & y >= 7.0 & -y >= -9.0; "));
    /// assert_eq!(pastel_stl::parse(&text, &channels).unwrap(), phi);
    /// ```
    pub fn display<'a>(&'a self, channels: &'a [&'a str]) -> Display<'a, N> {
        Display {
            formula: self,
            channels,
        }
    }
}

/// The canonical text of a formula; see [`Formula::display`].
#[derive(Clone, Copy)]
pub struct Display<'a, const N: usize> {
    formula: &'a Formula<N>,
    channels: &'a [&'a str],
}

impl<const N: usize> fmt::Display for Display<'_, N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.formula.is_empty() {
            return Ok(());
        }
        let root = self.formula.root();
        let mut names = None;
        for (id, _) in self.formula.nodes() {
            if id != root && self.formula.is_named(id) {
                let underscores = *names.get_or_insert_with(|| self.name_underscores());
                f.write_str("let ")?;
                name(f, underscores, id)?;
                f.write_str(" = ")?;
                self.node(f, id, 0, underscores, false)?;
                f.write_str("; ")?;
            }
        }
        self.node(f, root, 0, names.unwrap_or(1), true)
    }
}

fn precedence(node: &Node) -> u8 {
    match node {
        Node::Implies(..) => prec::IMPLIES,
        Node::Or(..) => prec::OR,
        Node::And(..) => prec::AND,
        Node::Until(..) => prec::UNTIL,
        Node::Not(_) | Node::Always(..) | Node::Eventually(..) => prec::UNARY,
        Node::True | Node::False | Node::Predicate(_) => prec::UNARY + 1,
    }
}

/// Writes the `let` name of node `id`: `underscores` × `_`, then `f` and the node index.
fn name(f: &mut fmt::Formatter<'_>, underscores: usize, id: NodeId) -> fmt::Result {
    for _ in 0..underscores {
        f.write_char('_')?;
    }
    write!(f, "f{}", id.index())
}

impl<const N: usize> Display<'_, N> {
    /// How many leading underscores make `…f<digits>` a name that no channel has. A channel
    /// can rule out one count only, so this stops after at most `channels + 1` tries.
    fn name_underscores(&self) -> usize {
        let clashes = |underscores: usize| {
            self.channels.iter().any(|c| {
                let rest = c.trim_start_matches('_');
                c.len() - rest.len() == underscores
                    && rest.strip_prefix('f').is_some_and(|digits| {
                        !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit())
                    })
            })
        };
        (1..).find(|&u| !clashes(u)).unwrap_or(1)
    }

    /// Prints `id`, in parentheses if it binds looser than `min_prec`, or by its `let` name
    /// if it has one and `by_name`. Recursion depth is the tree height.
    fn node(
        &self,
        f: &mut fmt::Formatter<'_>,
        id: NodeId,
        min_prec: u8,
        underscores: usize,
        by_name: bool,
    ) -> fmt::Result {
        if by_name && self.formula.is_named(id) {
            return name(f, underscores, id);
        }
        let node = self.formula.node(id);
        let paren = precedence(node) < min_prec;
        if paren {
            f.write_char('(')?;
        }
        let child = |f: &mut fmt::Formatter<'_>, c: NodeId, min_prec: u8| {
            self.node(f, c, min_prec, underscores, true)
        };
        match *node {
            Node::True => f.write_str("true")?,
            Node::False => f.write_str("false")?,
            Node::Predicate(ref p) => {
                let terms = self.formula.terms(p);
                if terms.is_empty() {
                    f.write_str("0")?;
                }
                for (i, t) in terms.iter().enumerate() {
                    let negative = t.coefficient.is_sign_negative();
                    match (i, negative) {
                        (0, false) => {}
                        (0, true) => f.write_char('-')?,
                        (_, false) => f.write_str(" + ")?,
                        (_, true) => f.write_str(" - ")?,
                    }
                    let magnitude = t.coefficient.abs();
                    if magnitude != 1.0 {
                        write!(f, "{magnitude:?}*")?;
                    }
                    let name = self
                        .channels
                        .get(t.channel as usize)
                        .copied()
                        .unwrap_or("?");
                    f.write_str(name)?;
                }
                let op = match p.comparison {
                    Comparison::Greater => ">",
                    Comparison::GreaterOrEqual => ">=",
                };
                write!(f, " {op} {:?}", p.constant)?;
            }
            Node::Not(c) => {
                f.write_char('!')?;
                child(f, c, prec::UNARY)?;
            }
            Node::And(..) => self.chain(f, id, " & ", prec::AND + 1, underscores)?,
            Node::Or(..) => self.chain(f, id, " | ", prec::OR + 1, underscores)?,
            Node::Implies(l, r) => {
                child(f, l, prec::IMPLIES + 1)?;
                f.write_str(" -> ")?;
                child(f, r, prec::IMPLIES)?;
            }
            Node::Always(i, c) | Node::Eventually(i, c) => {
                f.write_char(if matches!(node, Node::Always(..)) {
                    'G'
                } else {
                    'F'
                })?;
                interval(f, i)?;
                f.write_char(' ')?;
                child(f, c, prec::UNARY)?;
            }
            Node::Until(i, l, r) => {
                child(f, l, prec::UNARY)?;
                f.write_str(" U")?;
                interval(f, i)?;
                f.write_char(' ')?;
                child(f, r, prec::UNARY)?;
            }
        }
        if paren {
            f.write_char(')')?;
        }
        Ok(())
    }

    /// An `&` or `|` node: flat (`a & b & c`) when it is the parser's tree for that chain,
    /// else its two operands, each grouped in parentheses if it is a chain of its own.
    fn chain(
        &self,
        f: &mut fmt::Formatter<'_>,
        id: NodeId,
        op: &str,
        operand_prec: u8,
        underscores: usize,
    ) -> fmt::Result {
        let node = self.formula.node(id);
        let (Node::And(l, r) | Node::Or(l, r)) = *node else {
            return Ok(());
        };
        if !self.formula.entries[id.index()].flat {
            self.node(f, l, operand_prec, underscores, true)?;
            f.write_str(op)?;
            return self.node(f, r, operand_prec, underscores, true);
        }
        for (i, c) in [l, r].into_iter().enumerate() {
            if i == 1 {
                f.write_str(op)?;
            }
            if self.formula.continues_chain(node, c) {
                self.chain(f, c, op, operand_prec, underscores)?;
            } else {
                self.node(f, c, operand_prec, underscores, true)?;
            }
        }
        Ok(())
    }
}

fn interval(f: &mut fmt::Formatter<'_>, i: Interval) -> fmt::Result {
    match i.hi {
        Some(hi) => write!(f, "[{},{}]", i.lo, hi),
        None => write!(f, "[{},inf]", i.lo),
    }
}
