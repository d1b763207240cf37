//! Which item a sample picks: prioritised (sum-tree over `priority^alpha`), uniform, or FIFO
//! (oldest first). Selectors are keyed by the table's u64 item keys, never by slot, so a late
//! priority update cannot land on an item that replaced an evicted one.

use std::collections::BTreeSet;

use crate::ids::IdMap;
use crate::sumtree::SumTree;
use warpzone_common::rng::Rng;

/// How a table picks the items it samples (config value: `"prioritized"`, `"uniform"`,
/// `"fifo"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SelectorKind {
    /// In proportion to `(priority + epsilon)^alpha` (prioritised experience replay).
    Prioritized,
    /// Every item equally likely, priorities ignored.
    Uniform,
    /// Always the oldest item (lowest key), priorities ignored.
    Fifo,
}

impl SelectorKind {
    /// The lowercase name the config and metrics use.
    pub fn name(self) -> &'static str {
        match self {
            SelectorKind::Prioritized => "prioritized",
            SelectorKind::Uniform => "uniform",
            SelectorKind::Fifo => "fifo",
        }
    }
}

/// Why a selector operation failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SelectorError {
    /// A key is inserted that the selector already holds.
    #[error("key {0} is already in the selector; keys must be unique")]
    DuplicateKey(u64),
    /// A key is updated or removed that the selector does not hold.
    #[error("key {0} is not in the selector; it was never inserted or has been removed")]
    UnknownKey(u64),
    /// A priority is negative or not finite.
    #[error("priority {0} is not a finite non-negative number; send priorities >= 0")]
    BadPriority(f64),
    /// A sample is asked of an empty selector, or of a prioritised one whose weights are all 0.
    #[error("nothing to sample: the selector is empty or every priority is zero")]
    Empty,
}

/// One pick: the key and the probability it had of being picked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pick {
    /// The picked item's key.
    pub key: u64,
    /// Probability the pick had, in (0, 1]; 1 for FIFO.
    pub probability: f64,
}

/// A selector of any [`SelectorKind`]; the table holds one.
#[derive(Debug)]
pub enum Selector {
    /// See [`SelectorKind::Prioritized`].
    Prioritized(Prioritized),
    /// See [`SelectorKind::Uniform`].
    Uniform(Uniform),
    /// See [`SelectorKind::Fifo`].
    Fifo(Fifo),
}

impl Selector {
    /// An empty selector of `kind`; `alpha` is used only by the prioritised one, `capacity`
    /// sizes its sum-tree up front (it grows past that if needed).
    pub fn new(kind: SelectorKind, alpha: f64, capacity: usize) -> Self {
        match kind {
            SelectorKind::Prioritized => Selector::Prioritized(Prioritized::new(alpha, capacity)),
            SelectorKind::Uniform => Selector::Uniform(Uniform::default()),
            SelectorKind::Fifo => Selector::Fifo(Fifo::default()),
        }
    }

    /// Adds `epsilon` to every priority before the exponent (PER's `|delta| + epsilon`), so
    /// an item whose priority fell to 0 can still be sampled and corrected later.
    pub fn with_priority_epsilon(mut self, epsilon: f64) -> Self {
        if let Selector::Prioritized(p) = &mut self {
            p.epsilon = epsilon;
        }
        self
    }

    /// Number of items held.
    pub fn len(&self) -> usize {
        match self {
            Selector::Prioritized(s) => s.len(),
            Selector::Uniform(s) => s.keys.len(),
            Selector::Fifo(s) => s.keys.len(),
        }
    }

    /// Whether no item is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Adds `key` with `priority` (>= 0, finite); fails on a key already held.
    pub fn insert(&mut self, key: u64, priority: f64) -> Result<(), SelectorError> {
        check_priority(priority)?;
        match self {
            Selector::Prioritized(s) => s.insert(key, priority),
            Selector::Uniform(s) => s.insert(key),
            Selector::Fifo(s) => {
                if s.keys.insert(key) {
                    Ok(())
                } else {
                    Err(SelectorError::DuplicateKey(key))
                }
            }
        }
    }

    /// Sets `key`'s priority (>= 0, finite); a no-op apart from the checks for uniform and FIFO.
    pub fn update(&mut self, key: u64, priority: f64) -> Result<(), SelectorError> {
        check_priority(priority)?;
        match self {
            Selector::Prioritized(s) => s.update(key, priority),
            Selector::Uniform(s) => {
                if s.slot.contains_key(&key) {
                    Ok(())
                } else {
                    Err(SelectorError::UnknownKey(key))
                }
            }
            Selector::Fifo(s) => {
                if s.keys.contains(&key) {
                    Ok(())
                } else {
                    Err(SelectorError::UnknownKey(key))
                }
            }
        }
    }

