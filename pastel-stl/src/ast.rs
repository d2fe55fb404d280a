//! The formula tree, held in fixed-capacity storage.
//!
//! A [`Formula`] is an arena of nodes in post-order: every node comes after its children, and
//! the root is the last node. Identical subformulas are stored once (the parser hash-conses),
//! so the arena is a DAG and a `let` that is used twice costs nothing extra. Storage is a pair of
//! `heapless::Vec`s sized by the const parameter `N`; parsing allocates nothing.
//!
//! Chains of `&` (or of `|`) are stored as balanced binary trees (see `parse.rs`), so a flat
//! conjunction of a thousand predicates is ten levels deep, not a thousand: no walk of the
//! formula recurses deeper than its height, which [`crate::MAX_NESTING`] bounds.

use heapless::Vec;

/// Index of a node in a [`Formula`]'s arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(pub(crate) u16);

impl NodeId {
    /// The position of this node in [`Formula::nodes`].
    #[inline]
    pub const fn index(self) -> usize {
        self.0 as usize
    }
}

/// A discrete-time interval `[lo, hi]` in samples; `hi == None` is `inf`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Interval {
    /// First offset of the window.
    pub lo: u32,
    /// Last offset of the window, or `None` for an unbounded window.
    pub hi: Option<u32>,
}

impl Interval {
    /// `[0, inf]`, the interval of `G φ`, `F φ` and `φ U ψ` written without one.
    pub const UNBOUNDED: Interval = Interval { lo: 0, hi: None };

    /// True when the window has a finite end.
    #[inline]
    pub const fn is_bounded(&self) -> bool {
        self.hi.is_some()
    }

    /// Samples in a bounded window, `hi − lo + 1` (saturating at `usize::MAX` on a 32-bit
    /// target, where `[0, 4294967295]` has one more than `usize` counts), or `None` for `inf`.
    #[inline]
    pub const fn width(&self) -> Option<usize> {
        match self.hi {
            Some(hi) => Some(((hi - self.lo) as usize).saturating_add(1)),
            None => None,
        }
    }

    /// What the interval adds to the horizon: `hi`, or `lo` for `[lo, inf]` (STL.md).
    #[inline]
    pub const fn horizon(&self) -> u32 {
        match self.hi {
            Some(hi) => hi,
            None => self.lo,
        }
    }
}

/// The comparison of a normalised predicate `a·s - c ~ 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Comparison {
    /// `a·s - c > 0`
    Greater,
    /// `a·s - c >= 0`
    GreaterOrEqual,
}

/// One `coefficient * channel` summand of a predicate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Term {
    /// Index into the channel list the formula was parsed against.
    pub channel: u16,
    /// The coefficient (finite).
    pub coefficient: f64,
}

/// A linear predicate normalised to `Σ terms - constant ~ 0`.
///
/// Its terms live in the formula's term pool; read them with [`Formula::terms`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Predicate {
    pub(crate) first_term: u16,
    pub(crate) term_count: u16,
    /// `c` in `a·s - c ~ 0` (finite).
    pub constant: f64,
    /// `>` or `>=`; `<` and `<=` were normalised away by negating both sides.
    pub comparison: Comparison,
}

/// One operator of the formula tree; children are [`NodeId`]s into the same arena.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Node {
    /// `true`: robustness `+∞`.
    True,
    /// `false`: robustness `−∞`.
    False,
    /// A linear predicate over the channels.
    Predicate(Predicate),
    /// `!φ`
    Not(NodeId),
    /// `φ & ψ`
    And(NodeId, NodeId),
    /// `φ | ψ`
    Or(NodeId, NodeId),
    /// `φ -> ψ`
    Implies(NodeId, NodeId),
    /// `G[a,b] φ`
    Always(Interval, NodeId),
    /// `F[a,b] φ`
    Eventually(Interval, NodeId),
    /// `φ U[a,b] ψ`
    Until(Interval, NodeId, NodeId),
}

