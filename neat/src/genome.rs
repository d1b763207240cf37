//! What a genome is and which genomes are valid: node genes, connection genes with their
//! innovation numbers, the genome's own mutation rates, and the checks every genome passes
//! (by construction in the pool, by [`Genome::from_parts`] or on deserialisation).
//!
//! Node ids are laid out the same way in every genome of a pool: inputs `0..num_inputs`,
//! the bias at `num_inputs`, outputs right after it, hidden nodes above (numbered by the pool,
//! so one id means the same node in every genome). MarI/O counts its bias as the last input;
//! here `num_inputs` excludes it, and the network feeds it 1.0 itself.

use serde::{Deserialize, Serialize};

use crate::config::NeatConfig;
use crate::error::NeatError;

/// A node's id; equal ids in two genomes of one pool are the same node.
pub type NodeId = u32;
/// A connection gene's historical marking, unique to one structural mutation.
pub type Innovation = u64;

/// The role of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NodeKind {
    /// Takes a value from the caller.
    Input,
    /// Always 1.0.
    Bias,
    /// Read by the caller after activation.
    Output,
    /// Added by node mutations.
    Hidden,
}

/// A node gene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeGene {
    /// The node's id.
    pub id: NodeId,
    /// Its role.
    pub kind: NodeKind,
}

/// A connection gene: a weighted link `in_node -> out_node`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConnectionGene {
    /// Historical marking, used to line genes up in crossover and distance.
    pub innovation: Innovation,
    /// Source node.
    pub in_node: NodeId,
    /// Target node (an output or a hidden node).
    pub out_node: NodeId,
    /// Link weight.
    pub weight: f64,
    /// Disabled genes stay in the genome (and count in crossover and distance) but carry no
    /// signal.
    pub enabled: bool,
}

/// A genome's own mutation chances; each drifts by `rate_decrease` or `rate_increase` at
/// every mutation of the genome, as MarI/O's `mutationRates`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MutationRates {
    /// Chance of a point mutation of all weights.
    pub connections: f64,
    /// Link-mutation chance (attempts above 1).
    pub link: f64,
    /// Bias-link chance.
    pub bias: f64,
    /// Node-mutation chance.
    pub node: f64,
    /// Enable-mutation chance.
    pub enable: f64,
    /// Disable-mutation chance.
    pub disable: f64,
    /// Perturbation step of point mutations.
    pub step: f64,
}

impl MutationRates {
    /// The config's initial chances.
    pub fn from_config(config: &NeatConfig) -> Self {
        MutationRates {
            connections: config.mutate_connections_chance,
            link: config.link_mutation_chance,
            bias: config.bias_mutation_chance,
            node: config.node_mutation_chance,
            enable: config.enable_mutation_chance,
            disable: config.disable_mutation_chance,
            step: config.step_size,
        }
    }

    pub(crate) fn all_mut(&mut self) -> [&mut f64; 7] {
        [
            &mut self.connections,
            &mut self.link,
            &mut self.bias,
            &mut self.node,
            &mut self.enable,
            &mut self.disable,
            &mut self.step,
        ]
    }

    fn check(&self) -> Result<(), String> {
        let named = [
            ("connections", self.connections),
            ("link", self.link),
            ("bias", self.bias),
            ("node", self.node),
            ("enable", self.enable),
            ("disable", self.disable),
            ("step", self.step),
        ];
        for (name, v) in named {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "mutation rate {name} is {v}, must be a finite number >= 0"
                ));
            }
        }
        Ok(())
    }
}

/// A genome: node genes sorted by id, connection genes sorted by innovation, and its rates.
///
/// Every `Genome` value is valid: the layout above, connections naming existing nodes and
/// ending on an output or hidden node, unique and ascending innovations, at most one gene per
/// `(in_node, out_node)`, finite weights, and no cycle through its connections (enabled or
/// not), so every genome compiles to a feed-forward [`crate::Network`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GenomeParts")]
pub struct Genome {
    pub(crate) nodes: Vec<NodeGene>,
    pub(crate) connections: Vec<ConnectionGene>,
    pub(crate) mutation_rates: MutationRates,
}

/// A genome as read, before its checks.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GenomeParts {
    nodes: Vec<NodeGene>,
    connections: Vec<ConnectionGene>,
    mutation_rates: MutationRates,
}

impl TryFrom<GenomeParts> for Genome {
    type Error = NeatError;
    fn try_from(p: GenomeParts) -> Result<Self, NeatError> {
        Genome::from_parts(p.nodes, p.connections, p.mutation_rates)
    }
}

