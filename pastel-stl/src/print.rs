//! The canonical printer: `parse(print(f)) == f` for every formula.
//!
//! Output uses the symbol syntax, explicit intervals (`[0,inf]` included), predicates in their
//! normalised form `a·s > c`, and only the parentheses that precedence needs. Shared
//! subformulas are printed where they occur; re-parsing shares them again.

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
        self.node(f, self.formula.root(), 0)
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

impl<const N: usize> Display<'_, N> {
    /// Prints `id`, in parentheses if it binds looser than `min_prec`. Recursion depth is the
    /// tree height, at most [`crate::MAX_NESTING`].
    fn node(&self, f: &mut fmt::Formatter<'_>, id: NodeId, min_prec: u8) -> fmt::Result {
        let node = self.formula.node(id);
        let paren = precedence(node) < min_prec;
        if paren {
            f.write_char('(')?;
        }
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
                self.node(f, c, prec::UNARY)?;
            }
            Node::And(l, r) => self.infix(f, l, " & ", r, prec::AND, prec::AND + 1)?,
            Node::Or(l, r) => self.infix(f, l, " | ", r, prec::OR, prec::OR + 1)?,
            Node::Implies(l, r) => self.infix(f, l, " -> ", r, prec::IMPLIES + 1, prec::IMPLIES)?,
            Node::Always(i, c) | Node::Eventually(i, c) => {
                f.write_char(if matches!(node, Node::Always(..)) {
                    'G'
                } else {
                    'F'
                })?;
                interval(f, i)?;
                f.write_char(' ')?;
                self.node(f, c, prec::UNARY)?;
            }
            Node::Until(i, l, r) => {
                self.node(f, l, prec::UNARY)?;
                f.write_str(" U")?;
                interval(f, i)?;
                f.write_char(' ')?;
                self.node(f, r, prec::UNARY)?;
            }
        }
        if paren {
            f.write_char(')')?;
        }
        Ok(())
    }

    fn infix(
        &self,
        f: &mut fmt::Formatter<'_>,
        l: NodeId,
        op: &str,
        r: NodeId,
        l_prec: u8,
        r_prec: u8,
    ) -> fmt::Result {
        self.node(f, l, l_prec)?;
        f.write_str(op)?;
        self.node(f, r, r_prec)
    }
}

fn interval(f: &mut fmt::Formatter<'_>, i: Interval) -> fmt::Result {
    match i.hi {
        Some(hi) => write!(f, "[{},{}]", i.lo, hi),
        None => write!(f, "[{},inf]", i.lo),
    }
}
