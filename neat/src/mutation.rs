//! MarI/O's `mutate`: drift the genome's own rates, then point, link, bias-link, node,
//! enable and disable mutations, each as many times as its rate allows.
//!
//! Link mutations that would close a cycle are skipped (like MarI/O's skip of an existing
//! link), so every genome stays feed-forward.

use warpzone_common::rng::Rng;

use crate::config::NeatConfig;
use crate::genome::{ConnectionGene, Genome, NodeId};
use crate::innovation::Innovations;

/// Most attempts one mutation kind makes in one `mutate`. MarI/O has no cap; rates drift
/// without bound, and one that had drifted to thousands would stall a generation.
pub(crate) const MAX_ATTEMPTS: u32 = 1000;

/// Ceiling on a drifting rate, so it stays finite (a checkpoint with an infinite rate could
/// not be read back).
const MAX_RATE: f64 = 1e12;

/// Mutates `genome` in place, drawing only from `rng`.
pub(crate) fn mutate(
    genome: &mut Genome,
    config: &NeatConfig,
    innovations: &mut Innovations,
    rng: &mut Rng,
) {
    drift_rates(genome, config, rng);
    let rates = genome.mutation_rates;
    if rng.next_f64() < rates.connections {
        point_mutate(genome, config, rng);
    }
    for _ in 0..attempts(rates.link, rng) {
        link_mutate(genome, config, innovations, rng, false);
    }
    for _ in 0..attempts(rates.bias, rng) {
        link_mutate(genome, config, innovations, rng, true);
    }
    for _ in 0..attempts(rates.node, rng) {
        node_mutate(genome, config, innovations, rng);
    }
    for _ in 0..attempts(rates.enable, rng) {
        toggle_mutate(genome, rng, true);
    }
    for _ in 0..attempts(rates.disable, rng) {
        toggle_mutate(genome, rng, false);
    }
}

fn drift_rates(genome: &mut Genome, config: &NeatConfig, rng: &mut Rng) {
    for rate in genome.mutation_rates.all_mut() {
        let factor = if rng.below(2) == 0 {
            config.rate_decrease
        } else {
            config.rate_increase
        };
        *rate = (*rate * factor).min(MAX_RATE);
    }
}

/// MarI/O's `while p > 0 do if random() < p then mutate end; p = p - 1 end`, counted first.
fn attempts(rate: f64, rng: &mut Rng) -> u32 {
    let mut p = rate;
    let mut hits = 0;
    let mut tries = 0;
    while p > 0.0 && tries < MAX_ATTEMPTS {
        if rng.next_f64() < p {
            hits += 1;
        }
        p -= 1.0;
        tries += 1;
    }
    hits
}

fn uniform_weight(config: &NeatConfig, rng: &mut Rng) -> f64 {
    rng.next_f64() * 2.0 * config.weight_range - config.weight_range
}

fn point_mutate(genome: &mut Genome, config: &NeatConfig, rng: &mut Rng) {
    let step = genome.mutation_rates.step;
    for c in &mut genome.connections {
        let w = if rng.next_f64() < config.perturb_chance {
            c.weight + rng.next_f64() * 2.0 * step - step
        } else {
            uniform_weight(config, rng)
        };
        // Unreachable in practice; a non-finite weight would make the genome unreadable.
        c.weight = if w.is_finite() { w } else { 0.0 };
    }
}

/// A link from any node (the bias when `force_bias`) to an output or hidden node; skipped
/// when it exists or would close a cycle.
fn link_mutate(
    genome: &mut Genome,
    config: &NeatConfig,
    innovations: &mut Innovations,
    rng: &mut Rng,
    force_bias: bool,
) {
    let num_inputs = genome.num_inputs();
    let first_target = num_inputs + 1;
    let n = genome.nodes.len();
    let source = if force_bias {
        num_inputs as NodeId
    } else {
        genome.nodes[rng.below(n)].id
    };
    let target = genome.nodes[first_target + rng.below(n - first_target)].id;
    if genome.has_link(source, target) || genome.would_cycle(source, target) {
        return;
    }
    let Some(innovation) = innovations.link(source, target) else {
        return;
    };
    let weight = uniform_weight(config, rng);
    genome.insert_connection(ConnectionGene {
        innovation,
        in_node: source,
        out_node: target,
        weight,
        enabled: true,
    });
}

/// Splits a random connection: it is disabled, and `in -> new` (weight 1) and `new -> out`
/// (the old weight) take its place. A disabled pick is a skipped mutation, as in MarI/O.
fn node_mutate(
    genome: &mut Genome,
    config: &NeatConfig,
    innovations: &mut Innovations,
    rng: &mut Rng,
) {
    if genome.connections.is_empty() || genome.nodes.len() >= config.max_nodes {
        return;
    }
    let index = rng.below(genome.connections.len());
    let old = genome.connections[index];
    if !old.enabled {
        return;
    }
    let Some(mut split) = innovations.split(old.innovation) else {
        return;
    };
    if genome.node_index(split.node).is_some() {
        match innovations.fresh_split() {
            Some(s) => split = s,
            None => return,
        }
    }
    genome.connections[index].enabled = false;
    genome.insert_hidden(split.node);
    genome.insert_connection(ConnectionGene {
        innovation: split.into,
        in_node: old.in_node,
        out_node: split.node,
        weight: 1.0,
        enabled: true,
    });
    genome.insert_connection(ConnectionGene {
        innovation: split.out_of,
        in_node: split.node,
        out_node: old.out_node,
        weight: old.weight,
        enabled: true,
    });
}

