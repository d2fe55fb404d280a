//! Test support shared by `pastel-stl`'s and the workspace's tests: a random STL formula
//! generator that renders every surface syntax, and a brute-force oracle straight from the
//! definitions of `docs/stl.md`.
//!
//! The oracle evaluates the generator's own tree, not the parser's AST, so a test that compares
//! it with `pastel_stl` checks the lexer, parser, normalisation and evaluator together.
//! Coefficients and signal values are small multiples of 1/4, so every sum is exact in `f32`
//! and `f64` and results can be compared with `==`.

#![allow(dead_code)]

use proptest::prelude::*;

pub const CHANNELS: [&str; 3] = ["x", "y", "vx"];

/// A term of a linear expression: `sign * coef * channel` (or a constant without channel).
#[derive(Clone, Debug)]
pub struct Term {
    pub negative: bool,
    /// Quarter units: the coefficient is `quarters / 4`.
    pub quarters: u32,
    pub channel: Option<usize>,
    /// Render a unit coefficient as `1*x` rather than `x`.
    pub explicit_one: bool,
}

#[derive(Clone, Copy, Debug)]
pub enum Cmp {
    Lt,
    Le,
    Gt,
    Ge,
}

#[derive(Clone, Copy, Debug)]
pub struct Window {
    pub lo: u32,
    pub hi: Option<u32>,
}

/// The generator's formula tree. `style` picks among the surface syntaxes of each node.
#[derive(Clone, Debug)]
pub enum Expr {
    True,
    False,
    Pred {
        lhs: Vec<Term>,
        cmp: Cmp,
        rhs: Vec<Term>,
    },
    Not(Box<Expr>),
    And(Box<Expr>, Box<Expr>),
    Or(Box<Expr>, Box<Expr>),
    Implies(Box<Expr>, Box<Expr>),
    Always(Window, Box<Expr>),
    Eventually(Window, Box<Expr>),
    Until(Window, Box<Expr>, Box<Expr>),
}

/// A generated case: the formula, per-node style bits, and the rendering choices.
#[derive(Clone, Debug)]
pub struct Case {
    pub expr: Expr,
    pub text: String,
}

fn term() -> impl Strategy<Value = Term> {
    (
        any::<bool>(),
        0u32..=12,
        prop::option::weighted(0.7, 0..CHANNELS.len()),
        any::<bool>(),
    )
        .prop_map(|(negative, quarters, channel, explicit_one)| Term {
            negative,
            quarters,
            channel,
            explicit_one,
        })
}

fn window(bounded: bool) -> impl Strategy<Value = Window> {
    (0u32..4, 0u32..6, prop::bool::weighted(0.8)).prop_map(move |(lo, width, finite)| Window {
        lo,
        hi: (bounded || finite).then_some(lo + width),
    })
}

fn leaf() -> impl Strategy<Value = Expr> {
    prop_oneof![
        1 => Just(Expr::True),
        1 => Just(Expr::False),
        12 => (
            prop::collection::vec(term(), 1..4),
            prop_oneof![Just(Cmp::Lt), Just(Cmp::Le), Just(Cmp::Gt), Just(Cmp::Ge)],
            prop::collection::vec(term(), 1..3),
        )
            .prop_map(|(lhs, cmp, rhs)| Expr::Pred { lhs, cmp, rhs }),
    ]
}

/// A random formula; with `bounded`, every interval is finite (what a monitor accepts).
pub fn expr(bounded: bool) -> impl Strategy<Value = Expr> {
    leaf().prop_recursive(5, 24, 2, move |inner| {
        prop_oneof![
            inner.clone().prop_map(|e| Expr::Not(Box::new(e))),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Expr::And(Box::new(a), Box::new(b))),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Expr::Or(Box::new(a), Box::new(b))),
            (inner.clone(), inner.clone())
                .prop_map(|(a, b)| Expr::Implies(Box::new(a), Box::new(b))),
            (window(bounded), inner.clone()).prop_map(|(w, e)| Expr::Always(w, Box::new(e))),
            (window(bounded), inner.clone()).prop_map(|(w, e)| Expr::Eventually(w, Box::new(e))),
            (window(bounded), inner.clone(), inner).prop_map(|(w, a, b)| Expr::Until(
                w,
                Box::new(a),
                Box::new(b)
            )),
        ]
    })
}

/// A random formula rendered with random keywords, spacing, comments and `let`s.
pub fn case() -> impl Strategy<Value = Case> {
    case_of(expr(false))
}

