//! The spec tokenizer: a formula → a fixed-capacity token sequence for a model's spec encoder.
//!
//! A text encoder reads `x >= 7` as three words; a planner needs the numbers. So a token is a
//! kind (an operator, a predicate, or a reference to a subformula met before) plus the numbers
//! themselves: interval bounds, and a predicate's coefficient per channel, its constant and
//! its comparison. [`Scale::features`] turns a token into the model's input vector, with
//! intervals divided by the horizon and predicates rewritten over channels normalised to
//! `[-1, 1]` by the workspace, so that one model reads any layout.
//!
//! The order is canonical: prefix order (operator, then operands), a chain `a & b & c` as one
//! `And` token of arity 3 followed by its operands (chains grouped otherwise keep their
//! grouping, as the printer does), and a shared subformula that the printer would name
//! written once and then referred to by the index of its first token. Tokenizing is linear in
//! the arena however much is shared, and allocates nothing. [`Tokens::decode`] rebuilds the
//! formula: the sequence determines it up to the order of the terms inside a predicate
//! (which the tokens keep per channel, zero for a channel not read).
//!
//! # Examples
//! ```
//! use pastel_stl::tokens::{Kind, Scale, Tokens, feature_len};
//! let channels = ["x", "y"];
//! let phi = pastel_stl::parse("F[0,10] (x >= 7 & y <= 9)", &channels).unwrap();
//! let tokens: Tokens<16, 2> = Tokens::encode(&phi).unwrap();
//! let kinds: Vec<Kind> = tokens.iter().map(|t| t.kind).collect();
//! assert_eq!(kinds, [Kind::Eventually, Kind::And, Kind::Predicate, Kind::Predicate]);
//! assert_eq!(tokens.get(1).unwrap().arity, 2);
//!
//! // The model's view: the workspace [0, 10]² maps to [-1, 1]², so x >= 7 is x̂ >= 0.4.
//! let scale = Scale::new(30, [0.0, 0.0], [10.0, 10.0]).unwrap();
//! let mut features = [0.0_f32; feature_len(2)];
//! scale.features(tokens.get(2).unwrap(), &mut features).unwrap();
//! assert_eq!(&features[5..], &[0.4, 1.0, 0.0]); // constant, then x̂, ŷ
//!
//! let back: pastel_stl::Formula = tokens.decode().unwrap();
//! assert_eq!(back, phi);
//! ```

use heapless::Vec;

use crate::MAX_NESTING;
use crate::ast::{Comparison, Entry, Formula, Interval, Node, NodeId, Predicate, Term};

/// Version of the token format and of [`Scale::features`]; a model's weight file records the
/// version it was trained on.
pub const VERSION: u16 = 1;

/// The default token capacity: the paper's specifications need under 30.
pub const DEFAULT_TOKENS: usize = 64;

/// Numbers per token in [`Scale::features`] for `channels` channels.
pub const fn feature_len(channels: usize) -> usize {
    FIXED_FEATURES + channels
}

const FIXED_FEATURES: usize = 6;

/// What a token stands for. `kind as usize` is below [`KINDS`], for an embedding table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Kind {
    /// `true`
    True = 0,
    /// `false`
    False = 1,
    /// A linear predicate; the token carries its numbers.
    Predicate = 2,
    /// `!φ`, one operand follows.
    Not = 3,
    /// A chain `φ1 & … & φn`; `arity` operands follow.
    And = 4,
    /// A chain `φ1 | … | φn`; `arity` operands follow.
    Or = 5,
    /// `φ -> ψ`, two operands follow.
    Implies = 6,
    /// `G[a,b] φ`
    Always = 7,
    /// `F[a,b] φ`
    Eventually = 8,
    /// `φ U[a,b] ψ`
    Until = 9,
    /// The subformula whose first token is `target` again.
    Reference = 10,
}

/// Number of token kinds.
pub const KINDS: usize = 11;

/// One token over `C` channels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Token<const C: usize> {
    /// What it stands for.
    pub kind: Kind,
    /// Operands that follow: 0 for leaves and references, 1 or 2 for the fixed operators,
    /// at least 2 for `And`/`Or` chains.
    pub arity: u16,
    /// The window of `G`, `F` and `U` (`[0, 0]` for other kinds).
    pub interval: Interval,
    /// A predicate `Σ coefficients[i]·s[i] − constant ~ 0`: coefficient per channel.
    pub coefficients: [f64; C],
    /// The predicate's constant.
    pub constant: f64,
    /// `>` rather than `>=`.
    pub strict: bool,
    /// For [`Kind::Reference`]: index of the first token of the subformula referred to.
    pub target: u16,
}

