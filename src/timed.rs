//! A [`Policy`] that times the one it wraps: what the tools and benches read a tick's cost
//! from, as the closed loop runs it (`pastel_rt::rollout`).

use std::time::{Duration, Instant};

use pastel_rt::policy::Policy;
use pastel_rt::spec::Spec;

/// `inner`, with the wall time of each call it answered.
///
/// ```
/// use pastel::timed::Timed;
/// use pastel_rt::policy::Policy;
/// use pastel_rt::spec::Spec;
///
/// struct Still;
/// impl Policy for Still {
///     type Error = core::convert::Infallible;
///     fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> { Ok(()) }
///     fn act(&mut self, _: [f32; 4]) -> Result<[f32; 2], Self::Error> { Ok([0.0; 2]) }
/// }
///
/// let mut timed = Timed::new(Still);
/// timed.reset(&Spec::<8>::parse("F[0,3] x >= 1", 3).unwrap()).unwrap();
/// timed.act([0.0; 4]).unwrap();
/// assert_eq!(timed.acts.len(), 1);
/// ```
#[derive(Debug)]
pub struct Timed<P> {
    /// The timed policy.
    pub inner: P,
    /// Every `reset`, summed.
    pub reset: Duration,
    /// Each `act`, in order.
    pub acts: Vec<Duration>,
    /// Every `executed`, summed.
    pub executed: Duration,
}

impl<P> Timed<P> {
    /// `inner`, nothing timed yet.
    pub fn new(inner: P) -> Self {
        Timed {
            inner,
            reset: Duration::ZERO,
            acts: Vec::new(),
            executed: Duration::ZERO,
        }
    }

    /// All `act`s, summed.
    pub fn acting(&self) -> Duration {
        self.acts.iter().sum()
    }

    /// Forgets what was timed.
    pub fn clear(&mut self) {
        self.reset = Duration::ZERO;
        self.acts.clear();
        self.executed = Duration::ZERO;
    }
}

impl<P: Policy> Policy for Timed<P> {
    type Error = P::Error;

    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error> {
        let t = Instant::now();
        let done = self.inner.reset(spec);
        self.reset += t.elapsed();
        done
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        let t = Instant::now();
        let action = self.inner.act(state);
        self.acts.push(t.elapsed());
        action
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
        let t = Instant::now();
        let done = self.inner.executed(action);
        self.executed += t.elapsed();
        done
    }
}
