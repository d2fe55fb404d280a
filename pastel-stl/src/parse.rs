//! Recursive-descent parser for the dialect of `docs/stl.md`.
//!
//! The parser writes straight into a [`Formula`]'s fixed storage. `let` definitions are
//! checked where they stand and expanded where they are used (the arena hash-conses, so an
//! expansion used twice is stored once); definitions that are never used leave nothing behind.
//! Recursion is bounded by [`MAX_NESTING`], so no input can overflow the stack.
//!
//! A chain `φ1 & φ2 & … & φn` (likewise `|`) is read in a loop and stored as a balanced binary
//! tree, built as a binary counter builds its carries: each new operand is merged with the
//! previous subtree of the same size, and the leftover subtrees are joined right to left at
//! the end. The first half of a chain of n is then the largest power of two below n, the tree
//! is ⌈log₂ n⌉ deep, and min/max being associative, every value is exactly the left fold's.
//! Chains do not count towards the nesting limit.

use heapless::Vec;

use crate::ast::{Comparison, Entry, Formula, Interval, Node, NodeId, Predicate, Term};
use crate::error::{ParseError, ParseErrorKind as Kind};
use crate::lex::{Keyword, Spanned, Token, next_token};

/// Deepest nesting accepted: of parentheses, prefix operators and `let` expansions while
/// parsing, and of the resulting tree. Deep enough for any hand-written spec. Chains of `&`
/// and `|` are balanced and do not count: a conjunction of 65,535 operands is 17 levels deep.
///
/// The parser's stack grows with nesting. Measured on a Cortex-M3 (`tests/mcu.rs`, rustc
/// 1.96, opt-level 3, the formula in a `static`): about 225 bytes per level of parentheses,
/// 105 per prefix operator and 120 per right-nested `->`, on top of 3.4 KiB; 17.2 KiB at this
/// limit, 4.5 KiB for the paper's specifications.
/// Firmware with a smaller stack parses with [`Formula::load_with_depth`] and a lower limit.
pub const MAX_NESTING: usize = 64;

/// Most `let` definitions in one spec.
pub const MAX_LETS: usize = 64;

/// Pending subtrees of the chains being read, all nesting levels together. A chain of n
/// operands holds at most ⌈log₂ n⌉ + 1 of them while it is read.
const MAX_PENDING: usize = 64;

/// Parses `source` against the channel names `channels` into a formula of default capacity.
///
/// # Errors
/// A [`ParseError`] with the byte offset of the first problem: lexing, grammar, unknown names,
/// bad intervals, non-linear terms, too deep or over capacity.
///
/// # Examples
/// ```
/// let phi = pastel_stl::parse("G[0,10] (x > 1 & y <= 2 * x)", &["x", "y"]).unwrap();
/// assert_eq!(phi.horizon(phi.root()), 10);
/// ```
pub fn parse(source: &str, channels: &[&str]) -> Result<Formula, ParseError> {
    Formula::parse(source, channels)
}

impl<const N: usize> Formula<N> {
    /// Parses `source` against the channel names `channels`, into storage for `N` nodes.
    ///
    /// This builds the formula on the caller's stack; firmware with little stack can
    /// [`Formula::load`] into a `static` instead.
    ///
    /// # Errors
    /// See [`parse`].
    pub fn parse(source: &str, channels: &[&str]) -> Result<Self, ParseError> {
        let mut formula = Formula::empty();
        formula.load(source, channels)?;
        Ok(formula)
    }

    /// Parses `source` into this formula's own storage, replacing what it held: no second
    /// formula is built, so the only stack used is the parser's own (measured in the README).
    ///
    /// # Errors
    /// See [`parse`]. On error the formula is left empty.
    pub fn load(&mut self, source: &str, channels: &[&str]) -> Result<(), ParseError> {
        self.load_with_depth(source, channels, MAX_NESTING)
    }