impl<const C: usize> Token<C> {
    const fn of(kind: Kind, arity: u16) -> Self {
        Token {
            kind,
            arity,
            interval: Interval { lo: 0, hi: Some(0) },
            coefficients: [0.0; C],
            constant: 0.0,
            strict: false,
            target: 0,
        }
    }
}

/// What went wrong tokenizing, decoding or scaling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum TokenError {
    /// The formula needs more tokens than the capacity.
    TooManyTokens {
        /// The capacity `T`.
        capacity: usize,
    },
    /// A predicate reads a channel past the `C` the tokens have room for.
    ChannelOutOfRange {
        /// The channel index.
        channel: usize,
        /// `C`.
        channels: usize,
    },
    /// The formula has no nodes.
    Empty,
    /// A token sequence that is not the encoding of a formula (wrong arity, a reference
    /// forward or to nothing, missing or extra operands, a non-finite number), at this index.
    Malformed {
        /// Index of the offending token (or the length, when operands are missing).
        token: usize,
    },
    /// Decoding needs more nodes or terms than the formula's capacity.
    CapacityExceeded {
        /// The capacity `N`.
        capacity: usize,
    },
    /// Decoding nests deeper than [`MAX_NESTING`] or overflows a horizon.
    TooDeep,
    /// A scale with a zero horizon, or channel bounds that are not finite with `lo < hi`.
    BadScale,
    /// A token whose scaled numbers are not finite (a coefficient near `f64::MAX`).
    NonFinite,
    /// The output slice of [`Scale::features`] is not [`feature_len`] long.
    FeatureLength {
        /// [`feature_len`]`(C)`.
        expected: usize,
        /// The slice's length.
        got: usize,
    },
}

impl core::fmt::Display for TokenError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            TokenError::TooManyTokens { capacity } => {
                write!(f, "the spec needs more than {capacity} tokens")
            }
            TokenError::ChannelOutOfRange { channel, channels } => write!(
                f,
                "a predicate reads channel {channel}; the tokens have {channels} channels"
            ),
            TokenError::Empty => f.write_str("the formula is empty"),
            TokenError::Malformed { token } => {
                write!(f, "token {token} does not continue a valid encoding")
            }
            TokenError::CapacityExceeded { capacity } => {
                write!(f, "decoding needs more than {capacity} nodes or terms")
            }
            TokenError::TooDeep => write!(
                f,
                "decoded formula nests deeper than {MAX_NESTING} levels or overflows its horizon"
            ),
            TokenError::BadScale => {
                f.write_str("scale needs a positive horizon and finite channel bounds with lo < hi")
            }
            TokenError::NonFinite => f.write_str("a scaled token number is not finite"),
            TokenError::FeatureLength { expected, got } => {
                write!(f, "feature slice has {got} values, needs {expected}")
            }
        }
    }
}

impl core::error::Error for TokenError {}

/// Marks a node not yet tokenized (node ids are below `u16::MAX`).
const UNSEEN: u16 = u16::MAX;

/// A formula's tokens: at most `T` of them, over `C` channels, in caller-owned storage.
#[derive(Clone, Debug, PartialEq)]
pub struct Tokens<const T: usize = DEFAULT_TOKENS, const C: usize = 6> {
    tokens: Vec<Token<C>, T>,
}

impl<const T: usize, const C: usize> Tokens<T, C> {
    /// No tokens (not the encoding of any formula): a placeholder to fill, a `const fn`.
    pub const fn empty() -> Self {
        Tokens { tokens: Vec::new() }
    }

    /// Tokenizes `formula` in canonical order (see the module docs).
    ///
    /// # Errors
    /// [`TokenError::TooManyTokens`], [`TokenError::ChannelOutOfRange`] or
    /// [`TokenError::Empty`].
    pub fn encode<const N: usize>(formula: &Formula<N>) -> Result<Self, TokenError> {
        let mut out = Tokens::empty();
        out.load(formula)?;
        Ok(out)
    }

