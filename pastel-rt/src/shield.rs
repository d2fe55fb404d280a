//! The runtime safety shield, read off the spec itself (issue 12; this is its first part: the
//! split of a spec into what can be guaranteed and what cannot).
//!
//! A spec's top-level conjunction splits into **invariants**, `G[a,b] ψ` with `ψ` free of
//! temporal operators (`G[0,30] !O1`: never in the obstacle), which a shield can enforce at
//! every step by looking one step and a braking manoeuvre ahead, and the **mission**, the rest
//! (`F[20,30] R3`), which it can only report on. Nothing is hand-written per scenario: a spec
//! with two obstacles, or with moved regions, splits the same way. Nested conjunctions are
//! flattened; an invariant hidden under another operator (`!F !ψ`) stays in the mission.
//!
//! ```
//! use pastel_rt::policy::CHANNEL_NAMES;
//! use pastel_rt::shield::Split;
//!
//! let spec = "let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
//!             F[0,15] (x <= 3 & y >= 7) & G[0,30] !O1 & G vx <= 0.8";
//! let phi: pastel_stl::Formula = pastel_stl::Formula::parse(spec, &CHANNEL_NAMES).unwrap();
//! let split = Split::of(&phi).unwrap();
//! assert_eq!(split.invariants().count(), 2);  // the obstacle and the speed limit
//! assert_eq!(split.mission().count(), 1);     // reaching the region
//! ```

use heapless::Vec;
use pastel_stl::{Formula, Interval, Node, NodeId};

use crate::policy::STATE_DIM;

/// Most top-level conjuncts a spec may have.
pub const MAX_CONJUNCTS: usize = 32;

/// One conjunct of the spec's top-level conjunction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Conjunct {
    /// `G[a,b] ψ`, `ψ` without temporal operators: must hold at every step of `[a, b]`.
    Invariant {
        /// The `G` node.
        node: NodeId,
        /// `[a, b]` (`b` may be `inf`).
        interval: Interval,
        /// `ψ`.
        body: NodeId,
        /// Whether `ψ` reads an action channel (`ux`, `uy`), so that it constrains the action
        /// taken at a step rather than the state reached.
        reads_actions: bool,
    },
    /// Anything else: the shield reports on it and cannot guarantee it.
    Mission {
        /// The conjunct's node.
        node: NodeId,
    },
}

/// Why a spec could not be split.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum SplitError {
    /// More than [`MAX_CONJUNCTS`] top-level conjuncts.
    TooManyConjuncts,
    /// The formula has no nodes.
    Empty,
}

impl core::fmt::Display for SplitError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            SplitError::TooManyConjuncts => write!(
                f,
                "the spec has more than {MAX_CONJUNCTS} top-level conjuncts"
            ),
            SplitError::Empty => f.write_str("the spec is empty"),
        }
    }
}

impl core::error::Error for SplitError {}

/// A spec's top-level conjuncts, classified, in the order they are written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Split {
    conjuncts: Vec<Conjunct, MAX_CONJUNCTS>,
}

impl Split {
    /// Splits `formula`'s top-level conjunction.
    ///
    /// # Errors
    /// [`SplitError`] for an empty formula or too many conjuncts.
    pub fn of<const N: usize>(formula: &Formula<N>) -> Result<Self, SplitError> {
        if formula.is_empty() {
            return Err(SplitError::Empty);
        }
        // The arena is in post-order (children first): one pass says, for every node, whether
        // its subtree is free of temporal operators and whether it reads an action channel.
        let mut timeless = [false; N];
        let mut actions = [false; N];
        for (id, node) in formula.nodes() {
            let i = id.index();
            let (own_timeless, own_actions) = match node {
                Node::Always(..) | Node::Eventually(..) | Node::Until(..) => (false, false),
                Node::Predicate(p) => (
                    true,
                    formula
                        .terms(p)
                        .iter()
                        .any(|t| usize::from(t.channel) >= STATE_DIM),
                ),
                _ => (true, false),
            };
            timeless[i] = own_timeless && node.children().all(|c| timeless[c.index()]);
            actions[i] = own_actions || node.children().any(|c| actions[c.index()]);
        }
        // Depth-first over the And nodes from the root, left operand first.
        let mut conjuncts = Vec::new();
        let mut stack: Vec<NodeId, MAX_CONJUNCTS> = Vec::new();
        stack
            .push(formula.root())
            .map_err(|_| SplitError::TooManyConjuncts)?;
        while let Some(id) = stack.pop() {
            let conjunct = match *formula.node(id) {
                Node::And(l, r) => {
                    stack.push(r).map_err(|_| SplitError::TooManyConjuncts)?;
                    stack.push(l).map_err(|_| SplitError::TooManyConjuncts)?;
                    continue;
                }
                Node::Always(interval, body) if timeless[body.index()] => Conjunct::Invariant {
                    node: id,
                    interval,
                    body,
                    reads_actions: actions[body.index()],
                },
                _ => Conjunct::Mission { node: id },
            };
            conjuncts
                .push(conjunct)
                .map_err(|_| SplitError::TooManyConjuncts)?;
        }
        Ok(Split { conjuncts })
    }

