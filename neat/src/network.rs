//! A genome compiled for acting: nodes in a fixed topological order over flat edge arrays, so
//! one activation is a single pass with no allocation, plus the argmax that turns outputs
//! into one of the caller's discrete actions.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::error::NeatError;
use crate::genome::{Genome, NodeKind};

/// MarI/O's activation, `2 / (1 + exp(-4.9 x)) - 1`: a sigmoid stretched to (-1, 1) and 0 at
/// 0, so a node with no signal reads 0.
pub fn sigmoid(x: f32) -> f32 {
    2.0 / (1.0 + (-4.9 * x).exp()) - 1.0
}

/// The index of the largest value, ties to the lowest index; a NaN never beats a number.
/// `None` only for an empty slice.
pub fn argmax(values: &[f32]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (i, &v) in values.iter().enumerate() {
        match best {
            None => best = Some((i, v)),
            Some((_, b)) if v > b || (b.is_nan() && !v.is_nan()) => best = Some((i, v)),
            _ => {}
        }
    }
    best.map(|(i, _)| i)
}

/// One node's update: `values[node] = sigmoid(sum of values[edge_source[k]] * edge_weight[k]
/// for k in start..end)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Step {
    node: u32,
    start: u32,
    end: u32,
}

/// A feed-forward network compiled from a genome.
///
/// Order: Kahn's algorithm over the enabled links, always taking the ready node with the
/// lowest id, so equal genomes give equal networks. Only nodes with at least one enabled
/// incoming link are computed (MarI/O updates a neuron only when it has incoming links);
/// the rest read 0, which is also `sigmoid(0)`. Genomes are acyclic (link mutations refuse
/// cycles and [`Genome`] checks it), so every link reads a value of this step; should a cycle
/// ever reach here, its nodes are appended in id order and a link from a node not yet
/// computed reads that node's value from the previous activation.
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    num_inputs: usize,
    values: Vec<f32>,
    steps: Vec<Step>,
    edge_source: Vec<u32>,
    edge_weight: Vec<f32>,
    outputs: Vec<u32>,
    scratch: Vec<f32>,
}

impl Network {
    /// Compiles `genome`; weights are rounded to f32.
    pub fn from_genome(genome: &Genome) -> Network {
        let nodes = genome.nodes();
        let n = nodes.len();
        let mut incoming: Vec<Vec<(u32, f32)>> = vec![Vec::new(); n];
        let mut outgoing: Vec<Vec<usize>> = vec![Vec::new(); n];
        for c in genome.connections().iter().filter(|c| c.enabled) {
            if let (Some(a), Some(b)) =
                (genome.node_index(c.in_node), genome.node_index(c.out_node))
            {
                incoming[b].push((a as u32, c.weight as f32));
                outgoing[a].push(b);
            }
        }
        let mut indegree: Vec<usize> = incoming.iter().map(Vec::len).collect();
        let mut ready: BinaryHeap<Reverse<usize>> =
            (0..n).filter(|&v| indegree[v] == 0).map(Reverse).collect();
        let mut order = Vec::with_capacity(n);
        let mut placed = vec![false; n];
        while let Some(Reverse(v)) = ready.pop() {
            order.push(v);
            placed[v] = true;
            for &w in &outgoing[v] {
                indegree[w] -= 1;
                if indegree[w] == 0 {
                    ready.push(Reverse(w));
                }
            }
        }
        order.extend((0..n).filter(|&v| !placed[v]));
        let mut net = Network {
            num_inputs: genome.num_inputs(),
            values: vec![0.0; n],
            steps: Vec::new(),
            edge_source: Vec::new(),
            edge_weight: Vec::new(),
            outputs: Vec::new(),
            scratch: vec![0.0; genome.num_outputs()],
        };
        for v in order {
            if incoming[v].is_empty() || matches!(nodes[v].kind, NodeKind::Input | NodeKind::Bias) {
                continue;
            }
            let start = net.edge_source.len() as u32;
            for &(source, weight) in &incoming[v] {
                net.edge_source.push(source);
                net.edge_weight.push(weight);
            }
            net.steps.push(Step {
                node: v as u32,
                start,
                end: net.edge_source.len() as u32,
            });
        }
        net.outputs = (0..n)
            .filter(|&v| nodes[v].kind == NodeKind::Output)
            .map(|v| v as u32)
            .collect();
        net
    }

    /// Inputs the network expects (the bias not counted).
    pub fn num_inputs(&self) -> usize {
        self.num_inputs
    }

    /// Outputs it writes.
    pub fn num_outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Computed nodes and enabled links, a measure of the cost of one activation.
    pub fn size(&self) -> (usize, usize) {
        (self.steps.len(), self.edge_source.len())
    }

    /// One forward pass: `inputs` in, one value in (-1, 1) per output out (0 for an output
    /// with no enabled link). Allocation-free.
    pub fn activate(&mut self, inputs: &[f32], outputs: &mut [f32]) -> Result<(), NeatError> {
        self.check_lengths(inputs.len(), outputs.len())?;
        self.forward(inputs);
        for (out, &v) in outputs.iter_mut().zip(&self.outputs) {
            *out = self.values[v as usize];
        }
        Ok(())
    }

    /// One forward pass mapped to an action: the index of the largest output, ties to the
    /// lowest (see [`argmax`]). Allocation-free.
    pub fn activate_action(&mut self, inputs: &[f32]) -> Result<usize, NeatError> {
        self.check_lengths(inputs.len(), self.outputs.len())?;
        self.forward(inputs);
        for (out, &v) in self.scratch.iter_mut().zip(&self.outputs) {
            *out = self.values[v as usize];
        }
        Ok(argmax(&self.scratch).unwrap_or(0))
    }

    /// Forgets the previous activation (which only a cyclic genome could read).
    pub fn reset(&mut self) {
        self.values.fill(0.0);
    }

    fn check_lengths(&self, inputs: usize, outputs: usize) -> Result<(), NeatError> {
        if inputs != self.num_inputs {
            return Err(NeatError::Length {
                what: "inputs",
                expected: self.num_inputs,
                got: inputs,
            });
        }
        if outputs != self.outputs.len() {
            return Err(NeatError::Length {
                what: "outputs",
                expected: self.outputs.len(),
                got: outputs,
            });
        }
        Ok(())
    }

    fn forward(&mut self, inputs: &[f32]) {
        self.values[..self.num_inputs].copy_from_slice(inputs);
        self.values[self.num_inputs] = 1.0;
        for step in &self.steps {
            let (start, end) = (step.start as usize, step.end as usize);
            let mut sum = 0.0f32;
            for (&source, &weight) in self.edge_source[start..end]
                .iter()
                .zip(&self.edge_weight[start..end])
            {
                sum += self.values[source as usize] * weight;
            }
            self.values[step.node as usize] = sigmoid(sum);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigmoid_is_mario_s() {
        assert_eq!(sigmoid(0.0), 0.0);
        assert!((sigmoid(1.0) - (2.0 / (1.0 + (-4.9f32).exp()) - 1.0)).abs() < 1e-7);
        assert_eq!(sigmoid(-1000.0), -1.0);
        assert_eq!(sigmoid(1000.0), 1.0);
    }

    #[test]
    fn argmax_ties_to_the_lowest_index_and_skips_nan() {
        assert_eq!(argmax(&[]), None);
        assert_eq!(argmax(&[0.5, 0.9, 0.9, 0.1]), Some(1));
        assert_eq!(argmax(&[f32::NAN, -3.0, f32::NAN]), Some(1));
        assert_eq!(argmax(&[0.0; 14]), Some(0));
    }
}
