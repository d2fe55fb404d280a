//! Errors: positioned parse errors and evaluation errors.

use core::fmt;

use crate::NodeId;

/// What went wrong while reading STL text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ParseErrorKind {
    /// A character that starts no token.
    UnexpectedChar(char),
    /// A token that does not fit the grammar here; `expected` says what would.
    UnexpectedToken {
        /// What the grammar allows at this point.
        expected: &'static str,
    },
    /// A malformed numeric literal, such as `1e` or `2.`.
    InvalidNumber,
    /// A numeric literal that is not a finite `f64`.
    NumberOutOfRange,
    /// An interval bound with a fraction or exponent.
    IntervalBoundNotInteger,
    /// An interval bound past `u32::MAX`.
    IntervalBoundOutOfRange,
    /// An interval `[lo, hi]` with `lo > hi`.
    EmptyInterval {
        /// The lower bound as written.
        lo: u32,
        /// The upper bound as written.
        hi: u32,
    },
    /// A name that is neither a channel nor a `let` definition.
    UnknownName,
    /// A product of channels, or a coefficient after its channel (`x * y`, `x * 2`).
    NonLinear,
    /// A `let`-defined formula used inside an arithmetic expression.
    FormulaInArithmetic,
    /// A predicate side with no comparison (`x + 1` alone).
    MissingComparison,
    /// A second `let` with the same name.
    DuplicateLet,
    /// A `let` whose name is also a channel.
    LetShadowsChannel,
    /// More than [`crate::MAX_LETS`] definitions.
    TooManyLets,
    /// Nesting deeper than [`crate::MAX_NESTING`] (or the lower limit given to
    /// [`crate::Formula::load_with_depth`]).
    TooDeep,
    /// More nodes or predicate terms than the formula's capacity.
    CapacityExceeded {
        /// The capacity that was exceeded.
        capacity: usize,
    },
    /// A horizon past `u32::MAX`.
    HorizonOverflow,
    /// Coefficients that add up past the finite `f64` range.
    CoefficientOverflow,
    /// A channel list longer than `u16::MAX`.
    TooManyChannels,
    /// Text after a complete formula.
    TrailingInput,
    /// Chains of `&`/`|` nested inside each other's operands hold more unfinished subtrees
    /// than the parser keeps (64 in all; a chain of n operands holds at most ⌈log₂ n⌉ + 1).
    TooManyOpenChains,
    /// A source text longer than `u32::MAX` bytes (offsets are stored in 32 bits).
    SourceTooLong,
}

impl fmt::Display for ParseErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ParseErrorKind::UnexpectedChar(c) => write!(f, "unexpected character {c:?}"),
            ParseErrorKind::UnexpectedToken { expected } => write!(f, "expected {expected}"),
            ParseErrorKind::InvalidNumber => f.write_str("malformed number"),
            ParseErrorKind::NumberOutOfRange => f.write_str("number is not a finite f64"),
            ParseErrorKind::IntervalBoundNotInteger => {
                f.write_str("interval bound must be a non-negative integer")
            }
            ParseErrorKind::IntervalBoundOutOfRange => {
                write!(f, "interval bound exceeds {}", u32::MAX)
            }
            ParseErrorKind::EmptyInterval { lo, hi } => {
                write!(
                    f,
                    "empty interval [{lo},{hi}]: lower bound exceeds upper bound"
                )
            }
            ParseErrorKind::UnknownName => {
                f.write_str("unknown name: not a channel or a `let` definition")
            }
            ParseErrorKind::NonLinear => {
                f.write_str("non-linear term: only `NUMBER * channel` products are allowed")
            }
            ParseErrorKind::FormulaInArithmetic => {
                f.write_str("a `let`-defined formula cannot appear in arithmetic")
            }
            ParseErrorKind::MissingComparison => {
                f.write_str("expected a comparison (`<`, `<=`, `>`, `>=`) after this expression")
            }
            ParseErrorKind::DuplicateLet => f.write_str("this name is already defined by `let`"),
            ParseErrorKind::LetShadowsChannel => f.write_str("`let` name is also a channel name"),
            ParseErrorKind::TooManyLets => {
                write!(f, "more than {} `let` definitions", crate::MAX_LETS)
            }
            ParseErrorKind::TooDeep => {
                write!(
                    f,
                    "formula nests too deeply (the limit is {} levels, or lower if set)",
                    crate::MAX_NESTING
                )
            }
            ParseErrorKind::CapacityExceeded { capacity } => {
                write!(f, "formula needs more than {capacity} nodes or terms")
            }
            ParseErrorKind::HorizonOverflow => write!(f, "horizon exceeds {}", u32::MAX),
            ParseErrorKind::CoefficientOverflow => {
                f.write_str("coefficients add up to a non-finite value")
            }
            ParseErrorKind::TooManyChannels => {
                write!(f, "more than {} channels", u16::MAX)
            }
            ParseErrorKind::TrailingInput => f.write_str("unexpected text after the formula"),
            ParseErrorKind::TooManyOpenChains => f.write_str(
                "too many `&`/`|` chains open inside each other's operands (at most 64 pending subtrees)",
            ),
            ParseErrorKind::SourceTooLong => {
                write!(f, "spec text longer than {} bytes", u32::MAX)
            }
        }
    }
}

