//! Where everything of a network drawing goes ([`Layout`]), worked out from the
//! [`NetworkSpec`] alone before anything is drawn: the spec's checks (grid, input values,
//! hidden ids, link ends), the input grid and the bias box on the left, the labelled output
//! column on the right, the hidden nodes in columns by their depth ([`depths`]) between them,
//! and the links to draw, weakest first. It owns the sizes and spacings of the drawing (the
//! layout constants) and the measuring of text in the embedded font ([`text_width`]).

use std::collections::{BTreeMap, BTreeSet};

use super::{NetworkError, NetworkSpec};
use crate::{HEIGHT, WIDTH, font};

/// Cells smaller than this, in pixels, are refused: they would not show their shade.
pub(super) const MIN_CELL: f64 = 2.0;
/// Largest input cell, so that a few inputs do not fill the left of the drawing.
const MAX_CELL: f64 = 24.0;
const MARGIN: f64 = 16.0;
/// Width the input grid may take.
const INPUT_WIDTH: f64 = 336.0;
/// Space between the title and the body, and under the body for the key of the colours.
pub(super) const BODY_TOP: f64 = 56.0;
pub(super) const BODY_BOTTOM: f64 = HEIGHT as f64 - 40.0;
/// Room under the grid for the bias box.
const BIAS_GAP: f64 = 10.0;
const BIAS_ROOM: f64 = 28.0;
/// Room between the grid, the hidden columns and the outputs.
const GAP: f64 = 40.0;
/// Output labels longer than this run off the right edge rather than squeeze the drawing.
const MAX_LABEL_WIDTH: f64 = 260.0;
/// Largest spacing of the outputs and of the nodes in a hidden column, so that a few nodes
/// stay together in the middle.
const MAX_OUTPUT_STEP: f64 = 28.0;
const MAX_HIDDEN_STEP: f64 = 60.0;

/// A node of the network, by its role; the index counts within its role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Node {
    Input(usize),
    Bias,
    Output(usize),
    Hidden(usize),
}

/// Where everything goes, in pixels of the drawing.
#[derive(Debug)]
pub(super) struct Layout {
    /// Top left of the first input cell.
    pub(super) grid: (f64, f64),
    pub(super) rows: usize,
    pub(super) cols: usize,
    pub(super) cell: f64,
    /// Top left of the bias box, and its side.
    pub(super) bias: (f64, f64),
    pub(super) bias_side: f64,
    /// Centre of each output box, and their side.
    pub(super) outputs: Vec<(f64, f64)>,
    pub(super) output_side: f64,
    pub(super) label_size: u32,
    /// Centre of each hidden node, in the order of their ids.
    pub(super) hidden: Vec<(f64, f64)>,
    /// The drawn links, weakest first so that the strong ones lie on top: (from, to, weight).
    pub(super) edges: Vec<(Node, Node, f64)>,
    /// The largest finite |weight|, that the others are shown against.
    pub(super) max_weight: f64,
    /// Left end of the hidden columns, where the key of the colours starts.
    pub(super) middle: f64,
}

impl Layout {
    pub(super) fn new(spec: &NetworkSpec) -> Result<Layout, NetworkError> {
        let (rows, cols, cell) = input_grid(spec)?;
        let left = Left::place(rows, cols, cell);
        let right = Right::place(&spec.output_labels);
        let hidden_ids = hidden_ids(spec)?;
        let edges = links(spec, &hidden_ids)?;
        let max_weight = edges
            .iter()
            .map(|e| e.2.abs())
            .filter(|w| w.is_finite())
            .fold(0.0, f64::max);

        let mut layout = Layout {
            grid: left.grid,
            rows,
            cols,
            cell,
            bias: left.bias,
            bias_side: left.bias_side,
            outputs: right.outputs,
            output_side: right.side,
            label_size: right.label_size,
            hidden: vec![(0.0, 0.0); hidden_ids.len()],
            edges,
            max_weight,
            middle: left.end + GAP,
        };
        let right_end = right.x - right.side / 2.0 - GAP;
        layout.place_hidden(left.end + GAP, right_end);
        Ok(layout)
    }