    /// [`Tokens::encode`] in place, replacing what these tokens held (firmware keeps them in
    /// a `static`: nothing token-sized is built on the stack). Empty after an error.
    ///
    /// # Errors
    /// As [`Tokens::encode`].
    pub fn load<const N: usize>(&mut self, formula: &Formula<N>) -> Result<(), TokenError> {
        self.tokens.clear();
        if formula.is_empty() {
            return Err(TokenError::Empty);
        }
        // The token index at which each named (shared, large) subformula was first written.
        let mut first = [UNSEEN; N];
        let done = self.node(formula, formula.root(), &mut first);
        if done.is_err() {
            self.tokens.clear();
        }
        done
    }

    /// Removes every token, in place.
    pub fn clear(&mut self) {
        self.tokens.clear();
    }

    /// The tokens, in order.
    pub fn as_slice(&self) -> &[Token<C>] {
        &self.tokens
    }

    /// Token `i`, if there is one.
    pub fn get(&self, i: usize) -> Option<&Token<C>> {
        self.tokens.get(i)
    }

    /// The tokens, in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &Token<C>> + '_ {
        self.tokens.iter()
    }

    /// Number of tokens.
    pub fn len(&self) -> usize {
        self.tokens.len()
    }

    /// Never true for an encoded formula.
    pub fn is_empty(&self) -> bool {
        self.tokens.is_empty()
    }

    /// Wraps a token sequence from elsewhere (a file, a model), to [`Tokens::decode`] it.
    ///
    /// # Errors
    /// [`TokenError::TooManyTokens`] if it has more than `T` tokens.
    pub fn from_slice(tokens: &[Token<C>]) -> Result<Self, TokenError> {
        Vec::from_slice(tokens)
            .map(|tokens| Tokens { tokens })
            .map_err(|_| TokenError::TooManyTokens { capacity: T })
    }

    fn push(&mut self, token: Token<C>) -> Result<(), TokenError> {
        self.tokens
            .push(token)
            .map_err(|_| TokenError::TooManyTokens { capacity: T })
    }

    /// Writes subformula `id`. Recursion depth is the tree height (at most [`MAX_NESTING`]).
    fn node<const N: usize>(
        &mut self,
        f: &Formula<N>,
        id: NodeId,
        first: &mut [u16; N],
    ) -> Result<(), TokenError> {
        if f.is_named(id) {
            let seen = first[id.index()];
            if seen != UNSEEN {
                let mut token = Token::of(Kind::Reference, 0);
                token.target = seen;
                return self.push(token);
            }
            // Fewer than T <= u16::MAX tokens so far, or the next push fails anyway.
            first[id.index()] = self.tokens.len().min(UNSEEN as usize - 1) as u16;
        }
        match *f.node(id) {
            Node::True => self.push(Token::of(Kind::True, 0)),
            Node::False => self.push(Token::of(Kind::False, 0)),
            Node::Predicate(ref p) => {
                let mut token = Token::of(Kind::Predicate, 0);
                for term in f.terms(p) {
                    let channel = term.channel as usize;
                    let slot = token.coefficients.get_mut(channel).ok_or(
                        TokenError::ChannelOutOfRange {
                            channel,
                            channels: C,
                        },
                    )?;
                    *slot = term.coefficient;
                }
                token.constant = p.constant;
                token.strict = p.comparison == Comparison::Greater;
                self.push(token)
            }
            Node::Not(c) => {
                self.push(Token::of(Kind::Not, 1))?;
                self.node(f, c, first)
            }
            Node::And(l, r) | Node::Or(l, r) => {
                let kind = if matches!(f.node(id), Node::And(..)) {
                    Kind::And
                } else {
                    Kind::Or
                };
                let entry = &f.entries[id.index()];
                if entry.flat {
                    self.push(Token::of(kind, entry.chain))?;
                    self.chain(f, id, first)
                } else {
                    self.push(Token::of(kind, 2))?;
                    self.node(f, l, first)?;
                    self.node(f, r, first)
                }
            }
            Node::Implies(l, r) => {
                self.push(Token::of(Kind::Implies, 2))?;
                self.node(f, l, first)?;
                self.node(f, r, first)
            }
            Node::Always(i, c) | Node::Eventually(i, c) => {
                let kind = if matches!(f.node(id), Node::Always(..)) {
                    Kind::Always
                } else {
                    Kind::Eventually
                };
                let mut token = Token::of(kind, 1);
                token.interval = i;
                self.push(token)?;
                self.node(f, c, first)
            }
            Node::Until(i, l, r) => {
                let mut token = Token::of(Kind::Until, 2);
                token.interval = i;
                self.push(token)?;
                self.node(f, l, first)?;
                self.node(f, r, first)
            }
        }
    }

    /// The operands of the flat chain at `id`, left to right.
    fn chain<const N: usize>(
        &mut self,
        f: &Formula<N>,
        id: NodeId,
        first: &mut [u16; N],
    ) -> Result<(), TokenError> {
        let node = *f.node(id);
        let (Node::And(l, r) | Node::Or(l, r)) = node else {
            return self.node(f, id, first);
        };
        for c in [l, r] {
            if f.continues_chain(&node, c) {
                self.chain(f, c, first)?;
            } else {
                self.node(f, c, first)?;
            }
        }
        Ok(())
    }

    /// Rebuilds the formula the tokens encode, into storage for `N` nodes. Predicates get
    /// their terms in channel order, one per nonzero coefficient.
    ///
    /// Any token sequence is safe to decode: a malformed one is an error, never a panic.
    ///
    /// # Errors
    /// [`TokenError::Malformed`], [`TokenError::CapacityExceeded`], [`TokenError::TooDeep`]
    /// or [`TokenError::Empty`].
    pub fn decode<const N: usize>(&self) -> Result<Formula<N>, TokenError> {
        if self.tokens.is_empty() {
            return Err(TokenError::Empty);
        }
        let mut decoder = Decoder {
            tokens: &self.tokens,
            out: Formula::empty(),
            built: [None; T],
        };
        let (_, next) = decoder.node(0, 0)?;
        if next != self.tokens.len() {
            return Err(TokenError::Malformed { token: next });
        }
        let mut formula = decoder.out;
        formula.derive();
        Ok(formula)
    }
}