impl Genome {
    /// A genome with the input, bias and output nodes and no connections (MarI/O's empty
    /// genome before its first mutation).
    pub fn new(
        num_inputs: usize,
        num_outputs: usize,
        mutation_rates: MutationRates,
    ) -> Result<Genome, NeatError> {
        check_shape(num_inputs, num_outputs)?;
        let mut nodes = Vec::with_capacity(num_inputs + 1 + num_outputs);
        let mut id = 0;
        for kind in [NodeKind::Input, NodeKind::Bias, NodeKind::Output] {
            let n = match kind {
                NodeKind::Input => num_inputs,
                NodeKind::Output => num_outputs,
                _ => 1,
            };
            for _ in 0..n {
                nodes.push(NodeGene { id, kind });
                id += 1;
            }
        }
        Genome::from_parts(nodes, Vec::new(), mutation_rates)
    }

    /// A genome from its genes, refused with the first broken invariant.
    pub fn from_parts(
        nodes: Vec<NodeGene>,
        connections: Vec<ConnectionGene>,
        mutation_rates: MutationRates,
    ) -> Result<Genome, NeatError> {
        let g = Genome {
            nodes,
            connections,
            mutation_rates,
        };
        g.check().map_err(NeatError::Genome)?;
        Ok(g)
    }

    /// Node genes, sorted by id.
    pub fn nodes(&self) -> &[NodeGene] {
        &self.nodes
    }

    /// Connection genes, sorted by innovation.
    pub fn connections(&self) -> &[ConnectionGene] {
        &self.connections
    }

    /// The genome's own mutation chances.
    pub fn mutation_rates(&self) -> &MutationRates {
        &self.mutation_rates
    }

    /// Input nodes, the bias not counted.
    pub fn num_inputs(&self) -> usize {
        self.nodes
            .iter()
            .take_while(|n| n.kind == NodeKind::Input)
            .count()
    }

    /// Output nodes.
    pub fn num_outputs(&self) -> usize {
        self.nodes
            .iter()
            .filter(|n| n.kind == NodeKind::Output)
            .count()
    }

    /// The genome as pretty JSON: nodes, connections (weights, enabled flags, innovation
    /// numbers) and mutation rates, what a MarI/O user reads in a saved pool.
    pub fn to_json(&self) -> Result<String, NeatError> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// A genome from [`Genome::to_json`]'s output, with every check.
    pub fn from_json(json: &str) -> Result<Genome, NeatError> {
        Ok(serde_json::from_str(json)?)
    }

    /// Index of node `id` in `nodes`.
    pub(crate) fn node_index(&self, id: NodeId) -> Option<usize> {
        self.nodes.binary_search_by_key(&id, |n| n.id).ok()
    }

    pub(crate) fn has_link(&self, in_node: NodeId, out_node: NodeId) -> bool {
        self.connections
            .iter()
            .any(|c| c.in_node == in_node && c.out_node == out_node)
    }

    /// Inserts keeping innovations ascending; the caller guarantees the innovation is new.
    pub(crate) fn insert_connection(&mut self, gene: ConnectionGene) {
        let at = self
            .connections
            .partition_point(|c| c.innovation < gene.innovation);
        self.connections.insert(at, gene);
    }

    pub(crate) fn insert_hidden(&mut self, id: NodeId) {
        let at = self.nodes.partition_point(|n| n.id < id);
        self.nodes.insert(
            at,
            NodeGene {
                id,
                kind: NodeKind::Hidden,
            },
        );
    }

    /// Whether adding `in_node -> out_node` would close a cycle: it would when `out_node`
    /// already reaches `in_node` (or they are one node).
    pub(crate) fn would_cycle(&self, in_node: NodeId, out_node: NodeId) -> bool {
        if in_node == out_node {
            return true;
        }
        let (Some(from), Some(target)) = (self.node_index(out_node), self.node_index(in_node))
        else {
            return true;
        };
        let adjacency = self.adjacency();
        let mut seen = vec![false; self.nodes.len()];
        let mut stack = vec![from];
        seen[from] = true;
        while let Some(v) = stack.pop() {
            if v == target {
                return true;
            }
            for &w in &adjacency[v] {
                if !seen[w] {
                    seen[w] = true;
                    stack.push(w);
                }
            }
        }
        false
    }

    /// Outgoing neighbours by node index, over all connections; assumes they name nodes.
    fn adjacency(&self) -> Vec<Vec<usize>> {
        let mut adjacency = vec![Vec::new(); self.nodes.len()];
        for c in &self.connections {
            if let (Some(a), Some(b)) = (self.node_index(c.in_node), self.node_index(c.out_node)) {
                adjacency[a].push(b);
            }
        }
        adjacency
    }

    fn check(&self) -> Result<(), String> {
        self.check_nodes()?;
        self.check_connections()?;
        self.check_acyclic()?;
        self.mutation_rates.check()
    }