/// As [`case`], with finite intervals only.
pub fn bounded_case() -> impl Strategy<Value = Case> {
    case_of(expr(true))
}

fn case_of(expr: impl Strategy<Value = Expr>) -> impl Strategy<Value = Case> {
    (expr, prop::collection::vec(any::<u8>(), 64)).prop_map(|(expr, choices)| {
        let mut r = Renderer {
            choices,
            next: 0,
            lets: Vec::new(),
        };
        let body = r.render(&expr);
        let mut text = String::new();
        for (i, def) in std::mem::take(&mut r.lets).iter().enumerate() {
            text.push_str(&format!("let d{i} = {def};{}", r.space()));
        }
        text.push_str(&body);
        Case { expr, text }
    })
}

struct Renderer {
    choices: Vec<u8>,
    next: usize,
    lets: Vec<String>,
}

impl Renderer {
    fn pick(&mut self, n: usize) -> usize {
        let c = self.choices[self.next % self.choices.len()];
        self.next += 1;
        c as usize % n
    }

    fn space(&mut self) -> &'static str {
        [" ", "  ", "\n", " # comment\n", "\t"][self.pick(5)]
    }

    fn word<'a>(&mut self, options: &[&'a str]) -> &'a str {
        options[self.pick(options.len())]
    }

    fn window(&mut self, w: Window) -> String {
        match w.hi {
            None if w.lo == 0 && self.pick(2) == 0 => String::new(),
            None => format!("[{},inf]", w.lo),
            Some(hi) => format!("[{}, {}]", w.lo, hi),
        }
    }

    /// Renders `e` as an operand: atoms bare, everything else in parentheses (sometimes
    /// hoisted into a `let`).
    fn operand(&mut self, e: &Expr) -> String {
        let text = self.render(e);
        if matches!(e, Expr::True | Expr::False) {
            return text;
        }
        if self.pick(6) == 0 {
            self.lets.push(text);
            return format!("d{}", self.lets.len() - 1);
        }
        format!("({text})")
    }

    fn linexpr(&mut self, terms: &[Term]) -> String {
        let mut s = String::new();
        for (i, t) in terms.iter().enumerate() {
            match (i, t.negative) {
                (0, true) => s.push('-'),
                (0, false) => {}
                (_, true) => s.push_str(" - "),
                (_, false) => s.push_str(" + "),
            }
            let coef = format!("{}", t.quarters as f64 / 4.0);
            match t.channel {
                None => s.push_str(&coef),
                Some(c) if t.quarters == 4 && !t.explicit_one => s.push_str(CHANNELS[c]),
                Some(c) => s.push_str(&format!("{coef}*{}", CHANNELS[c])),
            }
        }
        s
    }

    fn render(&mut self, e: &Expr) -> String {
        match e {
            Expr::True => "true".into(),
            Expr::False => "false".into(),
            Expr::Pred { lhs, cmp, rhs } => {
                let op = match cmp {
                    Cmp::Lt => "<",
                    Cmp::Le => "<=",
                    Cmp::Gt => ">",
                    Cmp::Ge => ">=",
                };
                format!("{} {op} {}", self.linexpr(lhs), self.linexpr(rhs))
            }
            Expr::Not(a) => {
                let kw = self.word(&["!", "not "]);
                format!("{kw}{}", self.operand(a))
            }
            Expr::And(a, b) => self.infix(a, &["&", "&&", "and"], b),
            Expr::Or(a, b) => self.infix(a, &["|", "||", "or"], b),
            Expr::Implies(a, b) => self.infix(a, &["->", "implies"], b),
            Expr::Always(w, a) => self.prefix(&["G", "always", "globally"], *w, a),
            Expr::Eventually(w, a) => self.prefix(&["F", "eventually", "finally"], *w, a),
            Expr::Until(w, a, b) => {
                let l = self.operand(a);
                let kw = self.word(&["U", "until"]);
                let w = self.window(*w);
                let r = self.operand(b);
                let sp = self.space();
                format!("{l}{sp}{kw}{w} {r}")
            }
        }
    }

    fn infix(&mut self, a: &Expr, ops: &[&str], b: &Expr) -> String {
        let l = self.operand(a);
        let op = self.word(ops);
        let sp = self.space();
        let r = self.operand(b);
        format!("{l}{sp}{op} {r}")
    }

    fn prefix(&mut self, kws: &[&str], w: Window, a: &Expr) -> String {
        let kw = self.word(kws);
        let w = self.window(w);
        format!("{kw}{w} {}", self.operand(a))
    }
}