    /// Puts the hidden nodes in columns by depth between `x0` and `x1`.
    fn place_hidden(&mut self, x0: f64, x1: f64) {
        let n = self.hidden.len();
        if n == 0 {
            return;
        }
        let mut feeds: Vec<Vec<Node>> = vec![Vec::new(); n];
        let mut next: Vec<Vec<usize>> = vec![Vec::new(); n];
        for &(a, b, _) in &self.edges {
            if let Node::Hidden(h) = b {
                feeds[h].push(a);
                if let Node::Hidden(g) = a {
                    next[g].push(h);
                }
            }
        }
        let depth = depths(&next);
        let deepest = depth.iter().copied().max().unwrap_or(1);
        let mut by_depth: Vec<Vec<usize>> = vec![Vec::new(); deepest];
        for (h, &d) in depth.iter().enumerate() {
            by_depth[d - 1].push(h);
        }
        let centre = (BODY_TOP + BODY_BOTTOM) / 2.0;
        for (d, column) in by_depth.iter().enumerate() {
            let x = x0 + (x1 - x0) * (d as f64 + 0.5) / deepest as f64;
            // The mean height of what feeds each node; only shallower nodes have their place.
            let mut key: Vec<(f64, usize)> = column
                .iter()
                .map(|&h| {
                    let ys: Vec<f64> = feeds[h]
                        .iter()
                        .filter(|&&a| match a {
                            Node::Hidden(g) => depth[g] <= d,
                            Node::Output(_) => false,
                            Node::Input(_) | Node::Bias => true,
                        })
                        .map(|&a| self.anchor(a).1)
                        .collect();
                    let mean = if ys.is_empty() {
                        centre
                    } else {
                        ys.iter().sum::<f64>() / ys.len() as f64
                    };
                    (mean, h)
                })
                .collect();
            key.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)));
            let m = key.len();
            let step = ((BODY_BOTTOM - BODY_TOP) / m as f64).min(MAX_HIDDEN_STEP);
            for (k, &(_, h)) in key.iter().enumerate() {
                self.hidden[h] = (x, spread(k, m, step));
            }
        }
    }

    /// Top left of input `i`'s cell.
    pub(super) fn input_cell(&self, i: usize) -> (f64, f64) {
        let (r, c) = (i / self.cols.max(1), i % self.cols.max(1));
        (
            self.grid.0 + c as f64 * self.cell,
            self.grid.1 + r as f64 * self.cell,
        )
    }

    /// Where the links of `node` end.
    pub(super) fn anchor(&self, node: Node) -> (f64, f64) {
        match node {
            Node::Input(i) => {
                let (x, y) = self.input_cell(i);
                (x + self.cell / 2.0, y + self.cell / 2.0)
            }
            Node::Bias => (
                self.bias.0 + self.bias_side / 2.0,
                self.bias.1 + self.bias_side / 2.0,
            ),
            Node::Output(k) => self.outputs[k],
            Node::Hidden(h) => self.hidden[h],
        }
    }
}

/// The shape of the input grid, rows by columns, and the side of its cells, once the grid and
/// the input values are checked against the inputs and the cells to be big enough to see.
fn input_grid(spec: &NetworkSpec) -> Result<(usize, usize, f64), NetworkError> {
    let inputs = spec.num_inputs;
    let (rows, cols) = match spec.grid {
        Some((rows, cols)) => {
            if rows.checked_mul(cols) != Some(inputs) {
                return Err(NetworkError::Grid { rows, cols, inputs });
            }
            (rows, cols)
        }
        None => (inputs, 1),
    };
    let grid_height = BODY_BOTTOM - BODY_TOP - BIAS_ROOM;
    let cell = (INPUT_WIDTH / cols.max(1) as f64)
        .min(grid_height / rows.max(1) as f64)
        .min(MAX_CELL);
    if inputs > 0 && cell < MIN_CELL {
        return Err(NetworkError::TooManyInputs { inputs, rows, cols });
    }
    if let Some(v) = &spec.input_values
        && v.len() != inputs
    {
        return Err(NetworkError::InputValues {
            got: v.len(),
            inputs,
        });
    }
    Ok((rows, cols, cell))
}

/// The left of the drawing: the input grid and the bias box under it.
struct Left {
    /// Top left of the first input cell.
    grid: (f64, f64),
    /// Top left of the bias box, and its side.
    bias: (f64, f64),
    bias_side: f64,
    /// Right end of the grid and the bias box, where the hidden columns may start.
    end: f64,
}