/// Sets `enabled` on one random gene that has the other value.
fn toggle_mutate(genome: &mut Genome, rng: &mut Rng, enabled: bool) {
    let candidates = genome
        .connections
        .iter()
        .filter(|c| c.enabled != enabled)
        .count();
    if candidates == 0 {
        return;
    }
    let pick = rng.below(candidates);
    if let Some(c) = genome
        .connections
        .iter_mut()
        .filter(|c| c.enabled != enabled)
        .nth(pick)
    {
        c.enabled = enabled;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::genome::{MutationRates, NodeKind};

    fn setup() -> (Genome, NeatConfig, Innovations, Rng) {
        let config = NeatConfig::default();
        let g = Genome::new(3, 2, MutationRates::from_config(&config)).unwrap();
        (g, config, Innovations::new(0, 6), Rng::new(7))
    }

    fn valid(g: &Genome) {
        Genome::from_parts(g.nodes.clone(), g.connections.clone(), g.mutation_rates).unwrap();
    }

    #[test]
    fn attempts_follow_mario_chance_arithmetic() {
        let mut rng = Rng::new(1);
        assert_eq!(attempts(2.0, &mut rng), 2);
        assert_eq!(attempts(0.0, &mut rng), 0);
        let hits: u32 = (0..10_000).map(|_| attempts(1.5, &mut rng)).sum();
        assert!((14_000..16_000).contains(&hits), "{hits}");
        assert_eq!(attempts(1e9, &mut rng), MAX_ATTEMPTS);
    }

    #[test]
    fn link_mutation_adds_a_new_acyclic_link_to_a_non_input() {
        let (mut g, config, mut inn, mut rng) = setup();
        for _ in 0..200 {
            link_mutate(&mut g, &config, &mut inn, &mut rng, false);
            valid(&g);
        }
        // Every non-output source (3 inputs + bias) can reach both outputs; outputs may feed
        // each other one way only.
        assert_eq!(g.connections.len(), 4 * 2 + 1);
        let mut h = setup().0;
        link_mutate(&mut h, &config, &mut inn, &mut rng, true);
        assert_eq!(
            h.connections[0].in_node, 3,
            "a bias link starts at the bias"
        );
    }

    #[test]
    fn node_mutation_splits_an_enabled_link() {
        let (mut g, config, mut inn, mut rng) = setup();
        link_mutate(&mut g, &config, &mut inn, &mut rng, true);
        let old = g.connections[0];
        node_mutate(&mut g, &config, &mut inn, &mut rng);
        valid(&g);
        assert!(!g.connections[0].enabled);
        assert_eq!(g.nodes.last().unwrap().kind, NodeKind::Hidden);
        let new = g.nodes.last().unwrap().id;
        let into = g.connections.iter().find(|c| c.out_node == new).unwrap();
        let out_of = g.connections.iter().find(|c| c.in_node == new).unwrap();
        assert_eq!((into.in_node, into.weight), (old.in_node, 1.0));
        assert_eq!((out_of.out_node, out_of.weight), (old.out_node, old.weight));
        // Splitting the same gene again in this generation (after re-enabling it) must not
        // reuse the node the genome already has.
        g.connections[0].enabled = true;
        for _ in 0..100 {
            if !g.connections[0].enabled {
                break;
            }
            node_mutate(&mut g, &config, &mut inn, &mut rng);
        }
        assert!(
            !g.connections[0].enabled,
            "the re-enabled gene was split again"
        );
        valid(&g);
        let hidden = g
            .nodes
            .iter()
            .filter(|n| n.kind == NodeKind::Hidden)
            .count();
        let split = g.connections.iter().filter(|c| !c.enabled).count();
        // Gene 0 was split twice but is one disabled gene.
        assert_eq!(hidden, split + 1, "every split got its own hidden node");
        let capped = NeatConfig {
            max_nodes: g.nodes.len(),
            ..config
        };
        let before = g.clone();
        for _ in 0..20 {
            node_mutate(&mut g, &capped, &mut inn, &mut rng);
        }
        assert_eq!(g, before, "max_nodes stops node mutations");
    }

    #[test]
    fn same_split_in_two_genomes_shares_node_and_innovations() {
        let (mut a, config, mut inn, mut rng) = setup();
        link_mutate(&mut a, &config, &mut inn, &mut rng, true);
        let mut b = a.clone();
        node_mutate(&mut a, &config, &mut inn, &mut rng);
        node_mutate(&mut b, &config, &mut inn, &mut rng);
        assert_eq!(a.nodes, b.nodes);
        let links = |g: &Genome| {
            g.connections
                .iter()
                .map(|c| (c.innovation, c.in_node, c.out_node))
                .collect::<Vec<_>>()
        };
        assert_eq!(links(&a), links(&b));
    }

    #[test]
    fn toggles_and_full_mutations_keep_genomes_valid() {
        let (mut g, config, mut inn, mut rng) = setup();
        for _ in 0..300 {
            mutate(&mut g, &config, &mut inn, &mut rng);
        }
        valid(&g);
        let enabled = g.connections.iter().filter(|c| c.enabled).count();
        toggle_mutate(&mut g, &mut rng, false);
        assert_eq!(
            g.connections.iter().filter(|c| c.enabled).count(),
            enabled - 1
        );
        toggle_mutate(&mut g, &mut rng, true);
        assert_eq!(g.connections.iter().filter(|c| c.enabled).count(), enabled);
        assert_ne!(g.mutation_rates, MutationRates::from_config(&config));
    }
}