    /// [`Formula::load`] with nesting limited to `max_depth` levels instead of
    /// [`MAX_NESTING`] (the smaller of the two applies), so that a firmware with a small stack
    /// bounds what parsing can use: see [`MAX_NESTING`] for the cost per level.
    ///
    /// # Errors
    /// As [`Formula::load`]; `TooDeep` past `max_depth`.
    ///
    /// # Examples
    /// ```
    /// use pastel_stl::{Formula, ParseErrorKind};
    /// let mut phi: Formula<32> = Formula::empty();
    /// phi.load_with_depth("!(!(x > 0))", &["x"], 4).unwrap();
    /// let err = phi.load_with_depth("!(!(!(x > 0)))", &["x"], 4).unwrap_err();
    /// assert_eq!(err.kind, ParseErrorKind::TooDeep);
    /// ```
    pub fn load_with_depth(
        &mut self,
        source: &str,
        channels: &[&str],
        max_depth: usize,
    ) -> Result<(), ParseError> {
        self.entries.clear();
        self.terms.clear();
        self.channels_read = 0;
        if channels.len() > u16::MAX as usize {
            return Err(ParseError::new(0, 0, Kind::TooManyChannels));
        }
        if source.len() > u32::MAX as usize {
            return Err(ParseError::new(0, 0, Kind::SourceTooLong));
        }
        let result = match next_token(source, 0) {
            Ok(current) => {
                let mut parser = Parser {
                    src: source,
                    channels,
                    current,
                    lets: Vec::new(),
                    visible_lets: 0,
                    depth: 0,
                    max_depth: max_depth.min(MAX_NESTING),
                    pending: Vec::new(),
                    out: self,
                };
                parser.spec()
            }
            Err(e) => Err(e),
        };
        match result {
            Ok(()) => {
                self.derive();
                Ok(())
            }
            Err(e) => {
                self.entries.clear();
                self.terms.clear();
                self.channels_read = 0;
                Err(e)
            }
        }
    }
}

/// A `let` definition, in 16 bytes whatever the target (the parser holds [`MAX_LETS`]).
struct LetDef {
    /// Byte offset and length of the name in the source.
    name_at: u32,
    name_len: u32,
    /// Offset of the first token of the body.
    body: u32,
    /// The body's node once built: it does not depend on where it is used, so later uses
    /// cost O(1) instead of a re-parse (which would be exponential in chains of `let`s).
    built: Option<NodeId>,
}

/// A subtree of a chain being read: `operands` operands, whose first one followed the
/// operator at byte `operator` (the node joining it to the subtree on its left gets it).
#[derive(Clone, Copy)]
struct Pending {
    id: NodeId,
    operands: usize,
    operator: usize,
}

struct Parser<'s, 'c, 'f, const N: usize> {
    src: &'s str,
    channels: &'c [&'c str],
    current: Spanned<'s>,
    lets: Vec<LetDef, MAX_LETS>,
    /// How many of `lets` the text being parsed may refer to.
    visible_lets: usize,
    depth: usize,
    /// The nesting limit: [`MAX_NESTING`] or lower.
    max_depth: usize,
    /// The open chains' subtrees, innermost chain on top.
    pending: Vec<Pending, MAX_PENDING>,
    out: &'f mut Formula<N>,
}

/// The associative operators read as chains.
#[derive(Clone, Copy)]
enum Chain {
    And,
    Or,
}

impl Chain {
    fn is_operator(self, token: &Token<'_>) -> bool {
        match self {
            Chain::And => matches!(token, Token::And | Token::Keyword(Keyword::And)),
            Chain::Or => matches!(token, Token::Or | Token::Keyword(Keyword::Or)),
        }
    }

    /// Operands bind tighter than the chain's operator: `until`s in `&`, `&`-chains in `|`.
    fn operand_precedence(self) -> u8 {
        match self {
            Chain::And => prec::AND + 1,
            Chain::Or => prec::OR + 1,
        }
    }
}

/// Binding strength, lowest first; the printer uses the same table.
pub(crate) mod prec {
    pub const IMPLIES: u8 = 1;
    pub const OR: u8 = 2;
    pub const AND: u8 = 3;
    pub const UNTIL: u8 = 4;
    pub const UNARY: u8 = 5;
}

impl<'s, const N: usize> Parser<'s, '_, '_, N> {
    // ---- tokens ----

    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn advance(&mut self) -> Result<(), ParseError> {
        self.current = next_token(self.src, self.current.end)?;
        Ok(())
    }

    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn error_here(&self, kind: Kind) -> ParseError {
        ParseError::new(
            self.current.start,
            self.current.end - self.current.start,
            kind,
        )
    }

    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn expect(&mut self, token: Token<'_>, expected: &'static str) -> Result<usize, ParseError> {
        if self.current.token != token {
            return Err(self.error_here(Kind::UnexpectedToken { expected }));
        }
        let start = self.current.start;
        self.advance()?;
        Ok(start)
    }