impl Node {
    /// The children of this node, left to right (at most two).
    pub fn children(&self) -> impl Iterator<Item = NodeId> + '_ {
        let (a, b) = match *self {
            Node::True | Node::False | Node::Predicate(_) => (None, None),
            Node::Not(c) | Node::Always(_, c) | Node::Eventually(_, c) => (Some(c), None),
            Node::And(l, r) | Node::Or(l, r) | Node::Implies(l, r) | Node::Until(_, l, r) => {
                (Some(l), Some(r))
            }
        };
        a.into_iter().chain(b)
    }

    /// The interval of a temporal operator.
    pub fn interval(&self) -> Option<Interval> {
        match *self {
            Node::Always(i, _) | Node::Eventually(i, _) | Node::Until(i, _, _) => Some(i),
            _ => None,
        }
    }
}

/// A node together with what the parser derived for it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Entry {
    pub(crate) node: Node,
    /// hor(φ) from STL.md.
    pub(crate) horizon: u32,
    /// Height of the subtree (a leaf is 1); bounded by [`crate::MAX_NESTING`].
    pub(crate) height: u8,
    /// Byte offset of the operator (or the predicate's first token) in the source text.
    pub(crate) offset: u32,
    /// How many parent edges point here, saturating at 2 (0 for the root). Derived once the
    /// formula is complete ([`Formula::derive`]); the printer names shared subformulas.
    pub(crate) uses: u8,
    /// For `&` and `|`: the node is exactly the tree the parser builds for its chain of
    /// operands, so the printer may write it as a flat chain.
    pub(crate) flat: bool,
    /// For `&` and `|`: operands of its chain (children of the same operator that are not
    /// printed by name are part of the chain). 1 for every other node.
    pub(crate) chain: u16,
    /// Nodes the printer writes for this subformula, counting a named (`let`) child as one;
    /// saturating. Bounds the text of every subformula printed in place.
    pub(crate) print_size: u16,
}

impl Entry {
    pub(crate) const fn new(node: Node, horizon: u32, height: u8, offset: u32) -> Self {
        Entry {
            node,
            horizon,
            height,
            offset,
            uses: 0,
            flat: false,
            chain: 1,
            print_size: 1,
        }
    }
}

/// Largest subformula (in printed nodes) that the printer repeats where it is shared; larger
/// shared subformulas are printed once, as a `let`. Keeps printing linear in the arena size.
pub(crate) const INLINE_PRINT_SIZE: u16 = 8;

/// Operands in the first half of the balanced tree of a chain of `n >= 2` operands: the
/// largest power of two below `n` (the parser's merge order, see `parse.rs`).
#[inline]
pub(crate) const fn chain_split(n: usize) -> usize {
    1 << (usize::BITS - 1 - (n - 1).leading_zeros())
}

/// The default node capacity of a [`Formula`]: the paper's specifications need under 60.
pub const DEFAULT_CAPACITY: usize = 128;

/// A parsed STL formula in fixed-capacity storage: at most `N` nodes and `N` predicate terms.
///
/// Build one with [`Formula::parse`]. Equality is structural (source offsets are ignored), so
/// `parse(print(f)) == f`.
#[derive(Clone, Debug)]
pub struct Formula<const N: usize = DEFAULT_CAPACITY> {
    pub(crate) entries: Vec<Entry, N>,
    pub(crate) terms: Vec<Term, N>,
    /// One more than the largest channel index any predicate reads (0 if none).
    pub(crate) channels_read: u16,
}

impl<const N: usize> Formula<N> {
    pub(crate) const CAPACITY_OK: () = assert!(
        N > 0 && N <= u16::MAX as usize,
        "Formula capacity must be in 1..=65535"
    );

    /// A formula with no nodes, to be filled in place by [`Formula::load`] (heapless-style: it
    /// can initialise a `static`, so firmware need not build the formula on its stack).
    ///
    /// # Examples
    /// ```
    /// use pastel_stl::Formula;
    /// static mut SPEC: Formula<32> = Formula::empty();
    /// let mut phi: Formula<32> = Formula::empty();
    /// assert!(phi.is_empty());
    /// phi.load("G[0,5] x > 0", &["x"]).unwrap();
    /// assert_eq!(phi.len(), 2);
    /// ```
    pub const fn empty() -> Self {
        #[allow(clippy::let_unit_value)]
        let () = Self::CAPACITY_OK;
        Formula {
            entries: Vec::new(),
            terms: Vec::new(),
            channels_read: 0,
        }
    }