    fn check_nodes(&self) -> Result<(), String> {
        let num_inputs = self.num_inputs();
        if num_inputs == 0 {
            return Err("it has no input node; node 0 must be an input".into());
        }
        // Rank of each kind in the fixed layout; a kind may not follow a later one.
        let rank = |k: NodeKind| match k {
            NodeKind::Input => 0,
            NodeKind::Bias => 1,
            NodeKind::Output => 2,
            NodeKind::Hidden => 3,
        };
        let mut biases = 0;
        let mut outputs = 0;
        for (i, n) in self.nodes.iter().enumerate() {
            if n.kind != NodeKind::Hidden && n.id as usize != i {
                return Err(format!(
                    "{:?} node has id {}, expected {i}: inputs, the bias and outputs are numbered 0, 1, 2, ... in that order",
                    n.kind, n.id
                )
                .to_lowercase());
            }
            if let Some(prev) = i.checked_sub(1).map(|p| self.nodes[p]) {
                if n.id <= prev.id {
                    return Err(format!(
                        "node ids are not strictly ascending ({} after {}); sort nodes by id and drop duplicates",
                        n.id, prev.id
                    ));
                }
                if rank(n.kind) < rank(prev.kind) {
                    return Err(format!(
                        "node {} ({:?}) comes after node {} ({:?}); the order is inputs, bias, outputs, hidden",
                        n.id, n.kind, prev.id, prev.kind
                    )
                    .to_lowercase());
                }
            }
            biases += usize::from(n.kind == NodeKind::Bias);
            outputs += usize::from(n.kind == NodeKind::Output);
        }
        if biases != 1 {
            return Err(format!(
                "it has {biases} bias nodes, must have exactly one (id {num_inputs})"
            ));
        }
        if outputs == 0 {
            return Err("it has no output node; add at least one after the bias".into());
        }
        Ok(())
    }

    fn check_connections(&self) -> Result<(), String> {
        let mut links = Vec::with_capacity(self.connections.len());
        for (i, c) in self.connections.iter().enumerate() {
            let innovation = c.innovation;
            if i > 0 && innovation <= self.connections[i - 1].innovation {
                return Err(format!(
                    "connection innovations are not strictly ascending ({innovation} after {}); sort connections by innovation and drop duplicates",
                    self.connections[i - 1].innovation
                ));
            }
            for (end, id) in [("in_node", c.in_node), ("out_node", c.out_node)] {
                if self.node_index(id).is_none() {
                    return Err(format!(
                        "connection {innovation} has {end} {id}, which names no node of the genome; add node {id} or drop the connection"
                    ));
                }
            }
            let target = self.nodes[self.node_index(c.out_node).unwrap_or(0)].kind;
            if matches!(target, NodeKind::Input | NodeKind::Bias) {
                return Err(format!(
                    "connection {innovation} ends on node {} which is an input or the bias; links end on outputs or hidden nodes",
                    c.out_node
                ));
            }
            if !c.weight.is_finite() {
                return Err(format!(
                    "connection {innovation} has weight {}, must be finite",
                    c.weight
                ));
            }
            links.push((c.in_node, c.out_node, innovation));
        }
        links.sort_unstable();
        for w in links.windows(2) {
            if w[0].0 == w[1].0 && w[0].1 == w[1].1 {
                return Err(format!(
                    "connections {} and {} both link {} -> {}; keep one gene per link",
                    w[0].2, w[1].2, w[0].0, w[0].1
                ));
            }
        }
        Ok(())
    }

    /// Kahn's algorithm over all connections; whatever it cannot order lies on a cycle.
    fn check_acyclic(&self) -> Result<(), String> {
        let adjacency = self.adjacency();
        let mut indegree = vec![0usize; self.nodes.len()];
        for outs in &adjacency {
            for &w in outs {
                indegree[w] += 1;
            }
        }
        let mut ready: Vec<usize> = (0..self.nodes.len())
            .filter(|&v| indegree[v] == 0)
            .collect();
        let mut ordered = 0;
        while let Some(v) = ready.pop() {
            ordered += 1;
            for &w in &adjacency[v] {
                indegree[w] -= 1;
                if indegree[w] == 0 {
                    ready.push(w);
                }
            }
        }
        if ordered == self.nodes.len() {
            return Ok(());
        }
        let on_cycle = (0..self.nodes.len())
            .find(|&v| indegree[v] > 0)
            .map_or(0, |v| self.nodes[v].id);
        Err(format!(
            "its connections form a cycle through node {on_cycle}; genomes are feed-forward, drop a link of the cycle"
        ))
    }
}