    /// Runs `f` one nesting level deeper.
    fn nested<T>(
        &mut self,
        f: impl FnOnce(&mut Self) -> Result<T, ParseError>,
    ) -> Result<T, ParseError> {
        if self.depth >= self.max_depth {
            return Err(self.error_here(Kind::TooDeep));
        }
        self.depth += 1;
        let result = f(self);
        self.depth -= 1;
        result
    }

    // ---- storage ----

    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn push(&mut self, node: Node, horizon: u32, offset: usize) -> Result<NodeId, ParseError> {
        let height = node
            .children()
            .map(|c| self.out.entries[c.index()].height)
            .max()
            .unwrap_or(0)
            + 1;
        if height as usize > self.max_depth {
            return Err(ParseError::new(offset, 0, Kind::TooDeep));
        }
        let entry = Entry::new(node, horizon, height, offset as u32);
        self.out
            .intern(entry)
            .map_err(|_| ParseError::new(offset, 0, Kind::CapacityExceeded { capacity: N }))
    }

    fn horizon(&self, id: NodeId) -> u32 {
        self.out.entries[id.index()].horizon
    }

    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn binary(
        &mut self,
        make: fn(NodeId, NodeId) -> Node,
        l: NodeId,
        r: NodeId,
        offset: usize,
    ) -> Result<NodeId, ParseError> {
        let horizon = self.horizon(l).max(self.horizon(r));
        self.push(make(l, r), horizon, offset)
    }

    fn temporal_horizon(
        &self,
        interval: Interval,
        child: u32,
        offset: usize,
    ) -> Result<u32, ParseError> {
        interval.horizon().checked_add(child).ok_or(ParseError::new(
            offset,
            1,
            Kind::HorizonOverflow,
        ))
    }

    // ---- grammar ----

    /// `spec := ('let' IDENT '=' formula ';')* formula EOF`
    fn spec(&mut self) -> Result<(), ParseError> {
        while self.current.token == Token::Keyword(Keyword::Let) {
            self.definition()?;
        }
        self.visible_lets = self.lets.len();
        self.formula()?;
        if self.current.token != Token::Eof {
            return Err(self.error_here(Kind::TrailingInput));
        }
        Ok(())
    }

    fn definition(&mut self) -> Result<(), ParseError> {
        self.advance()?; // `let`
        let Token::Ident(name) = self.current.token else {
            return Err(self.error_here(Kind::UnexpectedToken {
                expected: "a name after `let`",
            }));
        };
        let name_at = self.current.start;
        if self.channels.contains(&name) {
            return Err(self.error_here(Kind::LetShadowsChannel));
        }
        if self.lets.iter().any(|d| self.let_name(d) == name) {
            return Err(self.error_here(Kind::DuplicateLet));
        }
        if self.lets.is_full() {
            return Err(self.error_here(Kind::TooManyLets));
        }
        self.advance()?;
        self.expect(Token::Equals, "`=`")?;
        let body = self.current.start as u32;
        // Check the body now; it is built again wherever it is used.
        let (nodes, terms, read) = (
            self.out.entries.len(),
            self.out.terms.len(),
            self.out.channels_read,
        );
        self.visible_lets = self.lets.len();
        self.formula()?;
        self.out.entries.truncate(nodes);
        self.out.terms.truncate(terms);
        self.out.channels_read = read;
        for def in &mut self.lets {
            def.built = None;
        }
        self.expect(Token::Semicolon, "`;` after the `let` definition")?;
        // Cannot fail: checked `is_full` above.
        // Offsets fit: the lexer works on `u32` offsets (`Entry::offset`).
        let _ = self.lets.push(LetDef {
            name_at: name_at as u32,
            name_len: name.len() as u32,
            body,
            built: None,
        });
        Ok(())
    }

    /// `formula := implies`, the whole grammar of binary operators.
    fn formula(&mut self) -> Result<NodeId, ParseError> {
        self.expr(prec::IMPLIES)
    }