/// A random signal of `len` samples over [`CHANNELS`], values in quarter steps of [-4, 4].
pub fn signal(max_len: usize) -> impl Strategy<Value = Vec<[f64; 3]>> {
    prop::collection::vec(prop::array::uniform3(-16i32..=16), 0..max_len)
        .prop_map(|v| v.into_iter().map(|s| s.map(|q| q as f64 / 4.0)).collect())
}

// ---------------------------------------------------------------------------------------------
// The oracle.

/// hor(φ) from STL.md.
pub fn horizon(e: &Expr) -> u32 {
    match e {
        Expr::True | Expr::False | Expr::Pred { .. } => 0,
        Expr::Not(a) => horizon(a),
        Expr::And(a, b) | Expr::Or(a, b) | Expr::Implies(a, b) => horizon(a).max(horizon(b)),
        Expr::Always(w, a) | Expr::Eventually(w, a) => w.hi.unwrap_or(w.lo) + horizon(a),
        Expr::Until(w, a, b) => w.hi.unwrap_or(w.lo) + horizon(a).max(horizon(b)),
    }
}

fn linear(terms: &[Term], s: &[f64; 3]) -> f64 {
    terms
        .iter()
        .map(|t| {
            let v = t.quarters as f64 / 4.0 * t.channel.map_or(1.0, |c| s[c]);
            if t.negative { -v } else { v }
        })
        .sum()
}

/// ρ(e, t) for every t with t + hor(e) <= n − 1, each value computed from its definition
/// (children's values are memoised per node, nothing else).
pub fn oracle(e: &Expr, signal: &[[f64; 3]]) -> Vec<f64> {
    let n = signal.len();
    let defined = n.saturating_sub(horizon(e) as usize);
    match e {
        Expr::True => vec![f64::INFINITY; defined],
        Expr::False => vec![f64::NEG_INFINITY; defined],
        Expr::Pred { lhs, cmp, rhs } => signal[..defined]
            .iter()
            .map(|s| {
                let d = linear(lhs, s) - linear(rhs, s);
                match cmp {
                    Cmp::Gt | Cmp::Ge => d,
                    Cmp::Lt | Cmp::Le => -d,
                }
            })
            .collect(),
        Expr::Not(a) => oracle(a, signal).iter().map(|v| -v).collect(),
        Expr::And(a, b) | Expr::Or(a, b) | Expr::Implies(a, b) => {
            let (ra, rb) = (oracle(a, signal), oracle(b, signal));
            (0..defined)
                .map(|t| match e {
                    Expr::And(..) => ra[t].min(rb[t]),
                    Expr::Or(..) => ra[t].max(rb[t]),
                    _ => (-ra[t]).max(rb[t]),
                })
                .collect()
        }
        Expr::Always(w, a) | Expr::Eventually(w, a) => {
            let ra = oracle(a, signal);
            let last = n as i64 - 1 - horizon(a) as i64;
            (0..defined)
                .map(|t| {
                    let lo = t + w.lo as usize;
                    let hi = w.hi.map_or(last as usize, |h| t + h as usize);
                    let values = ra[lo..=hi].iter().copied();
                    if matches!(e, Expr::Always(..)) {
                        values.fold(f64::INFINITY, f64::min)
                    } else {
                        values.fold(f64::NEG_INFINITY, f64::max)
                    }
                })
                .collect()
        }
        Expr::Until(w, a, b) => {
            let (ra, rb) = (oracle(a, signal), oracle(b, signal));
            let last = n as i64 - 1 - horizon(a).max(horizon(b)) as i64;
            (0..defined)
                .map(|t| {
                    let lo = t + w.lo as usize;
                    let hi = w.hi.map_or(last as usize, |h| t + h as usize);
                    (lo..=hi)
                        .map(|t1| {
                            let phi = (t..t1).map(|t2| ra[t2]).fold(f64::INFINITY, f64::min);
                            rb[t1].min(phi)
                        })
                        .fold(f64::NEG_INFINITY, f64::max)
                })
                .collect()
        }
    }
}

/// Row-major samples for `pastel_stl::Trace`.
pub fn flatten<F: From<f32> + Copy>(signal: &[[f64; 3]]) -> Vec<F> {
    signal
        .iter()
        .flat_map(|s| s.map(|v| F::from(v as f32)))
        .collect()
}
