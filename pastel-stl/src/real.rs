//! The scalar type robustness is computed in.
//!
//! Everything numeric in this crate is generic over [`Real`], implemented for `f32` and `f64`.
//! The AST keeps its coefficients in `f64` (the parser reads them exactly once); evaluation
//! converts them to the chosen scalar. The on-board runtime (`pastel-rt`) uses `f32`; the
//! dataset generator and the test oracle use `f64`.

use core::fmt::{Debug, Display};
use core::ops::{Add, Div, Mul, Neg, Sub};

/// A floating-point scalar: `f32` or `f64`.
///
/// The operations are those robustness needs: ordering, negation, the linear predicate
/// arithmetic, and the two infinities that `true` and `false` evaluate to.
pub trait Real:
    Copy
    + PartialOrd
    + Debug
    + Display
    + Neg<Output = Self>
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + 'static
{
    /// `+∞`, the robustness of `true`.
    const INFINITY: Self;
    /// `−∞`, the robustness of `false`.
    const NEG_INFINITY: Self;
    /// Zero.
    const ZERO: Self;

    /// Converts an `f64` (rounding to nearest for `f32`).
    fn from_f64(v: f64) -> Self;
    /// Widens to `f64` (exact for both implementations).
    fn to_f64(self) -> f64;
    /// True for NaN.
    fn is_nan(self) -> bool;
    /// True unless NaN or ±∞.
    fn is_finite(self) -> bool;
    /// |x|.
    fn abs(self) -> Self;
    /// eˣ (`libm`, so the same bits with and without `std`).
    fn exp(self) -> Self;
    /// ln x.
    fn ln(self) -> Self;
    /// ln(1 + x), accurate for small x.
    fn ln_1p(self) -> Self;
    /// √x.
    fn sqrt(self) -> Self;

    /// The smaller of two non-NaN values.
    ///
    /// Written as a select so that it compiles to one `minsd`/`minss` on x86 (no branch, and
    /// none of the NaN fix-ups of `f64::min`, which cost 8 % more instructions in the monitor).
    #[inline(always)]
    fn min2(self, other: Self) -> Self {
        if other < self { other } else { self }
    }

    /// The larger of two non-NaN values.
    #[inline(always)]
    fn max2(self, other: Self) -> Self {
        if other > self { other } else { self }
    }
}

macro_rules! impl_real {
    ($t:ty, $exp:path, $ln:path, $ln_1p:path, $sqrt:path) => {
        impl Real for $t {
            const INFINITY: Self = <$t>::INFINITY;
            const NEG_INFINITY: Self = <$t>::NEG_INFINITY;
            const ZERO: Self = 0.0;

            #[inline(always)]
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn is_nan(self) -> bool {
                <$t>::is_nan(self)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline]
            fn exp(self) -> Self {
                $exp(self)
            }
            #[inline]
            fn ln(self) -> Self {
                $ln(self)
            }
            #[inline]
            fn ln_1p(self) -> Self {
                $ln_1p(self)
            }
            #[inline]
            fn sqrt(self) -> Self {
                $sqrt(self)
            }
        }
    };
}

impl_real!(f32, libm::expf, libm::logf, libm::log1pf, libm::sqrtf);
impl_real!(f64, libm::exp, libm::log, libm::log1p, libm::sqrt);