    /// The binary operators of the grammar by precedence climbing:
    /// `implies := or ('->' implies)?` (right-associative), `or := and ('|' and)*`,
    /// `and := until ('&' until)*`, `until := unary ('U' interval? unary)?`, taking only the
    /// operators that bind at least as tightly as `min`. One function for every level keeps
    /// the parser's stack to a few frames per parenthesis (measured on a Cortex-M3 in the
    /// README), where a function per grammar rule took ten.
    fn expr(&mut self, min: u8) -> Result<NodeId, ParseError> {
        let mut lhs = self.unary()?;
        // `U` takes a unary operand on each side: `a U b U c` is not a formula.
        let mut lhs_is_unary = true;
        loop {
            let at = self.current.start;
            lhs = match self.current.token {
                Token::Keyword(Keyword::Until) if lhs_is_unary && min <= prec::UNTIL => {
                    self.advance()?;
                    let interval = self.interval()?;
                    let rhs = self.unary()?;
                    let child = self.horizon(lhs).max(self.horizon(rhs));
                    let horizon = self.temporal_horizon(interval, child, at)?;
                    self.push(Node::Until(interval, lhs, rhs), horizon, at)?
                }
                Token::And | Token::Keyword(Keyword::And) if min <= prec::AND => {
                    self.chain(Chain::And, lhs)?
                }
                Token::Or | Token::Keyword(Keyword::Or) if min <= prec::OR => {
                    self.chain(Chain::Or, lhs)?
                }
                Token::Arrow | Token::Keyword(Keyword::Implies) if min <= prec::IMPLIES => {
                    self.advance()?;
                    let rhs = self.nested(|p| p.expr(prec::IMPLIES))?;
                    self.binary(Node::Implies, lhs, rhs, at)?
                }
                _ => return Ok(lhs),
            };
            lhs_is_unary = false;
        }
    }

    /// The rest of a chain `first op φ2 op … op φn` (the cursor is on the first `op`), as a
    /// balanced tree (see the module docs). Reads it in a loop: no recursion per operand.
    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn chain(&mut self, chain: Chain, first: NodeId) -> Result<NodeId, ParseError> {
        let base = self.pending.len();
        let result = self.chain_operands(chain, first, base);
        self.pending.truncate(base);
        result
    }

    fn chain_operands(
        &mut self,
        chain: Chain,
        first: NodeId,
        base: usize,
    ) -> Result<NodeId, ParseError> {
        self.push_pending(first, 0)?;
        while chain.is_operator(&self.current.token) {
            let operator = self.current.start;
            self.advance()?;
            let next = self.expr(chain.operand_precedence())?;
            self.push_pending(next, operator)?;
            // Carry: merge the two newest subtrees while they have the same size.
            while self.pending.len() >= base + 2 {
                let (top, below) = (self.pending_at(0), self.pending_at(1));
                if top.operands != below.operands {
                    break;
                }
                self.join_top(chain)?;
            }
        }
        while self.pending.len() >= base + 2 {
            self.join_top(chain)?;
        }
        Ok(self.pending_at(0).id)
    }

    /// The pending subtree `from_top` places below the newest.
    fn pending_at(&self, from_top: usize) -> Pending {
        self.pending[self.pending.len() - 1 - from_top]
    }

    fn push_pending(&mut self, id: NodeId, operator: usize) -> Result<(), ParseError> {
        self.pending
            .push(Pending {
                id,
                operands: 1,
                operator,
            })
            .map_err(|_| ParseError::new(operator, 1, Kind::TooManyOpenChains))
    }

    /// Replaces the two newest pending subtrees by the node joining them.
    fn join_top(&mut self, chain: Chain) -> Result<(), ParseError> {
        let (right, left) = (self.pending_at(0), self.pending_at(1));
        let make = match chain {
            Chain::And => Node::And,
            Chain::Or => Node::Or,
        };
        let id = self.binary(make, left.id, right.id, right.operator)?;
        self.pending.truncate(self.pending.len() - 2);
        // Cannot fail: two entries were just removed.
        let _ = self.pending.push(Pending {
            id,
            operands: left.operands + right.operands,
            operator: left.operator,
        });
        Ok(())
    }

    /// `unary := ('!'|'not') unary | ('G'|...) interval? unary | ('F'|...) interval? unary | primary`
    fn unary(&mut self) -> Result<NodeId, ParseError> {
        let at = self.current.start;
        match self.current.token {
            Token::Not | Token::Keyword(Keyword::Not) => {
                self.advance()?;
                let child = self.nested(Self::unary)?;
                let horizon = self.horizon(child);
                self.push(Node::Not(child), horizon, at)
            }
            Token::Keyword(k @ (Keyword::Always | Keyword::Eventually)) => {
                self.advance()?;
                let interval = self.interval()?;
                let child = self.nested(Self::unary)?;
                let horizon = self.temporal_horizon(interval, self.horizon(child), at)?;
                let node = if k == Keyword::Always {
                    Node::Always(interval, child)
                } else {
                    Node::Eventually(interval, child)
                };
                self.push(node, horizon, at)
            }
            _ => self.primary(),
        }
    }

