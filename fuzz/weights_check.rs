//! The property the `weights` fuzz target checks, shared with the corpus-replay test
//! (`pastel-rt/tests/fuzz_weights.rs`) so that CI exercises it on stable.
//!
//! Any bytes: `Weights::parse` returns an error or a file (never panics or reads out of
//! bounds), both as given and with the checksum field recomputed, so that mutations reach the
//! checks behind the checksum. A file that parses keeps its promises: every tensor of the
//! header's layout is there with its shape, every weight the kernels read is finite, and
//! writing the header and tensors again gives back exactly the same bytes (f32 and f16; an
//! int8 file's scales are the writer's only when each column reaches ±127, so its widened
//! values are written again as f32, which must succeed).

use pastel_rt::weights::{self, Encoding, Header, Weights};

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
        assert_eq!(t.values.encoding(), spec.encoding, "{}", spec.name);
        assert_eq!(t.values.len() as u64, spec.len());
        let values: Vec<f32> = (0..t.values.len())
            .map(|k| t.values.get(k).expect("in range"))
            .collect();
        assert!(values.iter().all(|v| v.is_finite()));
        owned.push((spec.name, values));
    }
    let refs: Vec<(&str, &[f32])> = owned.iter().map(|(n, d)| (n.as_str(), &d[..])).collect();
    if header.weights == Encoding::Int8 {
        let plain = Header {
            weights: Encoding::F32,
            ..header
        };
        weights::write(&plain, &refs).expect("an int8 file's weights write as f32");
        return;
    }
    let again = weights::write(&header, &refs).expect("a file that parses writes");
    assert_eq!(
        again, bytes,
        "a file that parses is what the writer makes of it"
    );
}
