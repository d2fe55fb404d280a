//! The [`Backend`] of this crate's own decoder: the weights borrowed, the sequence in a
//! [`KvCache`] over the caller's buffer, the spec encoded on board inside that buffer.

use pastel_stl::tokens::Scale;

use super::{Backend, CHANNELS, CopyFrom, SpecTokens};
use crate::decoder::{DecodeError, Decoder, LoadSpecError, Prediction, Token};
use crate::kv_cache::{CacheError, KvCache};
use crate::weights::{ModelKind, Weights};

/// Why the native backend refused a call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum NativeError {
    /// The cache buffer does not fit the model.
    Cache(CacheError),
    /// The spec could not be encoded.
    Spec(LoadSpecError),
    /// A token was refused.
    Decode(DecodeError),
}

impl core::fmt::Display for NativeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            NativeError::Cache(e) => e.fmt(f),
            NativeError::Spec(e) => e.fmt(f),
            NativeError::Decode(e) => e.fmt(f),
        }
    }
}

impl core::error::Error for NativeError {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            NativeError::Cache(e) => Some(e),
            NativeError::Spec(e) => Some(e),
            NativeError::Decode(e) => Some(e),
        }
    }
}

/// The native decoder over weights `'w` and a cache buffer `'c`, both the caller's.
#[derive(Debug)]
pub struct Native<'w, 'c> {
    decoder: Decoder<'w>,
    cache: KvCache<'c>,
}

impl<'w, 'c> Native<'w, 'c> {
    /// The backend of `weights` with its sequence in `storage`
    /// ([`KvCache::required_len`] values: a `static` array on firmware).
    ///
    /// # Errors
    /// [`NativeError::Cache`] if `storage` has another length.
    pub fn new(weights: Weights<'w>, storage: &'c mut [f32]) -> Result<Self, NativeError> {
        let decoder = Decoder::new(weights);
        let cache = KvCache::new(decoder.header(), storage).map_err(NativeError::Cache)?;
        Ok(Native { decoder, cache })
    }

    /// The decoder.
    pub fn decoder(&self) -> &Decoder<'w> {
        &self.decoder
    }

    /// The sequence so far (to copy for a look-ahead).
    pub fn cache(&self) -> &KvCache<'c> {
        &self.cache
    }
}

impl Backend for Native<'_, '_> {
    type Error = NativeError;

    fn kind(&self) -> ModelKind {
        self.decoder.header().kind
    }

    fn spec_token(&self) -> bool {
        self.decoder.header().spec_token
    }

    fn capacity(&self) -> usize {
        self.cache.capacity()
    }

    fn position(&self) -> usize {
        self.cache.position()
    }

    fn start(&mut self, spec: &SpecTokens, scale: &Scale<CHANNELS>) -> Result<(), NativeError> {
        match self.kind() {
            ModelKind::Pact => {
                self.cache.reset();
                Ok(())
            }
            ModelKind::Pastel => self
                .decoder
                .load_spec(&mut self.cache, spec, scale)
                .map_err(NativeError::Spec),
        }
    }

    fn spec_embedding(&self) -> Option<&[f32]> {
        self.cache.spec_embedding()
    }

    fn decode(&mut self, token: Token) -> Result<Prediction, NativeError> {
        self.decoder
            .step(&mut self.cache, token)
            .map_err(NativeError::Decode)
    }

    fn decode_block(
        &mut self,
        tokens: &[Token],
        out: &mut [Prediction],
    ) -> Result<(), NativeError> {
        self.decoder
            .step_block(&mut self.cache, tokens, out)
            .map_err(NativeError::Decode)
    }
}

impl CopyFrom for Native<'_, '_> {
    fn copy_from(&mut self, other: &Self) -> Result<usize, NativeError> {
        self.copy_newer_from(other, 0)
    }

    fn copy_newer_from(&mut self, other: &Self, shared: usize) -> Result<usize, NativeError> {
        other
            .cache
            .copy_newer_into(&mut self.cache, shared)
            .map(|values| values * core::mem::size_of::<f32>())
            .map_err(NativeError::Cache)
    }
}
