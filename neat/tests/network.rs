//! A hand-built genome gives hand-computed outputs: topological order regardless of node
//! ids, disabled links ignored, unlinked outputs at 0, the bias at 1.

use warpzone_neat::{
    ConnectionGene, Genome, MutationRates, NeatConfig, NeatError, Network, NodeGene, NodeKind,
};

fn link(
    innovation: u64,
    in_node: u32,
    out_node: u32,
    weight: f64,
    enabled: bool,
) -> ConnectionGene {
    ConnectionGene {
        innovation,
        in_node,
        out_node,
        weight,
        enabled,
    }
}

/// Inputs 0 and 1, bias 2, outputs 3 and 4, hidden 5 and 7 where 7 feeds 5 (so id order is
/// not evaluation order).
fn genome() -> Genome {
    let rates = MutationRates::from_config(&NeatConfig::default());
    let mut nodes = Genome::new(2, 2, rates).unwrap().nodes().to_vec();
    for id in [5, 7] {
        nodes.push(NodeGene {
            id,
            kind: NodeKind::Hidden,
        });
    }
    let connections = vec![
        link(0, 0, 7, 0.5, true),
        link(1, 1, 7, -1.0, true),
        link(2, 7, 5, 2.0, true),
        link(3, 2, 5, 0.25, true),
        link(4, 5, 3, 1.5, true),
        link(5, 0, 3, -0.5, false),
        link(6, 7, 3, 0.3, true),
    ];
    Genome::from_parts(nodes, connections, rates).unwrap()
}

fn s(x: f64) -> f64 {
    2.0 / (1.0 + (-4.9 * x).exp()) - 1.0
}

#[test]
fn outputs_match_a_hand_computation() {
    let mut net = Network::from_genome(&genome());
    assert_eq!((net.num_inputs(), net.num_outputs()), (2, 2));
    assert_eq!(
        net.size(),
        (3, 6),
        "hidden 7, hidden 5 and output 3; six enabled links"
    );
    for (a, b) in [(0.2f32, 0.7f32), (1.0, 0.0), (-0.3, 0.9)] {
        let (x, y) = (f64::from(a), f64::from(b));
        let h7 = s(0.5 * x - y);
        let h5 = s(2.0 * h7 + 0.25);
        let o3 = s(1.5 * h5 + 0.3 * h7);
        let mut out = [9.0f32; 2];
        net.activate(&[a, b], &mut out).unwrap();
        assert!((f64::from(out[0]) - o3).abs() < 1e-5, "{} vs {o3}", out[0]);
        assert_eq!(out[1], 0.0, "an output without links reads 0");
        let expected_action = if out[0] > 0.0 { 0 } else { 1 };
        assert_eq!(net.activate_action(&[a, b]).unwrap(), expected_action);
        let mut again = [0.0f32; 2];
        net.activate(&[a, b], &mut again).unwrap();
        assert_eq!(out, again, "no state carries between activations");
    }
}

#[test]
fn wrong_slice_lengths_are_refused() {
    let mut net = Network::from_genome(&genome());
    let mut out = [0.0f32; 2];
    let e = net.activate(&[1.0], &mut out).unwrap_err();
    assert!(matches!(
        e,
        NeatError::Length {
            what: "inputs",
            expected: 2,
            got: 1
        }
    ));
    let m = net
        .activate(&[1.0, 2.0], &mut [0.0; 3])
        .unwrap_err()
        .to_string();
    assert_eq!(
        m,
        "network outputs slice has 3 values, expected 2; size it to the network"
    );
    assert!(net.activate_action(&[]).is_err());
}

#[test]
fn an_empty_genome_outputs_zero_and_picks_the_first_action() {
    let g = Genome::new(3, 14, MutationRates::from_config(&NeatConfig::default())).unwrap();
    let mut net = Network::from_genome(&g);
    let mut out = [1.0f32; 14];
    net.activate(&[1.0, 2.0, 3.0], &mut out).unwrap();
    assert_eq!(out, [0.0; 14]);
    assert_eq!(net.activate_action(&[1.0, 2.0, 3.0]).unwrap(), 0);
}