/// Rebuilds a formula from tokens, interning nodes as the parser does.
struct Decoder<'a, const T: usize, const C: usize, const N: usize> {
    tokens: &'a [Token<C>],
    out: Formula<N>,
    /// The node built from the subtree starting at each token.
    built: [Option<NodeId>; T],
}

impl<const T: usize, const C: usize, const N: usize> Decoder<'_, T, C, N> {
    /// Decodes the subtree starting at token `at`; returns its node and the next index.
    fn node(&mut self, at: usize, depth: usize) -> Result<(NodeId, usize), TokenError> {
        if depth > MAX_NESTING {
            return Err(TokenError::TooDeep);
        }
        let malformed = TokenError::Malformed { token: at };
        let token = *self.tokens.get(at).ok_or(malformed)?;
        let fixed_arity = match token.kind {
            Kind::True | Kind::False | Kind::Predicate | Kind::Reference => 0,
            Kind::Not | Kind::Always | Kind::Eventually => 1,
            Kind::Implies | Kind::Until => 2,
            Kind::And | Kind::Or => token.arity.max(2),
        };
        if token.arity != fixed_arity {
            return Err(malformed);
        }
        let temporal = matches!(token.kind, Kind::Always | Kind::Eventually | Kind::Until);
        if temporal && token.interval.hi.is_some_and(|hi| hi < token.interval.lo) {
            return Err(malformed);
        }
        let (id, next) = match token.kind {
            Kind::True => (self.push(Node::True, at)?, at + 1),
            Kind::False => (self.push(Node::False, at)?, at + 1),
            Kind::Predicate => (self.predicate(&token, at)?, at + 1),
            Kind::Reference => {
                let target = token.target as usize;
                let id = self
                    .built
                    .get(target)
                    .copied()
                    .flatten()
                    .filter(|_| target < at)
                    .ok_or(malformed)?;
                (id, at + 1)
            }
            Kind::Not | Kind::Always | Kind::Eventually => {
                let (c, next) = self.node(at + 1, depth + 1)?;
                let node = match token.kind {
                    Kind::Not => Node::Not(c),
                    Kind::Always => Node::Always(token.interval, c),
                    _ => Node::Eventually(token.interval, c),
                };
                (self.push(node, at)?, next)
            }
            Kind::Implies | Kind::Until => {
                let (l, next) = self.node(at + 1, depth + 1)?;
                let (r, next) = self.node(next, depth + 1)?;
                let node = if token.kind == Kind::Implies {
                    Node::Implies(l, r)
                } else {
                    Node::Until(token.interval, l, r)
                };
                (self.push(node, at)?, next)
            }
            Kind::And | Kind::Or => self.chain(&token, at, depth)?,
        };
        if let Some(slot) = self.built.get_mut(at) {
            *slot = Some(id);
        }
        Ok((id, next))
    }

    /// A chain of `token.arity` operands, merged into the parser's balanced tree.
    fn chain(
        &mut self,
        token: &Token<C>,
        at: usize,
        depth: usize,
    ) -> Result<(NodeId, usize), TokenError> {
        let make = if token.kind == Kind::And {
            Node::And
        } else {
            Node::Or
        };
        // (subtree, operands): a binary counter, as in the parser; sizes are distinct powers
        // of two but for the newest, so 17 entries hold any u16 arity.
        let mut pending: Vec<(NodeId, usize), 18> = Vec::new();
        let mut next = at + 1;
        for _ in 0..token.arity {
            let (id, after) = self.node(next, depth + 1)?;
            next = after;
            pending.push((id, 1)).map_err(|_| TokenError::TooDeep)?;
            while let [.., (l, nl), (r, nr)] = pending[..] {
                if nl != nr {
                    break;
                }
                let joined = self.push(make(l, r), at)?;
                pending.truncate(pending.len() - 2);
                let _ = pending.push((joined, nl + nr));
            }
        }
        while let [.., (l, nl), (r, nr)] = pending[..] {
            // Sizes fall left to right, so the left part is `chain_split(nl + nr)` of the
            // whole, as the parser builds it.
            let joined = self.push(make(l, r), at)?;
            pending.truncate(pending.len() - 2);
            let _ = pending.push((joined, nl + nr));
        }
        let (id, _) = pending
            .first()
            .copied()
            .ok_or(TokenError::Malformed { token: at })?;
        Ok((id, next))
    }

    fn predicate(&mut self, token: &Token<C>, at: usize) -> Result<NodeId, TokenError> {
        let malformed = TokenError::Malformed { token: at };
        if !token.constant.is_finite() || token.coefficients.iter().any(|a| !a.is_finite()) {
            return Err(malformed);
        }
        let first_term = self.out.terms.len();
        let full = TokenError::CapacityExceeded { capacity: N };
        for (channel, &coefficient) in token.coefficients.iter().enumerate() {
            if coefficient != 0.0 {
                let channel = u16::try_from(channel).map_err(|_| malformed)?;
                self.out
                    .terms
                    .push(Term {
                        channel,
                        coefficient,
                    })
                    .map_err(|_| full)?;
                self.out.channels_read = self.out.channels_read.max(channel + 1);
            }
        }
        let predicate = Predicate {
            first_term: first_term as u16,
            term_count: (self.out.terms.len() - first_term) as u16,
            constant: token.constant,
            comparison: if token.strict {
                Comparison::Greater
            } else {
                Comparison::GreaterOrEqual
            },
        };
        self.push(Node::Predicate(predicate), at)
    }

    /// Interns `node` with its horizon and height, as the parser does.
    fn push(&mut self, node: Node, at: usize) -> Result<NodeId, TokenError> {
        let entry = |c: NodeId| &self.out.entries[c.index()];
        let height = node.children().map(|c| entry(c).height).max().unwrap_or(0) + 1;
        let child = node.children().map(|c| entry(c).horizon).max().unwrap_or(0);
        let horizon = match node.interval() {
            Some(i) => i.horizon().checked_add(child).ok_or(TokenError::TooDeep)?,
            None => child,
        };
        if height as usize > MAX_NESTING {
            return Err(TokenError::TooDeep);
        }
        let offset = u32::try_from(at).unwrap_or(u32::MAX);
        self.out
            .intern(Entry::new(node, horizon, height, offset))
            .map_err(|_| TokenError::CapacityExceeded { capacity: N })
    }
}