    /// Removes `key`; fails if it is not held.
    pub fn remove(&mut self, key: u64) -> Result<(), SelectorError> {
        match self {
            Selector::Prioritized(s) => s.remove(key),
            Selector::Uniform(s) => s.remove(key),
            Selector::Fifo(s) => {
                if s.keys.remove(&key) {
                    Ok(())
                } else {
                    Err(SelectorError::UnknownKey(key))
                }
            }
        }
    }

    /// Picks one item; fails with [`SelectorError::Empty`] when nothing can be picked.
    pub fn sample(&self, rng: &mut Rng) -> Result<Pick, SelectorError> {
        match self {
            Selector::Prioritized(s) => s.sample(rng),
            Selector::Uniform(s) => {
                if s.keys.is_empty() {
                    return Err(SelectorError::Empty);
                }
                let key = s.keys[rng.below(s.keys.len())];
                Ok(Pick {
                    key,
                    probability: 1.0 / s.keys.len() as f64,
                })
            }
            Selector::Fifo(s) => {
                let key = *s.keys.first().ok_or(SelectorError::Empty)?;
                Ok(Pick {
                    key,
                    probability: 1.0,
                })
            }
        }
    }
}

fn check_priority(p: f64) -> Result<(), SelectorError> {
    if p.is_finite() && p >= 0.0 {
        Ok(())
    } else {
        Err(SelectorError::BadPriority(p))
    }
}

/// Dense slots in a sum-tree; removal moves the last slot into the hole so the tree stays
/// as small as the table.
#[derive(Debug)]
pub struct Prioritized {
    alpha: f64,
    epsilon: f64,
    tree: SumTree,
    slot_of: IdMap<usize>,
    key_at: Vec<u64>,
}

impl Prioritized {
    /// An empty prioritised selector with exponent `alpha`, its tree sized for `capacity` items
    /// (at most 2^20 up front; it grows on demand).
    pub fn new(alpha: f64, capacity: usize) -> Self {
        Prioritized {
            alpha,
            epsilon: 0.0,
            tree: SumTree::new(capacity.min(1 << 20)),
            slot_of: IdMap::default(),
            key_at: Vec::new(),
        }
    }

    /// Number of items held.
    pub fn len(&self) -> usize {
        self.key_at.len()
    }

    /// Whether no item is held.
    pub fn is_empty(&self) -> bool {
        self.key_at.is_empty()
    }

    /// Sum of `priority^alpha` over all items.
    pub fn total(&self) -> f64 {
        self.tree.total()
    }

    fn weight(&self, priority: f64) -> f64 {
        let p = priority + self.epsilon;
        if self.alpha == 1.0 {
            p
        } else {
            p.powf(self.alpha)
        }
    }

    /// Adds `key` with `priority`; fails on a key already held.
    pub fn insert(&mut self, key: u64, priority: f64) -> Result<(), SelectorError> {
        if self.slot_of.contains_key(&key) {
            return Err(SelectorError::DuplicateKey(key));
        }
        let slot = self.key_at.len();
        if slot >= self.tree.capacity() {
            self.tree.grow(slot + 1);
        }
        let w = self.weight(priority);
        self.tree
            .set(slot, w)
            .map_err(|_| SelectorError::BadPriority(priority))?;
        self.slot_of.insert(key, slot);
        self.key_at.push(key);
        Ok(())
    }

    /// Sets `key`'s priority; fails if it is not held.
    pub fn update(&mut self, key: u64, priority: f64) -> Result<(), SelectorError> {
        let slot = *self
            .slot_of
            .get(&key)
            .ok_or(SelectorError::UnknownKey(key))?;
        let w = self.weight(priority);
        self.tree
            .set(slot, w)
            .map_err(|_| SelectorError::BadPriority(priority))
    }

    /// Removes `key`, moving the last slot into its place; fails if it is not held.
    pub fn remove(&mut self, key: u64) -> Result<(), SelectorError> {
        let slot = self
            .slot_of
            .remove(&key)
            .ok_or(SelectorError::UnknownKey(key))?;
        let last = self.key_at.len() - 1;
        if slot != last {
            let moved = self.key_at[last];
            let w = self.tree.get(last);
            self.key_at[slot] = moved;
            self.slot_of.insert(moved, slot);
            // Slots are always in range here, so these cannot fail.
            let _ = self.tree.set(slot, w);
        }
        let _ = self.tree.set(last, 0.0);
        self.key_at.pop();
        if self.key_at.is_empty() {
            // Clear whatever rounding residue the incremental sums hold.
            self.tree.rebuild();
        }
        Ok(())
    }

