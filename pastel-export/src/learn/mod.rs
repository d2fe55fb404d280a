//! PASTEL and the PACT baseline in burn, and how they learn from [`data`](crate::data): the
//! model, its batches, the training loop, DAgger rounds and the closed-loop evaluation
//! through the runtime (feature `train`).
//!
//! One direction here too: [`model`] ← [`batch`] (dataset files → the model's inputs) ←
//! [`evaluate`] ← [`dagger`] ← [`train`], which draws its [`curves`]; [`heap`] tunes the
//! process's allocator for burn's many large tensors.

pub mod batch;
pub mod curves;
pub mod dagger;
pub mod evaluate;
pub mod heap;
pub mod model;
pub mod train;