/// Refuses a network shape the pool cannot build.
pub(crate) fn check_shape(num_inputs: usize, num_outputs: usize) -> Result<(), NeatError> {
    if num_inputs == 0 {
        return Err(NeatError::Shape {
            what: "num_inputs",
            value: 0,
            fix: "must be at least 1 (the bias is added on top)".into(),
        });
    }
    if num_outputs == 0 {
        return Err(NeatError::Shape {
            what: "num_outputs",
            value: 0,
            fix: "must be at least 1".into(),
        });
    }
    let total = num_inputs.saturating_add(num_outputs).saturating_add(1);
    if total > u32::MAX as usize / 2 {
        return Err(NeatError::Shape {
            what: "num_inputs + num_outputs",
            value: total - 1,
            fix: format!("must be below {}", u32::MAX / 2),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rates() -> MutationRates {
        MutationRates::from_config(&NeatConfig::default())
    }

    fn gene(innovation: u64, in_node: u32, out_node: u32) -> ConnectionGene {
        ConnectionGene {
            innovation,
            in_node,
            out_node,
            weight: 0.5,
            enabled: true,
        }
    }

    fn with_hidden(hidden: &[u32], connections: Vec<ConnectionGene>) -> Result<Genome, NeatError> {
        let mut nodes = Genome::new(2, 1, rates()).unwrap().nodes;
        nodes.extend(hidden.iter().map(|&id| NodeGene {
            id,
            kind: NodeKind::Hidden,
        }));
        Genome::from_parts(nodes, connections, rates())
    }

    #[test]
    fn new_lays_out_inputs_bias_outputs() {
        let g = Genome::new(3, 2, rates()).unwrap();
        let kinds: Vec<_> = g.nodes().iter().map(|n| (n.id, n.kind)).collect();
        assert_eq!(kinds[3], (3, NodeKind::Bias));
        assert_eq!(kinds[5], (5, NodeKind::Output));
        assert_eq!((g.num_inputs(), g.num_outputs()), (3, 2));
        assert!(Genome::new(0, 1, rates()).is_err());
        assert!(Genome::new(1, 0, rates()).is_err());
    }

    #[test]
    fn broken_genomes_are_refused_saying_why() {
        let err = |r: Result<Genome, NeatError>| r.unwrap_err().to_string();
        let m = err(with_hidden(&[], vec![gene(1, 0, 9)]));
        assert!(m.contains("out_node 9, which names no node"), "{m}");
        let m = err(with_hidden(&[], vec![gene(1, 3, 0)]));
        assert!(m.contains("ends on node 0 which is an input"), "{m}");
        let m = err(with_hidden(&[], vec![gene(2, 0, 3), gene(1, 1, 3)]));
        assert!(m.contains("not strictly ascending"), "{m}");
        let m = err(with_hidden(&[], vec![gene(1, 0, 3), gene(2, 0, 3)]));
        assert!(m.contains("both link 0 -> 3"), "{m}");
        let m = err(with_hidden(&[7, 8], vec![gene(1, 7, 8), gene(2, 8, 7)]));
        assert!(m.contains("cycle"), "{m}");
        let m = err(with_hidden(&[7], vec![gene(1, 7, 7)]));
        assert!(m.contains("cycle through node 7"), "{m}");
        let mut bad = gene(1, 0, 3);
        bad.weight = f64::NAN;
        assert!(err(with_hidden(&[], vec![bad])).contains("weight NaN"));
        let mut r = rates();
        r.link = -1.0;
        let g = Genome::new(2, 1, rates()).unwrap();
        let m = err(Genome::from_parts(g.nodes.clone(), vec![], r));
        assert!(m.contains("mutation rate link is -1"), "{m}");
        let mut nodes = g.nodes.clone();
        nodes.swap(2, 3);
        assert!(err(Genome::from_parts(nodes, vec![], rates())).contains("expected 2"));
    }

    #[test]
    fn json_round_trips_and_is_checked_on_read() {
        let g = with_hidden(&[9], vec![gene(1, 0, 9), gene(4, 9, 3)]).unwrap();
        let json = g.to_json().unwrap();
        assert!(json.contains("\"innovation\": 4") && json.contains("\"hidden\""));
        assert_eq!(Genome::from_json(&json).unwrap(), g);
        let broken = json.replace("\"out_node\": 9", "\"out_node\": 11");
        let m = Genome::from_json(&broken).unwrap_err().to_string();
        assert!(m.contains("names no node"), "{m}");
    }

    #[test]
    fn cycle_detection_follows_existing_links() {
        let g = with_hidden(&[7, 8], vec![gene(1, 0, 7), gene(2, 7, 8), gene(3, 8, 3)]).unwrap();
        assert!(g.would_cycle(8, 7));
        assert!(g.would_cycle(3, 7));
        assert!(g.would_cycle(7, 7));
        assert!(!g.would_cycle(7, 3));
        assert!(!g.would_cycle(1, 8));
    }
}