impl Left {
    /// The grid and the bias under it, centred in the height of the body.
    fn place(rows: usize, cols: usize, cell: f64) -> Left {
        let bias_side = cell.clamp(8.0, 16.0);
        let grid_h = rows as f64 * cell;
        let top = BODY_TOP + (BODY_BOTTOM - BODY_TOP - (grid_h + BIAS_GAP + bias_side)) / 2.0;
        let grid = (MARGIN, top);
        let grid_right = MARGIN + cols as f64 * cell;
        // Under the right end of the grid, labelled on its left, so that its links leave it
        // without crossing its label.
        let bias_x = (grid_right - bias_side).max(MARGIN + text_width("bias", 14) + 4.0);
        let bias = (bias_x, top + grid_h + BIAS_GAP);
        Left {
            grid,
            bias,
            bias_side,
            end: grid_right.max(bias_x + bias_side),
        }
    }
}

/// The right of the drawing: the column of labelled output boxes.
struct Right {
    /// Centre of each output box, and their side.
    outputs: Vec<(f64, f64)>,
    side: f64,
    label_size: u32,
    /// The column's x, the centre of its boxes.
    x: f64,
}

impl Right {
    /// The output column, as far right as its longest label allows.
    fn place(labels: &[String]) -> Right {
        let n_out = labels.len();
        let out_step = ((BODY_BOTTOM - BODY_TOP) / n_out.max(1) as f64).min(MAX_OUTPUT_STEP);
        let label_size = (out_step * 0.75).clamp(6.0, 14.0) as u32;
        let side = (out_step * 0.6).clamp(3.0, 12.0);
        let label_width = labels
            .iter()
            .map(|l| text_width(l, label_size))
            .fold(0.0, f64::max)
            .min(MAX_LABEL_WIDTH);
        let x = WIDTH as f64 - MARGIN - label_width - 6.0 - side / 2.0;
        let outputs = (0..n_out)
            .map(|k| (x, spread(k, n_out, out_step)))
            .collect();
        Right {
            outputs,
            side,
            label_size,
            x,
        }
    }
}

/// The id of the first hidden node: the one after the last output.
fn first_hidden(spec: &NetworkSpec) -> usize {
    spec.num_inputs + 1 + spec.output_labels.len()
}

/// The hidden ids, ascending and without repeats, each checked to lie above the outputs.
fn hidden_ids(spec: &NetworkSpec) -> Result<Vec<u32>, NetworkError> {
    let first_hidden = first_hidden(spec);
    let hidden_ids: Vec<u32> = spec
        .hidden
        .iter()
        .copied()
        .collect::<BTreeSet<u32>>()
        .into_iter()
        .collect();
    if let Some(&id) = hidden_ids.iter().find(|&&id| (id as usize) < first_hidden) {
        return Err(NetworkError::HiddenId {
            id,
            first: first_hidden,
        });
    }
    Ok(hidden_ids)
}

/// The links to draw, weakest first, between the nodes they name (hidden ones by their place
/// in `hidden_ids`); every link is checked to name known nodes, and those with a NaN weight
/// are then left out.
fn links(spec: &NetworkSpec, hidden_ids: &[u32]) -> Result<Vec<(Node, Node, f64)>, NetworkError> {
    let inputs = spec.num_inputs;
    let n_out = spec.output_labels.len();
    let first_hidden = first_hidden(spec);
    let hidden_index: BTreeMap<u32, usize> = hidden_ids
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i))
        .collect();
    let node = |id: u32| -> Option<Node> {
        let i = id as usize;
        if i < inputs {
            Some(Node::Input(i))
        } else if i == inputs {
            Some(Node::Bias)
        } else if i < first_hidden {
            Some(Node::Output(i - inputs - 1))
        } else {
            hidden_index.get(&id).map(|&h| Node::Hidden(h))
        }
    };
    let mut edges = Vec::with_capacity(spec.edges.len());
    for &(from, to, weight) in &spec.edges {
        let unknown = |node| NetworkError::UnknownNode {
            from,
            to,
            node,
            inputs,
            outputs: n_out,
        };
        let a = node(from).ok_or_else(|| unknown(from))?;
        let b = node(to).ok_or_else(|| unknown(to))?;
        if !weight.is_nan() {
            edges.push((a, b, weight));
        }
    }
    edges.sort_by(|x, y| x.2.abs().total_cmp(&y.2.abs()));
    Ok(edges)
}

