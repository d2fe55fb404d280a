//! The property the `weights` fuzz target checks, shared with the corpus-replay test
//! (`pastel-rt/tests/fuzz_weights.rs`) so that CI exercises it on stable.
//!
//! Any bytes: `Weights::parse` returns an error or a file (never panics or reads out of
//! bounds), both as given and with the checksum field recomputed, so that mutations reach the
//! checks behind the checksum. A file that parses keeps its promises: every tensor of the
//! header's layout is there with its shape, finite, and writing the header and tensors again
//! gives back exactly the same bytes.

use pastel_rt::weights::{self, Weights};

/// `data` copied to 8-byte aligned memory, so that the reader's alignment rule is not what
/// stops it.
fn aligned(data: &[u8]) -> (Vec<u64>, usize) {
    let mut words = vec![0_u64; data.len().div_ceil(8)];
    bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..data.len()].copy_from_slice(data);
    (words, data.len())
}

pub fn parse(data: &[u8]) {
    let (mut words, n) = aligned(data);
    check(&bytemuck::cast_slice::<u64, u8>(&words)[..n]);
    let bytes = &mut bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..n];
    if bytes.len() >= 28 {
        let crc = weights::checksum_of(bytes);
        bytes[24..28].copy_from_slice(&crc.to_le_bytes());
        check(bytes);
    }
}

fn check(bytes: &[u8]) {
    let Ok(w) = Weights::parse(bytes) else {
        return;
    };
    let header = *w.header();
    let mut owned = Vec::new();
    for (i, spec) in header.layout().enumerate() {
        let t = w.get(i).expect("every tensor of the layout is there");
        assert_eq!(t.shape(), spec.shape(), "{}", spec.name);
        assert_eq!(t.data.len() as u64, spec.len());
        assert!(t.data.iter().all(|v| v.is_finite()));
        owned.push((spec.name, t.data));
    }
    let refs: Vec<(&str, &[f32])> = owned.iter().map(|(n, d)| (n.as_str(), *d)).collect();
    let again = weights::write(&header, &refs).expect("a file that parses writes");
    assert_eq!(
        again, bytes,
        "a file that parses is what the writer makes of it"
    );
}