    /// Every conjunct, in the order written.
    pub fn conjuncts(&self) -> &[Conjunct] {
        &self.conjuncts
    }

    /// The invariants.
    pub fn invariants(&self) -> impl Iterator<Item = &Conjunct> + '_ {
        self.conjuncts
            .iter()
            .filter(|c| matches!(c, Conjunct::Invariant { .. }))
    }

    /// The mission conjuncts.
    pub fn mission(&self) -> impl Iterator<Item = &Conjunct> + '_ {
        self.conjuncts
            .iter()
            .filter(|c| matches!(c, Conjunct::Mission { .. }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::CHANNEL_NAMES;

    const REGIONS: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
        let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
        let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
        let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
        let O2 = x >= 1 & x <= 2 & y >= 1 & y <= 2;";

    fn split(spec: &str) -> (Formula<256>, Split) {
        let text = std::format!("{REGIONS} {spec}");
        let phi = Formula::parse(&text, &CHANNEL_NAMES).unwrap();
        let split = Split::of(&phi).unwrap();
        (phi, split)
    }

    /// (invariant intervals, mission count).
    fn shape(spec: &str) -> (std::vec::Vec<(u32, Option<u32>, bool)>, usize) {
        let (_, s) = split(spec);
        let inv = s
            .invariants()
            .map(|c| match *c {
                Conjunct::Invariant {
                    interval,
                    reads_actions,
                    ..
                } => (interval.lo, interval.hi, reads_actions),
                Conjunct::Mission { .. } => unreachable!(),
            })
            .collect();
        (inv, s.mission().count())
    }

    #[test]
    fn the_papers_specs_split_into_the_obstacle_and_the_mission() {
        let phi1 = "(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1";
        assert_eq!(shape(phi1), (std::vec![(0, Some(30), false)], 2));
        let phi2 = "F[0,15] G[0,10] R1 & G[0,30] !O1";
        assert_eq!(shape(phi2), (std::vec![(0, Some(30), false)], 1));
        let phi3 = "F[0,15] (R1 & F[0,15] R2)";
        assert_eq!(shape(phi3), (std::vec![], 1));
    }

    #[test]
    fn edited_specs_split_the_same_way_without_code_changes() {
        // A second obstacle, unbounded; nested conjunctions; an action limit.
        let spec = "(G !O1 & F[0,20] R2) & (G[5,30] !O2 & G[0,30] ux <= 0.3)";
        let (phi, s) = split(spec);
        assert_eq!(
            shape(spec),
            (
                std::vec![(0, None, false), (5, Some(30), false), (0, Some(30), true)],
                1
            )
        );
        // The mission conjunct is the F node, written second.
        let Conjunct::Mission { node } = s.conjuncts()[1] else {
            panic!("{:?}", s.conjuncts())
        };
        assert!(matches!(phi.node(node), Node::Eventually(..)));
        // Temporal operators inside G make it a mission conjunct; so does a top-level `|`.
        assert_eq!(shape("G (x >= 1 U[0,3] y >= 2)"), (std::vec![], 1));
        assert_eq!(shape("G !O1 | G !O2"), (std::vec![], 1));
        assert_eq!(
            shape("G[0,30] (!O1 & !O2)"),
            (std::vec![(0, Some(30), false)], 0)
        );
    }

    #[test]
    fn too_many_conjuncts_is_an_error() {
        let many: std::vec::Vec<std::string::String> =
            (0..40).map(|i| std::format!("G x >= {i}")).collect();
        let phi: Formula<512> = Formula::parse(&many.join(" & "), &CHANNEL_NAMES).unwrap();
        let e = Split::of(&phi).unwrap_err();
        assert_eq!(e, SplitError::TooManyConjuncts);
        assert!(e.to_string().contains("32"));
        let ok: Formula<512> = Formula::parse(&many[..32].join(" & "), &CHANNEL_NAMES).unwrap();
        assert_eq!(Split::of(&ok).unwrap().invariants().count(), 32);
    }
}