/// The depth of each hidden node given the hidden nodes each feeds (`next`): 1 for a node that
/// no hidden node feeds, else one more than the deepest that does. Links that close a cycle
/// (back links of a depth-first search from the lowest index up) do not count, so recurrent
/// networks get depths too.
fn depths(next: &[Vec<usize>]) -> Vec<usize> {
    let n = next.len();
    // Reverse post-order of an iterative depth-first search (a deep chain of hidden nodes
    // would overflow the stack of a recursive one): every link that does not close a cycle
    // goes forward in it.
    let mut seen = vec![false; n];
    let mut order = Vec::with_capacity(n);
    let mut stack: Vec<(usize, usize)> = Vec::new();
    for root in 0..n {
        if seen[root] {
            continue;
        }
        seen[root] = true;
        stack.push((root, 0));
        while let Some(top) = stack.last_mut() {
            let (v, i) = *top;
            if let Some(&w) = next[v].get(i) {
                top.1 += 1;
                if !seen[w] {
                    seen[w] = true;
                    stack.push((w, 0));
                }
            } else {
                order.push(v);
                stack.pop();
            }
        }
    }
    order.reverse();
    let mut rank = vec![0; n];
    for (r, &v) in order.iter().enumerate() {
        rank[v] = r;
    }
    let mut depth = vec![1; n];
    for &v in &order {
        for &w in &next[v] {
            if rank[w] > rank[v] {
                depth[w] = depth[w].max(depth[v] + 1);
            }
        }
    }
    depth
}

/// Height of the `k`-th of `n` nodes `step` apart, centred in the body.
fn spread(k: usize, n: usize, step: f64) -> f64 {
    (BODY_TOP + BODY_BOTTOM) / 2.0 + (k as f64 - (n as f64 - 1.0) / 2.0) * step
}

/// Width of `text` in the embedded font at `size`; a rough guess where the font cannot tell.
pub(super) fn text_width(text: &str, size: u32) -> f64 {
    match font(size).font.box_size(text) {
        Ok((w, _)) => f64::from(w),
        Err(_) => text.chars().count() as f64 * f64::from(size) * 0.6,
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{ACTIONS, tiles};
    use super::*;

    #[test]
    fn hidden_nodes_go_right_with_their_depth() {
        let mut spec = tiles();
        let h = 209 + ACTIONS.len() as u32;
        spec.hidden = vec![h, h + 1, h + 2];
        // 0 -> h -> h+1 -> h+2 -> output, with h+2 -> h closing a cycle.
        spec.edges = vec![
            (0, h, 1.0),
            (h, h + 1, 1.0),
            (h + 1, h + 2, 1.0),
            (h + 2, h, 1.0),
            (h + 2, 209, 1.0),
        ];
        let l = Layout::new(&spec).unwrap();
        let xs: Vec<f64> = l.hidden.iter().map(|p| p.0).collect();
        assert!(xs[0] < xs[1] && xs[1] < xs[2], "{xs:?}");
        assert!(l.grid.0 + 16.0 * l.cell < xs[0] && xs[2] < l.outputs[0].0);
    }

    #[test]
    fn depth_is_the_longest_chain_without_cycles() {
        // A chain, a diamond with a shortcut, a cycle and a self link.
        assert_eq!(depths(&[vec![1], vec![2], vec![]]), vec![1, 2, 3]);
        assert_eq!(
            depths(&[vec![1, 2, 3], vec![3], vec![1], vec![]]),
            vec![1, 3, 2, 4]
        );
        assert_eq!(depths(&[vec![1], vec![0]]), vec![1, 2]);
        assert_eq!(depths(&[vec![0]]), vec![1]);
        assert!(depths(&[]).is_empty());
        // A chain longer than a recursive search could follow.
        let n = 200_000;
        let chain: Vec<Vec<usize>> = (0..n)
            .map(|i| if i + 1 < n { vec![i + 1] } else { vec![] })
            .collect();
        assert_eq!(depths(&chain)[n - 1], n);
    }
}