    /// Removes every node: the formula is [`Formula::empty`] again, in place.
    pub fn clear(&mut self) {
        self.entries.clear();
        self.terms.clear();
        self.channels_read = 0;
    }

    /// Makes this formula a copy of `other`, a formula of any capacity, in place (no
    /// allocation, O(nodes)): how a runtime that owns `N`-node storage takes a spec parsed
    /// elsewhere.
    ///
    /// # Errors
    /// [`ParseErrorKind::CapacityExceeded`](crate::ParseErrorKind::CapacityExceeded) (at byte
    /// 0) if `other` has more than `N` nodes or terms; `self` is left empty then.
    ///
    /// # Examples
    /// ```
    /// use pastel_stl::Formula;
    /// let big: Formula<256> = Formula::parse("F[0,5] x > 1 & G[0,5] x < 9", &["x"]).unwrap();
    /// let mut small: Formula<8> = Formula::empty();
    /// small.copy_from(&big).unwrap();
    /// assert_eq!(small, big);
    /// let mut tiny: Formula<2> = Formula::empty();
    /// assert!(tiny.copy_from(&big).is_err() && tiny.is_empty());
    /// ```
    pub fn copy_from<const M: usize>(
        &mut self,
        other: &Formula<M>,
    ) -> Result<(), crate::ParseError> {
        self.clear();
        let full = || {
            crate::ParseError::new(
                0,
                0,
                crate::ParseErrorKind::CapacityExceeded { capacity: N },
            )
        };
        if other.entries.len() > N || other.terms.len() > N {
            return Err(full());
        }
        for e in &other.entries {
            self.entries.push(*e).map_err(|_| full())?;
        }
        for t in &other.terms {
            self.terms.push(*t).map_err(|_| full())?;
        }
        self.channels_read = other.channels_read;
        Ok(())
    }

    /// The root node (the whole formula).
    #[inline]
    pub fn root(&self) -> NodeId {
        // A parsed formula has at least one node; the root is allocated last.
        NodeId(self.entries.len().saturating_sub(1) as u16)
    }

    /// Number of distinct nodes (shared subformulas count once).
    #[inline]
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True only for [`Formula::empty`] (or after a failed [`Formula::load`]): a parsed
    /// formula has at least one node.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The node at `id`. Panics only if `id` came from a different formula.
    #[inline]
    pub fn node(&self, id: NodeId) -> &Node {
        &self.entries[id.index()].node
    }