    /// `interval := '[' INT ',' (INT | 'inf') ']'`, optional.
    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn interval(&mut self) -> Result<Interval, ParseError> {
        if self.current.token != Token::LBracket {
            return Ok(Interval::UNBOUNDED);
        }
        let open = self.current.start;
        self.advance()?;
        let lo = self.integer()?;
        self.expect(Token::Comma, "`,` between interval bounds")?;
        let hi = if self.current.token == Token::Keyword(Keyword::Inf) {
            self.advance()?;
            None
        } else {
            Some(self.integer()?)
        };
        let close = self.expect(Token::RBracket, "`]` to close the interval")?;
        if let Some(hi) = hi
            && lo > hi
        {
            return Err(ParseError::new(
                open,
                close + 1 - open,
                Kind::EmptyInterval { lo, hi },
            ));
        }
        Ok(Interval { lo, hi })
    }

    fn integer(&mut self) -> Result<u32, ParseError> {
        let Token::Number(text) = self.current.token else {
            return Err(self.error_here(Kind::UnexpectedToken {
                expected: "an integer interval bound",
            }));
        };
        if !text.bytes().all(|b| b.is_ascii_digit()) {
            return Err(self.error_here(Kind::IntervalBoundNotInteger));
        }
        let value = text
            .parse::<u32>()
            .map_err(|_| self.error_here(Kind::IntervalBoundOutOfRange))?;
        self.advance()?;
        Ok(value)
    }

    /// `primary := '(' formula ')' | 'true' | 'false' | predicate | IDENT`
    fn primary(&mut self) -> Result<NodeId, ParseError> {
        let at = self.current.start;
        match self.current.token {
            Token::LParen => {
                self.advance()?;
                let inner = self.nested(Self::formula)?;
                self.expect(Token::RParen, "`)`")?;
                Ok(inner)
            }
            Token::Keyword(Keyword::True) => {
                self.advance()?;
                self.push(Node::True, 0, at)
            }
            Token::Keyword(Keyword::False) => {
                self.advance()?;
                self.push(Node::False, 0, at)
            }
            Token::Ident(name) => match self.find_let(name) {
                Some(body) => self.expand(body),
                None => self.predicate(),
            },
            Token::Number(_) | Token::Minus => self.predicate(),
            _ => Err(self.error_here(Kind::UnexpectedToken {
                expected: "a formula",
            })),
        }
    }