/// How [`Scale::features`] normalises tokens: the horizon for intervals, the channel bounds
/// for predicates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scale<const C: usize> {
    horizon: u32,
    center: [f64; C],
    half_range: [f64; C],
}

impl<const C: usize> Scale<C> {
    /// Intervals are divided by `horizon`; channel `i` maps `[lo[i], hi[i]]` onto `[-1, 1]`.
    ///
    /// # Errors
    /// [`TokenError::BadScale`] for a zero horizon or bounds that are not finite with
    /// `lo < hi`.
    pub fn new(horizon: u32, lo: [f64; C], hi: [f64; C]) -> Result<Self, TokenError> {
        if horizon == 0 {
            return Err(TokenError::BadScale);
        }
        let mut center = [0.0; C];
        let mut half_range = [0.0; C];
        for i in 0..C {
            let (c, r) = ((lo[i] + hi[i]) / 2.0, (hi[i] - lo[i]) / 2.0);
            if !(lo[i] < hi[i] && c.is_finite() && r.is_finite() && r > 0.0) {
                return Err(TokenError::BadScale);
            }
            (center[i], half_range[i]) = (c, r);
        }
        Ok(Scale {
            horizon,
            center,
            half_range,
        })
    }

    /// The model's input vector for `token`, [`feature_len`]`(C)` numbers:
    ///
    /// | index | meaning |
    /// |---|---|
    /// | 0, 1 | interval `lo / H`, `hi / H` (`hi` = `lo` for `inf`) |
    /// | 2 | 1 for an unbounded interval |
    /// | 3 | `And`/`Or`: operands / 8; `Reference`: index of the token referred to / 64 |
    /// | 4 | 1 for `>`, 0 for `>=` |
    /// | 5 | predicate constant `ĉ` |
    /// | 6 .. 6 + C | predicate coefficients `â` |
    ///
    /// A predicate `a·s − c ~ 0` is rewritten over normalised channels `ŝ ∈ [-1, 1]` as
    /// `â·ŝ − ĉ ~ 0` and divided by `max |â|` (positive scaling keeps its truth), so `x >= 7`
    /// on `x ∈ [0, 10]` reads `x̂ >= 0.4` whatever the units.
    ///
    /// # Errors
    /// [`TokenError::FeatureLength`] if `out` has the wrong length, [`TokenError::NonFinite`]
    /// if a number overflows (in `f64`, or on its way to `f32`: `x > 1e308` on a 10 m range).
    pub fn features(&self, token: &Token<C>, out: &mut [f32]) -> Result<(), TokenError> {
        if out.len() != feature_len(C) {
            return Err(TokenError::FeatureLength {
                expected: feature_len(C),
                got: out.len(),
            });
        }
        out.fill(0.0);
        let h = f64::from(self.horizon);
        let mut wide = [0.0_f64; FIXED_FEATURES];
        if matches!(token.kind, Kind::Always | Kind::Eventually | Kind::Until) {
            let lo = f64::from(token.interval.lo);
            wide[0] = lo / h;
            wide[1] = token.interval.hi.map_or(lo, f64::from) / h;
            wide[2] = if token.interval.is_bounded() {
                0.0
            } else {
                1.0
            };
        }
        match token.kind {
            Kind::And | Kind::Or => wide[3] = f64::from(token.arity) / 8.0,
            Kind::Reference => wide[3] = f64::from(token.target) / 64.0,
            _ => {}
        }
        if token.kind == Kind::Predicate {
            wide[4] = if token.strict { 1.0 } else { 0.0 };
            let mut constant = token.constant;
            let mut largest = 0.0_f64;
            for i in 0..C {
                let a = token.coefficients[i];
                constant -= a * self.center[i];
                largest = largest.max((a * self.half_range[i]).abs());
            }
            let k = if largest > 0.0 { largest } else { 1.0 };
            wide[5] = constant / k;
            for i in 0..C {
                out[FIXED_FEATURES + i] = narrow(token.coefficients[i] * self.half_range[i] / k)?;
            }
        }
        for (o, w) in out.iter_mut().zip(wide) {
            *o = narrow(w)?;
        }
        Ok(())
    }
}

/// `w` as the `f32` a model reads: finite in `f64` is not enough, as past `f32::MAX` the cast
/// gives infinity.
fn narrow(w: f64) -> Result<f32, TokenError> {
    let v = w as f32;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(TokenError::NonFinite)
    }
}