/// A parse error at a byte offset of the source text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ParseError {
    /// Byte offset of the offending text.
    pub offset: usize,
    /// Length in bytes of the offending text (0 at end of input).
    pub len: usize,
    /// What is wrong.
    pub kind: ParseErrorKind,
}

impl ParseError {
    pub(crate) const fn new(offset: usize, len: usize, kind: ParseErrorKind) -> Self {
        ParseError { offset, len, kind }
    }

    /// A [`fmt::Display`] that quotes the source line with a caret under the offending text.
    ///
    /// ```
    /// let src = "G[0,5] (x > 0 & z < 1)";
    /// let err = pastel_stl::parse(src, &["x", "y"]).unwrap_err();
    /// let shown = format!("{}", err.with_source(src));
    /// assert!(shown.contains("byte 16"));
    /// assert!(shown.contains("                ^"));
    /// ```
    pub fn with_source<'a>(&'a self, source: &'a str) -> WithSource<'a> {
        WithSource {
            error: self,
            source,
        }
    }
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} at byte {}", self.kind, self.offset)
    }
}

impl core::error::Error for ParseError {}

/// A parse error shown with its source line; see [`ParseError::with_source`].
#[derive(Clone, Copy, Debug)]
pub struct WithSource<'a> {
    error: &'a ParseError,
    source: &'a str,
}

impl fmt::Display for WithSource<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let caret = Caret::new(self.source, self.error.offset, self.error.len);
        write!(f, "{} at byte {}", self.error.kind, self.error.offset)?;
        let found = caret.text();
        if let ParseErrorKind::UnexpectedToken { .. } = self.error.kind {
            if found.is_empty() {
                f.write_str(", found end of input")?;
            } else {
                write!(f, ", found `{found}`")?;
            }
        } else if !found.is_empty() {
            write!(f, " (`{found}`)")?;
        }
        write!(f, " {caret}")
    }
}

/// The line of `source` around a byte range, with a caret under it:
/// `(line L, column C)`, the line, then `^^^`. Used by every positioned error.
#[derive(Clone, Copy, Debug)]
pub struct Caret<'a> {
    source: &'a str,
    offset: usize,
    len: usize,
}

impl<'a> Caret<'a> {
    /// Points at `len` bytes from `offset` (clamped to the source and to its line).
    pub fn new(source: &'a str, offset: usize, len: usize) -> Self {
        let mut offset = offset.min(source.len());
        while !source.is_char_boundary(offset) {
            offset -= 1;
        }
        Caret {
            source,
            offset,
            len,
        }
    }

    fn line_end(&self) -> usize {
        self.source[self.offset..]
            .find('\n')
            .map_or(self.source.len(), |i| self.offset + i)
    }

    /// The text under the caret.
    pub fn text(&self) -> &'a str {
        let mut end = (self.offset + self.len).min(self.line_end());
        while !self.source.is_char_boundary(end) {
            end -= 1;
        }
        &self.source[self.offset..end]
    }
}

/// Characters of the line shown on each side of the caret: a spec written on one long line
/// (a 4,000-predicate conjunction) gets a readable excerpt, not the whole line twice.
const CONTEXT: usize = 60;