    /// All nodes in post-order (children before parents), with their ids.
    pub fn nodes(&self) -> impl ExactSizeIterator<Item = (NodeId, &Node)> + '_ {
        self.entries
            .iter()
            .enumerate()
            .map(|(i, e)| (NodeId(i as u16), &e.node))
    }

    /// hor(φ) of the subformula at `id`: how many samples after t its value at t depends on.
    #[inline]
    pub fn horizon(&self, id: NodeId) -> u32 {
        self.entries[id.index()].horizon
    }

    /// Byte offset in the source text where the subformula at `id` was first written.
    #[inline]
    pub fn offset(&self, id: NodeId) -> usize {
        self.entries[id.index()].offset as usize
    }

    /// The `coefficient * channel` terms of a predicate of this formula.
    #[inline]
    pub fn terms(&self, p: &Predicate) -> &[Term] {
        let start = p.first_term as usize;
        &self.terms[start..start + p.term_count as usize]
    }

    /// One more than the largest channel index read: a trace needs at least this many channels.
    #[inline]
    pub fn channels_read(&self) -> usize {
        self.channels_read as usize
    }

    /// Whether the node at `id` has more than one parent edge (a shared subformula).
    #[inline]
    pub fn is_shared(&self, id: NodeId) -> bool {
        self.entries[id.index()].uses > 1
    }

    /// Fills in the derived fields of every entry (uses, chain shape, printed size) once the
    /// arena is complete: one pass to count parent edges, one in post-order for the rest.
    pub(crate) fn derive(&mut self) {
        let len = self.entries.len();
        for i in 0..len {
            let node = self.entries[i].node;
            for c in node.children() {
                let uses = &mut self.entries[c.index()].uses;
                *uses = uses.saturating_add(1).min(2);
            }
        }
        for i in 0..len {
            let node = self.entries[i].node;
            let mut print_size: u16 = match node {
                Node::Predicate(p) => 1u16.saturating_add(p.term_count),
                _ => 1,
            };
            for c in node.children() {
                print_size = print_size.saturating_add(self.printed_size_as_child(c));
            }
            let (flat, chain) = match node {
                Node::And(l, r) | Node::Or(l, r) => {
                    let (cl, fl) = self.chain_part(&node, l);
                    let (cr, fr) = self.chain_part(&node, r);
                    let n = cl + cr;
                    (fl && fr && cl == chain_split(n), n)
                }
                _ => (false, 1),
            };
            let e = &mut self.entries[i];
            e.print_size = print_size;
            e.flat = flat;
            // Saturates only past 65,535 operands, where a shared unnamed chain repeats.
            e.chain = chain.min(u16::MAX as usize) as u16;
        }
    }

    /// Whether the printer writes `id` as a `let` (a shared subformula too large to repeat).
    #[inline]
    pub(crate) fn is_named(&self, id: NodeId) -> bool {
        let e = &self.entries[id.index()];
        e.uses > 1 && e.print_size > INLINE_PRINT_SIZE
    }

    /// Nodes printed for child `c` where it is used: 1 for a name, else its own size.
    fn printed_size_as_child(&self, c: NodeId) -> u16 {
        if self.is_named(c) {
            1
        } else {
            self.entries[c.index()].print_size
        }
    }

    /// Whether child `c` of chain operator `parent` continues the chain (same operator, and
    /// not printed by name), so that the printer writes its operands in the parent's chain.
    /// A small shared chain (`x >= 7 & x <= 9`, common to two boxes) is written out in each.
    #[inline]
    pub(crate) fn continues_chain(&self, parent: &Node, c: NodeId) -> bool {
        let e = &self.entries[c.index()];
        !self.is_named(c) && core::mem::discriminant(&e.node) == core::mem::discriminant(parent)
    }

    /// (operands, shaped as the parser builds them) that child `c` adds to `parent`'s chain.
    fn chain_part(&self, parent: &Node, c: NodeId) -> (usize, bool) {
        if self.continues_chain(parent, c) {
            let e = &self.entries[c.index()];
            (e.chain as usize, e.flat)
        } else {
            (1, true)
        }
    }

    /// Appends `node`, or returns the id of an identical node already present (hash-consing).
    ///
    /// For a new predicate, its terms must already sit at the end of the term pool; when the
    /// predicate turns out to be a duplicate they are removed again.
    pub(crate) fn intern(&mut self, entry: Entry) -> Result<NodeId, Entry> {
        if let Some(i) = self
            .entries
            .iter()
            .position(|e| self.same_node(&e.node, &entry.node))
        {
            if let Node::Predicate(p) = entry.node {
                self.terms.truncate(p.first_term as usize);
            }
            return Ok(NodeId(i as u16));
        }
        self.entries.push(entry)?;
        Ok(NodeId((self.entries.len() - 1) as u16))
    }

    fn same_node(&self, a: &Node, b: &Node) -> bool {
        match (a, b) {
            (Node::Predicate(p), Node::Predicate(q)) => {
                p.constant == q.constant
                    && p.comparison == q.comparison
                    && self.terms(p) == self.terms(q)
            }
            _ => a == b,
        }
    }
}

impl<const N: usize, const M: usize> PartialEq<Formula<M>> for Formula<N> {
    fn eq(&self, other: &Formula<M>) -> bool {
        self.entries.len() == other.entries.len()
            && self.entries.iter().zip(other.entries.iter()).all(|(a, b)| {
                match (&a.node, &b.node) {
                    (Node::Predicate(p), Node::Predicate(q)) => {
                        p.constant == q.constant
                            && p.comparison == q.comparison
                            && self.terms(p) == other.terms(q)
                    }
                    (x, y) => x == y,
                }
            })
    }
}