    /// Picks one item in proportion to its weight; fails when the total weight is 0.
    pub fn sample(&self, rng: &mut Rng) -> Result<Pick, SelectorError> {
        let total = self.tree.total();
        let slot = self.tree.find(rng.next_f64()).ok_or(SelectorError::Empty)?;
        let key = *self.key_at.get(slot).ok_or(SelectorError::Empty)?;
        // Incremental sums can sit a rounding error below a leaf; a probability stays <= 1.
        Ok(Pick {
            key,
            probability: (self.tree.get(slot) / total).min(1.0),
        })
    }

    /// The weight the tree holds for `key` (`priority^alpha`), for tests and stats.
    pub fn weight_of(&self, key: u64) -> Option<f64> {
        self.slot_of.get(&key).map(|&s| self.tree.get(s))
    }
}

/// Uniform selection: keys in a dense array, removal by swap with the last.
#[derive(Debug, Default)]
pub struct Uniform {
    keys: Vec<u64>,
    slot: IdMap<usize>,
}

impl Uniform {
    fn insert(&mut self, key: u64) -> Result<(), SelectorError> {
        if self.slot.contains_key(&key) {
            return Err(SelectorError::DuplicateKey(key));
        }
        self.slot.insert(key, self.keys.len());
        self.keys.push(key);
        Ok(())
    }

    fn remove(&mut self, key: u64) -> Result<(), SelectorError> {
        let slot = self
            .slot
            .remove(&key)
            .ok_or(SelectorError::UnknownKey(key))?;
        self.keys.swap_remove(slot);
        if let Some(&moved) = self.keys.get(slot) {
            self.slot.insert(moved, slot);
        }
        Ok(())
    }
}

/// Keys in order; item keys grow monotonically, so the smallest key is the oldest item.
#[derive(Debug, Default)]
pub struct Fifo {
    keys: BTreeSet<u64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_picks_oldest_and_uniform_is_flat() {
        let mut rng = Rng::new(1);
        let mut f = Selector::new(SelectorKind::Fifo, 1.0, 8);
        for k in [5, 3, 9] {
            f.insert(k, 1.0).unwrap();
        }
        assert_eq!(f.sample(&mut rng).unwrap().key, 3);
        f.remove(3).unwrap();
        assert_eq!(f.sample(&mut rng).unwrap().key, 5);

        let mut u = Selector::new(SelectorKind::Uniform, 1.0, 8);
        for k in 0..4 {
            u.insert(k, 0.0).unwrap();
        }
        u.remove(1).unwrap();
        let p = u.sample(&mut rng).unwrap();
        assert!(p.key != 1);
        assert!((p.probability - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(u.remove(1), Err(SelectorError::UnknownKey(1)));
    }

    #[test]
    fn prioritized_applies_alpha_and_rejects_bad_input() {
        let mut p = Prioritized::new(0.5, 4);
        p.insert(10, 4.0).unwrap();
        assert_eq!(p.weight_of(10), Some(2.0));
        assert_eq!(p.insert(10, 1.0), Err(SelectorError::DuplicateKey(10)));
        assert_eq!(p.update(11, 1.0), Err(SelectorError::UnknownKey(11)));
        let mut s = Selector::Prioritized(p);
        assert!(matches!(
            s.update(10, f64::NAN),
            Err(SelectorError::BadPriority(_))
        ));
        assert!(matches!(
            s.insert(12, f64::INFINITY),
            Err(SelectorError::BadPriority(_))
        ));
        // Growing past the initial capacity keeps working.
        for k in 100..200 {
            s.insert(k, 1.0).unwrap();
        }
        assert_eq!(s.len(), 101);
    }

    #[test]
    fn a_zero_priority_item_is_still_sampled_with_an_epsilon() {
        let mut rng = Rng::new(3);
        let mut without = Selector::new(SelectorKind::Prioritized, 0.6, 4);
        let mut with = Selector::new(SelectorKind::Prioritized, 0.6, 4).with_priority_epsilon(0.05);
        for s in [&mut without, &mut with] {
            s.insert(1, 1.0).unwrap();
            s.insert(2, 1.0).unwrap();
            s.update(2, 0.0).unwrap();
        }
        let hits = |s: &Selector, rng: &mut Rng| {
            (0..2_000)
                .filter(|_| s.sample(rng).unwrap().key == 2)
                .count()
        };
        assert_eq!(hits(&without, &mut rng), 0);
        // P(2) = 0.05^0.6 / (1.05^0.6 + 0.05^0.6), about 0.14.
        let n = hits(&with, &mut rng);
        assert!((150..450).contains(&n), "{n} of 2000");
    }
}
