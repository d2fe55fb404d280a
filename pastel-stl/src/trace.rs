//! A borrowed, row-major signal: sample `t` is `values[t * width .. (t + 1) * width]`.

use crate::Real;
use crate::error::EvalError;

/// A signal of `len()` samples of `width()` channels each, borrowed from the caller.
#[derive(Clone, Copy, Debug)]
pub struct Trace<'a, F> {
    values: &'a [F],
    width: usize,
}

impl<'a, F: Real> Trace<'a, F> {
    /// Wraps row-major `values` with `width` channels per sample.
    ///
    /// # Errors
    /// [`EvalError::TraceShape`] if `width` is 0 or does not divide `values.len()`.
    pub fn new(values: &'a [F], width: usize) -> Result<Self, EvalError> {
        if width == 0 || !values.len().is_multiple_of(width) {
            return Err(EvalError::TraceShape {
                len: values.len(),
                width,
            });
        }
        Ok(Trace { values, width })
    }

    /// Number of samples.
    #[inline]
    pub fn len(&self) -> usize {
        self.values.len() / self.width
    }

    /// True when there are no samples.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Channels per sample.
    #[inline]
    pub fn width(&self) -> usize {
        self.width
    }

    /// Sample `t` (panics if `t >= len()`, like slice indexing).
    #[inline]
    pub fn sample(&self, t: usize) -> &'a [F] {
        &self.values[t * self.width..(t + 1) * self.width]
    }

    /// The first non-finite value, as an error naming its sample and channel.
    pub(crate) fn check_finite(&self) -> Result<(), EvalError> {
        match self.values.iter().position(|v| !v.is_finite()) {
            Some(i) => Err(EvalError::NonFinite {
                sample: i / self.width,
                channel: i % self.width,
            }),
            None => Ok(()),
        }
    }
}
