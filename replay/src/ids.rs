//! Hash maps keyed by ids the server issues itself (item keys, frame ids). Those come in
//! sequence and no client chooses them, so SipHash's resistance to crafted keys buys nothing,
//! while it is a measurable share of every sample (a batch of 256 does ~5,000 lookups under
//! the table lock). Maps keyed by client-chosen values (stream ids) keep the default hasher.

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

/// Multiplicative hash of one u64 (one widening multiply and a fold).
#[derive(Debug, Default, Clone, Copy)]
pub struct IdHasher(u64);

const K: u64 = 0x9E37_79B9_7F4A_7C15;

impl Hasher for IdHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        // Not used by u64 keys; kept correct for any other key type.
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ u64::from(b)).wrapping_mul(K);
        }
    }

    fn write_u64(&mut self, x: u64) {
        // Folded 128-bit product: every bit of the id reaches both ends of the hash, the low
        // bits that pick a bucket and the high ones hashbrown keeps as tags.
        let m = u128::from(self.0 ^ x) * u128::from(K);
        self.0 = (m as u64) ^ ((m >> 64) as u64);
    }
}

/// A `HashMap` keyed by server-issued ids, hashed with [`IdHasher`].
pub type IdMap<V> = HashMap<u64, V, BuildHasherDefault<IdHasher>>;
/// A `HashSet` of server-issued ids, hashed with [`IdHasher`].
pub type IdSet = HashSet<u64, BuildHasherDefault<IdHasher>>;

/// An empty [`IdMap`] with room for `n` entries.
pub fn map_with_capacity<V>(n: usize) -> IdMap<V> {
    IdMap::with_capacity_and_hasher(n, BuildHasherDefault::default())
}

/// An empty [`IdSet`] with room for `n` entries.
pub fn set_with_capacity(n: usize) -> IdSet {
    IdSet::with_capacity_and_hasher(n, BuildHasherDefault::default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequential_ids_spread_over_buckets_and_maps_work() {
        // 1024 ids into the low 10 bits (a 1024-bucket table): a random function fills about
        // 1 - 1/e of them (647); a weak hash of runs or strides of ids would pile them up.
        for ids in [
            (5000..5000 + 1024u64).collect::<Vec<_>>(),
            (0..1024u64).map(|i| i << 10).collect(),
            (0..1024u64).map(|i| i << 40).collect(),
        ] {
            let low: std::collections::HashSet<u64> = ids
                .iter()
                .map(|&id| {
                    let mut h = IdHasher::default();
                    h.write_u64(id);
                    h.finish() & 1023
                })
                .collect();
            assert!(low.len() > 600, "{} distinct buckets of 1024", low.len());
        }
        let mut m = map_with_capacity(4);
        for id in 0..10_000u64 {
            m.insert(id * 7, id);
        }
        assert_eq!(m.len(), 10_000);
        assert_eq!(m.get(&(7 * 4321)), Some(&4321));
        assert_eq!(m.get(&5), None);
    }
}