    fn let_name(&self, d: &LetDef) -> &'s str {
        let start = d.name_at as usize;
        self.src
            .get(start..start + d.name_len as usize)
            .unwrap_or_default()
    }

    fn find_let(&self, name: &str) -> Option<usize> {
        self.lets[..self.visible_lets]
            .iter()
            .position(|d| self.let_name(d) == name)
    }

    /// Parses the body of `let` number `index` in place of the name under the cursor.
    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn expand(&mut self, index: usize) -> Result<NodeId, ParseError> {
        if let Some(id) = self.lets[index].built {
            self.advance()?;
            return Ok(id);
        }
        let use_site = self.current;
        let visible = self.visible_lets;
        let body = self.lets[index].body as usize;
        let id = self.nested(|p| {
            p.visible_lets = index;
            p.current = next_token(p.src, body)?;
            p.formula()
        });
        self.visible_lets = visible;
        self.current = use_site;
        let id = id?;
        self.lets[index].built = Some(id);
        self.advance()?;
        Ok(id)
    }

    /// `predicate := linexpr ('<' | '<=' | '>' | '>=') linexpr`, normalised to `a·s - c ~ 0`.
    #[inline(never)] // Keeps its locals out of the recursive frames (see MAX_NESTING).
    fn predicate(&mut self) -> Result<NodeId, ParseError> {
        let at = self.current.start;
        let first_term = self.out.terms.len();
        let lhs_constant = self.linexpr(first_term, 1.0)?;
        let (comparison, flip) = match self.current.token {
            Token::Greater => (Comparison::Greater, false),
            Token::GreaterEqual => (Comparison::GreaterOrEqual, false),
            Token::Less => (Comparison::Greater, true),
            Token::LessEqual => (Comparison::GreaterOrEqual, true),
            _ => return Err(self.error_here(Kind::MissingComparison)),
        };
        self.advance()?;
        let rhs_constant = self.linexpr(first_term, -1.0)?;
        // `lhs > rhs`  ⇔  (lhs_terms - rhs_terms)·s - (rhs_c - lhs_c) > 0; `<` negates both.
        let mut constant = rhs_constant - lhs_constant;
        if flip {
            constant = -constant;
            for term in &mut self.out.terms[first_term..] {
                term.coefficient = -term.coefficient;
            }
        }
        let overflow = ParseError::new(at, self.current.start - at, Kind::CoefficientOverflow);
        if !constant.is_finite()
            || self.out.terms[first_term..]
                .iter()
                .any(|t| !t.coefficient.is_finite())
        {
            return Err(overflow);
        }
        let predicate = Predicate {
            first_term: first_term as u16,
            term_count: (self.out.terms.len() - first_term) as u16,
            constant,
            comparison,
        };
        self.push(Node::Predicate(predicate), 0, at)
    }

    /// `linexpr := ['-'] term (('+' | '-') term)*`. Channel terms are added, times `sign`, into
    /// the pool from `first_term`; returns the sum of the constants.
    fn linexpr(&mut self, first_term: usize, sign: f64) -> Result<f64, ParseError> {
        let mut constant: Option<f64> = None;
        let mut term_sign = 1.0;
        if self.current.token == Token::Minus {
            term_sign = -1.0;
            self.advance()?;
        }
        loop {
            let term_at = self.current.start;
            let (coefficient, channel) = self.term()?;
            let value = term_sign * coefficient;
            match channel {
                None => constant = Some(constant.map_or(value, |c| c + value)),
                Some(channel) => self.add_term(first_term, channel, sign * value, term_at)?,
            }
            term_sign = match self.current.token {
                Token::Plus => 1.0,
                Token::Minus => -1.0,
                _ => return Ok(constant.unwrap_or(0.0)),
            };
            self.advance()?;
        }
    }

    fn add_term(
        &mut self,
        first_term: usize,
        channel: u16,
        value: f64,
        at: usize,
    ) -> Result<(), ParseError> {
        if let Some(t) = self.out.terms[first_term..]
            .iter_mut()
            .find(|t| t.channel == channel)
        {
            t.coefficient += value;
            return Ok(());
        }
        self.out
            .terms
            .push(Term {
                channel,
                coefficient: value,
            })
            .map_err(|_| ParseError::new(at, 0, Kind::CapacityExceeded { capacity: N }))?;
        self.out.channels_read = self.out.channels_read.max(channel + 1);
        Ok(())
    }

    /// `term := NUMBER | NUMBER '*' IDENT | IDENT`
    fn term(&mut self) -> Result<(f64, Option<u16>), ParseError> {
        match self.current.token {
            Token::Number(text) => {
                let value = self.number(text)?;
                self.advance()?;
                if self.current.token != Token::Star {
                    return Ok((value, None));
                }
                self.advance()?;
                let Token::Ident(name) = self.current.token else {
                    return Err(self.error_here(Kind::NonLinear));
                };
                let channel = self.channel(name)?;
                self.advance()?;
                self.no_product()?;
                Ok((value, Some(channel)))
            }
            Token::Ident(name) => {
                let channel = self.channel(name)?;
                self.advance()?;
                self.no_product()?;
                Ok((1.0, Some(channel)))
            }
            _ => Err(self.error_here(Kind::UnexpectedToken {
                expected: "a number or a channel",
            })),
        }
    }

    fn no_product(&self) -> Result<(), ParseError> {
        if self.current.token == Token::Star {
            return Err(self.error_here(Kind::NonLinear));
        }
        Ok(())
    }

    fn number(&self, text: &str) -> Result<f64, ParseError> {
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(self.error_here(Kind::NumberOutOfRange)),
            Err(_) => Err(self.error_here(Kind::InvalidNumber)),
        }
    }

    fn channel(&self, name: &str) -> Result<u16, ParseError> {
        if let Some(i) = self.channels.iter().position(|c| *c == name) {
            return Ok(i as u16);
        }
        let kind = if self.find_let(name).is_some() {
            Kind::FormulaInArithmetic
        } else {
            Kind::UnknownName
        };
        Err(self.error_here(kind))
    }
}
