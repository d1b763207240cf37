//! The pool's historical markings: the global innovation and hidden-node counters, and the
//! table that gives one generation's identical structural mutations identical numbers.
//!
//! As in the NEAT paper (Stanley and Miikkulainen 2002, section 3.2), the table lives for one
//! generation: a link `a -> b` added by several genomes while breeding one generation gets
//! one innovation number, and splitting the same connection (by innovation) in several
//! genomes gives them one new node id and one pair of innovation numbers. The same mutation
//! in a later generation gets fresh numbers. (MarI/O instead numbers every mutation anew and
//! numbers hidden neurons per genome.) Since every number is handed out once, an innovation
//! always means the same `in_node -> out_node` in every genome of the pool.

use std::collections::BTreeMap;

use crate::genome::{Innovation, NodeId};

/// The new node and the two connections that replace a split connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Split {
    /// The new hidden node.
    pub node: NodeId,
    /// Innovation of `in_node -> node`.
    pub into: Innovation,
    /// Innovation of `node -> out_node`.
    pub out_of: Innovation,
}

/// Counters plus this generation's table of structural mutations.
#[derive(Debug, Clone)]
pub(crate) struct Innovations {
    next_innovation: Innovation,
    next_node: NodeId,
    links: BTreeMap<(NodeId, NodeId), Innovation>,
    splits: BTreeMap<Innovation, Split>,
}

impl Innovations {
    /// A table for a new generation; the counters come from the pool.
    pub fn new(next_innovation: Innovation, next_node: NodeId) -> Self {
        Innovations {
            next_innovation,
            next_node,
            links: BTreeMap::new(),
            splits: BTreeMap::new(),
        }
    }

    /// The next innovation number to hand out.
    pub fn next_innovation(&self) -> Innovation {
        self.next_innovation
    }

    /// The next hidden-node id to hand out.
    pub fn next_node(&self) -> NodeId {
        self.next_node
    }

    fn fresh_innovation(&mut self) -> Option<Innovation> {
        let i = self.next_innovation;
        self.next_innovation = i.checked_add(1)?;
        Some(i)
    }

    /// The innovation of link `in_node -> out_node` this generation; `None` only when the
    /// counter is exhausted (the mutation is then skipped).
    pub fn link(&mut self, in_node: NodeId, out_node: NodeId) -> Option<Innovation> {
        if let Some(&i) = self.links.get(&(in_node, out_node)) {
            return Some(i);
        }
        let i = self.fresh_innovation()?;
        self.links.insert((in_node, out_node), i);
        Some(i)
    }

    /// The split of connection `innovation` this generation.
    pub fn split(&mut self, innovation: Innovation) -> Option<Split> {
        if let Some(&s) = self.splits.get(&innovation) {
            return Some(s);
        }
        let s = self.fresh_split()?;
        self.splits.insert(innovation, s);
        Some(s)
    }

    /// A split with new numbers that is not recorded, for a genome that already holds the
    /// recorded split's node (which breeding from the previous generation cannot produce).
    pub fn fresh_split(&mut self) -> Option<Split> {
        let node = self.next_node;
        let next_node = node.checked_add(1)?;
        let into = self.fresh_innovation()?;
        let out_of = self.fresh_innovation()?;
        self.next_node = next_node;
        Some(Split { node, into, out_of })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_generation_shares_numbers_for_the_same_mutation() {
        let mut t = Innovations::new(10, 100);
        let a = t.link(0, 5).unwrap();
        assert_eq!(t.link(1, 5).unwrap(), a + 1);
        assert_eq!(t.link(0, 5).unwrap(), a);
        let s = t.split(a).unwrap();
        assert_eq!(t.split(a).unwrap(), s);
        assert_eq!(s.node, 100);
        let other = t.split(a + 1).unwrap();
        assert_eq!(other.node, 101);
        assert_ne!(other.into, s.into);
        let fresh = t.fresh_split().unwrap();
        assert_eq!(fresh.node, 102);
        assert_eq!(t.split(a).unwrap(), s);
        assert_eq!((t.next_innovation(), t.next_node()), (18, 103));
    }

    #[test]
    fn exhausted_counters_refuse_instead_of_wrapping() {
        let mut t = Innovations::new(u64::MAX, NodeId::MAX);
        assert!(t.link(0, 1).is_none());
        assert!(t.fresh_split().is_none());
    }
}
