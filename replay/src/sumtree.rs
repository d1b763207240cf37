//! A sum-tree over dense slots: O(log n) update and prefix-sum search, in f64.
//!
//! Leaves hold non-negative weights; every internal node holds the sum of its children.
//! Repeated incremental updates accumulate rounding error in the internal nodes, so the tree
//! rebuilds all sums from the leaves every `rebuild_every` updates (drift control).

/// Why a sum-tree update was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SumTreeError {
    /// The slot is at or past the tree's capacity.
    #[error("slot {slot} is outside the sum-tree's {capacity} slots; grow the tree first")]
    SlotOutOfRange {
        /// The slot passed.
        slot: usize,
        /// Slots the tree has.
        capacity: usize,
    },
    /// The weight is negative or not finite; carries it.
    #[error("weight {0} is not a finite non-negative number; pass a value >= 0")]
    BadWeight(f64),
}

/// Weights in dense slots `0..capacity()`, with their running sums.
#[derive(Debug, Clone)]
pub struct SumTree {
    /// Number of leaves, a power of two.
    leaves: usize,
    /// `nodes[1]` is the root; leaf i is `nodes[leaves + i]`.
    nodes: Vec<f64>,
    updates_since_rebuild: u64,
    rebuild_every: u64,
}

impl SumTree {
    /// A tree of all-zero weights with `capacity` rounded up to a power of two slots.
    pub fn new(capacity: usize) -> Self {
        let leaves = capacity.max(1).next_power_of_two();
        SumTree {
            leaves,
            nodes: vec![0.0; 2 * leaves],
            updates_since_rebuild: 0,
            rebuild_every: (leaves as u64).max(1 << 16),
        }
    }

    /// Number of slots (a power of two).
    pub fn capacity(&self) -> usize {
        self.leaves
    }

    /// Sum of all weights.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Weight of `slot`; 0 for a slot past the capacity.
    pub fn get(&self, slot: usize) -> f64 {
        self.nodes.get(self.leaves + slot).copied().unwrap_or(0.0)
    }

    /// Doubles the leaf count until `capacity` slots fit, keeping the weights.
    pub fn grow(&mut self, capacity: usize) {
        if capacity <= self.leaves {
            return;
        }
        let mut next = SumTree::new(capacity);
        next.nodes[next.leaves..next.leaves + self.leaves]
            .copy_from_slice(&self.nodes[self.leaves..]);
        next.rebuild();
        *self = next;
    }

    /// Sets the weight of `slot` (finite, >= 0) and updates the sums above it.
    pub fn set(&mut self, slot: usize, weight: f64) -> Result<(), SumTreeError> {
        if slot >= self.leaves {
            return Err(SumTreeError::SlotOutOfRange {
                slot,
                capacity: self.leaves,
            });
        }
        if !weight.is_finite() || weight < 0.0 {
            return Err(SumTreeError::BadWeight(weight));
        }
        let mut i = self.leaves + slot;
        let delta = weight - self.nodes[i];
        self.nodes[i] = weight;
        i /= 2;
        while i >= 1 {
            self.nodes[i] += delta;
            i /= 2;
        }
        self.updates_since_rebuild += 1;
        if self.updates_since_rebuild >= self.rebuild_every {
            self.rebuild();
        }
        Ok(())
    }

    /// Recomputes every internal sum from the leaves, removing accumulated drift.
    pub fn rebuild(&mut self) {
        for i in (1..self.leaves).rev() {
            self.nodes[i] = self.nodes[2 * i] + self.nodes[2 * i + 1];
        }
        self.updates_since_rebuild = 0;
    }

    /// The slot whose prefix-sum interval contains `u * total()` for `u` in [0, 1), or `None`
    /// when the tree is empty. Never returns a zero-weight slot: at each node the search only
    /// descends into a child with a positive sum, so rounding cannot land on an empty leaf.
    pub fn find(&self, u: f64) -> Option<usize> {
        let total = self.total();
        if total <= 0.0 || !total.is_finite() {
            return None;
        }
        let mut target = (u.clamp(0.0, 1.0) * total).min(total);
        let mut i = 1;
        while i < self.leaves {
            let left = self.nodes[2 * i];
            let right = self.nodes[2 * i + 1];
            if (target < left && left > 0.0) || right <= 0.0 {
                i *= 2;
            } else {
                target = (target - left).max(0.0);
                i = 2 * i + 1;
            }
        }
        let slot = i - self.leaves;
        if self.nodes[i] > 0.0 {
            Some(slot)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_and_finds() {
        let mut t = SumTree::new(5);
        assert_eq!(t.capacity(), 8);
        t.set(0, 1.0).unwrap();
        t.set(3, 3.0).unwrap();
        assert_eq!(t.total(), 4.0);
        assert_eq!(t.find(0.0), Some(0));
        assert_eq!(t.find(0.24), Some(0));
        assert_eq!(t.find(0.26), Some(3));
        assert_eq!(t.find(0.999_999), Some(3));
        assert_eq!(t.find(1.0), Some(3));
        assert!(t.set(8, 1.0).is_err());
        assert!(t.set(1, f64::NAN).is_err());
        assert!(t.set(1, -1.0).is_err());
    }

    #[test]
    fn grow_keeps_weights() {
        let mut t = SumTree::new(2);
        t.set(1, 2.0).unwrap();
        t.grow(9);
        assert_eq!(t.capacity(), 16);
        assert_eq!(t.get(1), 2.0);
        assert_eq!(t.total(), 2.0);
    }

    #[test]
    fn rebuild_removes_drift() {
        let mut t = SumTree::new(4);
        for k in 0..100_000 {
            t.set(k % 4, 0.1 * ((k % 7) as f64)).unwrap();
        }
        let exact: f64 = (0..4).map(|s| t.get(s)).sum();
        t.rebuild();
        assert!((t.total() - exact).abs() < 1e-12);
    }
}