impl fmt::Display for Caret<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (src, at) = (self.source, self.offset);
        let line_start = src[..at].rfind('\n').map_or(0, |i| i + 1);
        let line_no = src[..line_start].matches('\n').count() + 1;
        let column = src[line_start..at].chars().count() + 1;
        writeln!(f, "(line {line_no}, column {column})")?;
        // The excerpt: up to CONTEXT characters before the caret and after its start.
        let before = &src[line_start..at];
        let skip = before.chars().count().saturating_sub(CONTEXT);
        let shown_before = before
            .char_indices()
            .nth(skip)
            .map_or("", |(i, _)| &before[i..]);
        let after = &src[at..self.line_end()];
        let cut = after.char_indices().nth(CONTEXT).map(|(i, _)| i);
        let shown_after = cut.map_or(after, |i| &after[..i]);
        let (open, close) = (
            if skip > 0 { "…" } else { "" },
            if cut.is_some() { "…" } else { "" },
        );
        writeln!(f, "  | {open}{shown_before}{shown_after}{close}")?;
        f.write_str("  | ")?;
        for _ in 0..shown_before.chars().count() + usize::from(skip > 0) {
            f.write_str(" ")?;
        }
        let marked = self.text().chars().count().clamp(1, CONTEXT);
        for _ in 0..marked {
            f.write_str("^")?;
        }
        Ok(())
    }
}

/// What went wrong while evaluating a formula on a trace.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum EvalError {
    /// The sample buffer's length is not a multiple of the channel count, or the count is 0.
    TraceShape {
        /// Length of the sample buffer.
        len: usize,
        /// Channels per sample.
        width: usize,
    },
    /// The formula reads a channel the trace does not have.
    MissingChannel {
        /// Channels the formula needs.
        needed: usize,
        /// Channels per sample in the trace.
        width: usize,
    },
    /// A NaN or infinite channel value.
    NonFinite {
        /// Sample index.
        sample: usize,
        /// Channel index.
        channel: usize,
    },
    /// The scratch buffer is too short; see [`crate::robustness::scratch_len`].
    ScratchTooSmall {
        /// Required length.
        needed: usize,
        /// Given length.
        got: usize,
    },
    /// A predicate's arithmetic produced NaN (e.g. `inf - inf` after `f32` overflow).
    NotANumber {
        /// The predicate node.
        node: NodeId,
        /// Sample index.
        sample: usize,
    },
    /// [`crate::robustness::evaluate_vec`] could not allocate its scratch buffer.
    OutOfMemory {
        /// Values it needed.
        needed: usize,
    },
    /// A gradient buffer that is not the trace's shape (one value per channel per sample).
    GradientShape {
        /// Values the trace has.
        needed: usize,
        /// Values given.
        got: usize,
    },
    /// The smooth robustness's temperature is not positive and finite, or is so small
    /// against the signal's range that a scaled value overflowed (raise it).
    Temperature,
    /// Robustness at `t` needs samples up to `t + horizon`, past the trace's end.
    Undefined {
        /// The time asked for.
        t: usize,
        /// hor(φ).
        horizon: u32,
        /// Samples in the trace.
        len: usize,
    },
}

impl fmt::Display for EvalError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            EvalError::TraceShape { len, width } => {
                write!(
                    f,
                    "trace of {len} values does not split into samples of {width} channels"
                )
            }
            EvalError::MissingChannel { needed, width } => {
                write!(
                    f,
                    "formula reads {needed} channels but the trace has {width}"
                )
            }
            EvalError::NonFinite { sample, channel } => {
                write!(f, "non-finite value at sample {sample}, channel {channel}")
            }
            EvalError::ScratchTooSmall { needed, got } => {
                write!(f, "scratch buffer holds {got} values, needs {needed}")
            }
            EvalError::OutOfMemory { needed } => {
                write!(f, "cannot allocate {needed} scratch values for evaluation")
            }
            EvalError::NotANumber { node, sample } => write!(
                f,
                "predicate node {} evaluates to NaN at sample {sample}",
                node.index()
            ),
            EvalError::GradientShape { needed, got } => write!(
                f,
                "gradient buffer holds {got} values, the trace has {needed}"
            ),
            EvalError::Temperature => write!(
                f,
                "the smooth robustness's temperature must be positive, finite and not so \
                 small that the signal divided by it overflows"
            ),
            EvalError::Undefined { t, horizon, len } => write!(
                f,
                "robustness at t = {t} needs samples up to {} but the trace has {len}",
                t as u64 + horizon as u64
            ),
        }
    }
}

impl core::error::Error for EvalError {}
