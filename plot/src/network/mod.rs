//! The drawing of one NEAT network as MarI/O shows it ([`network_chart`]): the inputs as a
//! grid of cells on the left (shaded by their values when given), the bias in its own box
//! under them, the outputs as a labelled column on the right, the hidden nodes in columns
//! between by their depth, and every enabled link as a line coloured by the sign of its
//! weight, stronger for larger weights.
//!
//! The network comes as plain ids and links ([`NetworkSpec`]) so that this crate does not
//! depend on the NEAT crate; the layout is a pure function of the spec, so the same genome
//! always gives the same picture.
//!
//! This module owns the public side: the spec, its errors and [`network_chart`], and the
//! drawing of a laid-out network (cells, bias, hidden nodes, outputs, links and the key of the
//! colours). Where each of them goes is worked out in [`layout`].

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{DrawResult, Figure, HEIGHT, PlotError, Rendered, WIDTH, font, register_font, render};

mod layout;
use layout::{Layout, MIN_CELL, text_width};

/// A network to draw, in the numbering of NEAT genomes: inputs first, then the bias, then the
/// outputs, then the hidden nodes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NetworkSpec {
    /// Inputs, not counting the bias. Node ids 0..num_inputs are the inputs, num_inputs is the
    /// bias, num_inputs+1 .. num_inputs+1+outputs.len() are the outputs, anything above is
    /// hidden.
    pub num_inputs: usize,
    /// Lay the inputs out as a rows x cols grid (the tiles observation is 13 x 16,
    /// row-major), else one column.
    pub grid: Option<(usize, usize)>,
    /// Optional input values in [-1, 1] (one per input) to shade the grid cells, like MarI/O's
    /// overlay; values outside are clamped and NaN counts as 0.
    pub input_values: Option<Vec<f32>>,
    /// One label per output (action names such as "right+A").
    pub output_labels: Vec<String>,
    /// Hidden node ids; repeats are drawn once.
    pub hidden: Vec<u32>,
    /// Enabled links (from, to, weight); links with a NaN weight are checked but not drawn.
    pub edges: Vec<(u32, u32, f64)>,
}

/// Why a [`NetworkSpec`] cannot be drawn.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NetworkError {
    /// The grid does not have one cell per input.
    #[error(
        "an input grid of {rows} x {cols} does not hold the {inputs} inputs one per cell; pass a \
         grid whose rows * cols is NetworkSpec::num_inputs, or none for one column"
    )]
    Grid {
        rows: usize,
        cols: usize,
        inputs: usize,
    },
    /// The inputs' cells would be too small to see.
    #[error(
        "{inputs} inputs as {rows} x {cols} cells do not fit the drawing (cells under \
         {MIN_CELL} px); lay them out in a squarer NetworkSpec::grid"
    )]
    TooManyInputs {
        inputs: usize,
        rows: usize,
        cols: usize,
    },
    /// `input_values` does not have one value per input.
    #[error("{got} input values for {inputs} inputs; pass one value per input, or none")]
    InputValues { got: usize, inputs: usize },
    /// A hidden id is taken by an input, the bias or an output.
    #[error(
        "hidden node {id} has the id of an input, the bias or an output (ids below {first}); \
         number the hidden nodes from {first}"
    )]
    HiddenId { id: u32, first: usize },
    /// A link names a node that is neither an input, the bias, an output nor a listed hidden
    /// node.
    #[error(
        "link {from} -> {to} names node {node}, which is none of the {inputs} inputs, the bias, \
         the {outputs} outputs nor a listed hidden node; add it to NetworkSpec::hidden or drop \
         the link"
    )]
    UnknownNode {
        from: u32,
        to: u32,
        node: u32,
        inputs: usize,
        outputs: usize,
    },
}

/// Draws `spec` under `title`, in the chart size of the crate ([`WIDTH`] x [`HEIGHT`]).
///
/// Hidden nodes sit in columns by their depth: the longest chain of links that leads to them
/// from the inputs and the bias (links that close a cycle are left out of the count), and in
/// each column in the order of the mean height of what feeds them, so that few lines cross.
/// Positive weights are green, negative ones red, each more opaque and wider the larger its
/// magnitude against the largest in the network.
pub fn network_chart(title: &str, spec: &NetworkSpec) -> Result<Rendered, PlotError> {
    // The output labels are measured with the embedded font while laying out.
    register_font()?;
    let layout = Layout::new(spec)?;
    render(&NetworkFigure {
        title,
        spec,
        layout,
    })
}

/// Radius of a hidden node's circle.
const HIDDEN_RADIUS: i32 = 5;

const POSITIVE: RGBColor = RGBColor(44, 160, 44);
const NEGATIVE: RGBColor = RGBColor(214, 39, 40);
const BORDER: RGBColor = RGBColor(90, 90, 90);

/// Grey of an input value: -1 dark, 0 mid, 1 light (never white, so a cell shows against the
/// background).
fn shade(v: f32) -> RGBColor {
    let v = if v.is_nan() { 0.0 } else { v.clamp(-1.0, 1.0) };
    let g = (128.0 + 112.0 * v).round() as u8;
    RGBColor(g, g, g)
}

fn px((x, y): (f64, f64)) -> (i32, i32) {
    (x.round() as i32, y.round() as i32)
}

struct NetworkFigure<'a> {
    title: &'a str,
    spec: &'a NetworkSpec,
    layout: Layout,
}

impl Figure for NetworkFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let l = &self.layout;
        root.fill(&WHITE)?;
        root.draw(&Text::new(
            self.title,
            ((WIDTH / 2) as i32, 12),
            font(26).pos(Pos::new(HPos::Center, VPos::Top)),
        ))?;

        // Input cells, with a pixel of background between them where they are big enough to
        // spare it, so that the grid reads as MarI/O's tiles.
        let gap = if l.cell >= 6.0 { 1 } else { 0 };
        for i in 0..self.spec.num_inputs {
            let v = self
                .spec
                .input_values
                .as_ref()
                .and_then(|v| v.get(i).copied())
                .unwrap_or(0.0);
            let (x, y) = l.input_cell(i);
            let (x0, y0) = px((x, y));
            let (x1, y1) = px((x + l.cell, y + l.cell));
            root.draw(&Rectangle::new(
                [(x0, y0), (x1 - gap, y1 - gap)],
                shade(v).filled(),
            ))?;
        }
        if self.spec.num_inputs > 0 {
            let (x0, y0) = px((l.grid.0 - 1.0, l.grid.1 - 1.0));
            let (x1, y1) = px((
                l.grid.0 + l.cols as f64 * l.cell,
                l.grid.1 + l.rows as f64 * l.cell,
            ));
            root.draw(&Rectangle::new(
                [(x0, y0), (x1, y1)],
                BORDER.stroke_width(1),
            ))?;
        }
        for &(a, b, w) in &l.edges {
            let strength = if w.is_infinite() {
                1.0
            } else if l.max_weight > 0.0 {
                (w.abs() / l.max_weight).min(1.0)
            } else {
                0.0
            };
            let colour = if w < 0.0 { NEGATIVE } else { POSITIVE };
            let style = colour
                .mix(0.25 + 0.75 * strength)
                .stroke_width(1 + (2.0 * strength).round() as u32);
            let (p, q) = (px(l.anchor(a)), px(l.anchor(b)));
            if a == b {
                // A node feeding itself: a loop beside it, since a line would have no length.
                root.draw(&Circle::new((p.0 + 6, p.1 - 6), 6, style))?;
            } else {
                root.draw(&PathElement::new(vec![p, q], style))?;
            }
        }

        // Nodes over the links, so that links end at their borders.
        let (b0, b1) = (
            px(l.bias),
            px((l.bias.0 + l.bias_side, l.bias.1 + l.bias_side)),
        );
        root.draw(&Rectangle::new([b0, b1], shade(1.0).filled()))?;
        root.draw(&Rectangle::new([b0, b1], BORDER.stroke_width(1)))?;
        root.draw(&Text::new(
            "bias",
            (b0.0 - 4, (b0.1 + b1.1) / 2),
            font(14).pos(Pos::new(HPos::Right, VPos::Center)),
        ))?;

        for &c in &l.hidden {
            let c = px(c);
            root.draw(&Circle::new(
                c,
                HIDDEN_RADIUS,
                RGBColor(235, 235, 235).filled(),
            ))?;
            root.draw(&Circle::new(c, HIDDEN_RADIUS, BORDER.stroke_width(1)))?;
        }

        let half = l.output_side / 2.0;
        let label = font(l.label_size).pos(Pos::new(HPos::Left, VPos::Center));
        for (&(x, y), name) in l.outputs.iter().zip(&self.spec.output_labels) {
            let (p, q) = (px((x - half, y - half)), px((x + half, y + half)));
            root.draw(&Rectangle::new([p, q], RGBColor(235, 235, 235).filled()))?;
            root.draw(&Rectangle::new([p, q], BORDER.stroke_width(1)))?;
            root.draw(&Text::new(
                name.as_str(),
                (q.0 + 6, px((x, y)).1),
                label.clone(),
            ))?;
        }

        // The key of the colours, under the hidden columns.
        let y = (HEIGHT as f64 - 20.0).round() as i32;
        let mut x = l.middle.round() as i32;
        let key = font(14).pos(Pos::new(HPos::Left, VPos::Center));
        for (colour, name) in [(POSITIVE, "positive weight"), (NEGATIVE, "negative weight")] {
            root.draw(&PathElement::new(
                vec![(x, y), (x + 24, y)],
                colour.stroke_width(3),
            ))?;
            root.draw(&Text::new(name, (x + 30, y), key.clone()))?;
            x += 30 + text_width(name, 14).round() as i32 + 24;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::layout::{BODY_BOTTOM, BODY_TOP, Node};
    use super::*;

    struct Image {
        width: u32,
        height: u32,
        rgb: Vec<u8>,
    }

    impl Image {
        fn pixel(&self, (x, y): (i32, i32)) -> [u8; 3] {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
        }

        /// Pixels within `tol` of `c` in every channel.
        fn count(&self, c: RGBColor, tol: u8) -> usize {
            let c = [c.0, c.1, c.2];
            self.rgb
                .chunks_exact(3)
                .filter(|p| (0..3).all(|k| p[k].abs_diff(c[k]) <= tol))
                .count()
        }
    }

    /// Decodes the PNG and checks its size, its encoding and its title, and that the SVG is a
    /// whole document of the same size naming every string in `words`.
    fn check(r: &Rendered, words: &[&str]) -> Image {
        let mut reader = png::Decoder::new(std::io::Cursor::new(&r.png))
            .read_info()
            .expect("png header");
        let mut rgb = vec![0; reader.output_buffer_size().expect("buffer size")];
        let info = reader.next_frame(&mut rgb).expect("png frame");
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(info.bit_depth, png::BitDepth::Eight);
        assert_eq!((info.width, info.height), (WIDTH, HEIGHT));
        rgb.truncate(info.buffer_size());
        let img = Image {
            width: info.width,
            height: info.height,
            rgb,
        };
        let dark_in_title = (0..44)
            .flat_map(|y| (300..660).map(move |x| (x, y)))
            .filter(|&p| img.pixel(p).iter().all(|&v| v < 100))
            .count();
        assert!(dark_in_title > 50, "no title drawn: {dark_in_title}");
        assert!(r.svg.starts_with("<svg") && r.svg.trim_end().ends_with("</svg>"));
        assert!(
            r.svg
                .contains(&format!("width=\"{WIDTH}\" height=\"{HEIGHT}\""))
        );
        for w in words {
            assert!(r.svg.contains(w), "svg lacks {w:?}");
        }
        assert_eq!(img.rgb.len(), (img.width * img.height * 3) as usize);
        img
    }

    pub(super) const ACTIONS: [&str; 7] = [
        "noop",
        "right",
        "right+A",
        "right+B",
        "right+A+B",
        "A",
        "left",
    ];

    /// The tiles observation with MarI/O's values: ground (1) in the bottom rows, an enemy
    /// (-1) above it, air (0) elsewhere.
    pub(super) fn tiles() -> NetworkSpec {
        let values = (0..13 * 16)
            .map(|i| match (i / 16, i % 16) {
                (11.., _) => 1.0,
                (10, 12) => -1.0,
                _ => 0.0,
            })
            .collect();
        NetworkSpec {
            num_inputs: 13 * 16,
            grid: Some((13, 16)),
            input_values: Some(values),
            output_labels: ACTIONS.iter().map(|s| s.to_string()).collect(),
            hidden: Vec::new(),
            edges: Vec::new(),
        }
    }

    #[test]
    fn tiles_network_draws_its_grid_bias_outputs_and_links() {
        let mut spec = tiles();
        let (bias, out) = (208, 209);
        let h = 209 + ACTIONS.len() as u32;
        spec.hidden = vec![h + 1, h, h + 1];
        spec.edges = vec![
            (16 * 10 + 12, h, -1.5),
            (h, h + 1, 1.5),
            (h + 1, out + 2, 1.5),
            (bias, out + 1, 0.3),
            (16 * 6 + 14, out + 6, -1.5),
        ];
        let r = network_chart("best genome of generation 12", &spec).unwrap();
        let mut words: Vec<&str> = ACTIONS.to_vec();
        words.extend(["best genome of generation 12", "bias", "positive weight"]);
        let img = check(&r, &words);
        assert!(img.count(POSITIVE, 8) > 100, "no positive link drawn");
        assert!(img.count(NEGATIVE, 8) > 100, "no negative link drawn");
        // The weak link from the bias (a fifth of the largest) is translucent in the SVG too.
        assert!(r.svg.contains("<polyline fill=\"none\" opacity=\"0.4\""));
    }

    #[test]
    fn cells_are_shaded_by_their_input_values() {
        let spec = tiles();
        let l = Layout::new(&spec).unwrap();
        assert_eq!(l.cell, 21.0);
        let img = check(&network_chart("tiles", &spec).unwrap(), &[]);
        let centre = |i: usize| px(l.anchor(Node::Input(i)));
        assert_eq!(img.pixel(centre(16 * 12)), [240; 3], "ground is light");
        assert_eq!(img.pixel(centre(16 * 10 + 12)), [16; 3], "an enemy is dark");
        assert_eq!(img.pixel(centre(0)), [128; 3], "air is mid grey");
        // The bias sits under the grid, in the shade of its constant 1.
        let b = px(l.anchor(Node::Bias));
        assert!(b.1 as f64 > l.grid.1 + 13.0 * l.cell);
        assert_eq!(img.pixel(b), [240; 3]);
        // Without values every cell is mid grey.
        let plain = NetworkSpec {
            input_values: None,
            ..tiles()
        };
        let img = check(&network_chart("tiles", &plain).unwrap(), &[]);
        assert_eq!(img.pixel(centre(16 * 12)), [128; 3]);
    }

    #[test]
    fn a_network_without_links_draws() {
        let spec = NetworkSpec {
            num_inputs: 5,
            output_labels: vec!["jump".into(), "run".into()],
            ..NetworkSpec::default()
        };
        let img = check(
            &network_chart("new genome", &spec).unwrap(),
            &["jump", "run", "bias"],
        );
        // Only the key shows the link colours.
        assert!(img.count(POSITIVE, 8) < 200);
        let empty = check(
            &network_chart("nothing", &NetworkSpec::default()).unwrap(),
            &[],
        );
        assert!(empty.count(NEGATIVE, 8) < 200);
    }

    /// A network of 50 hidden nodes and 500 links between any of its nodes, cycles, self
    /// links, links out of outputs and into inputs included; weights spread over both signs.
    fn big() -> NetworkSpec {
        let mut spec = tiles();
        let first = 209 + ACTIONS.len() as u32;
        spec.hidden = (first..first + 50).collect();
        let mut state: u64 = 0x2545_f491_4f6c_dd1d;
        let mut next = move |n: u32| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 33) % u64::from(n)) as u32
        };
        spec.edges = (0..500)
            .map(|_| {
                let from = next(first + 50);
                let to = next(first + 50);
                let w = (f64::from(next(2001)) - 1000.0) / 250.0;
                (from, to, w)
            })
            .collect();
        spec
    }

    #[test]
    fn a_large_network_draws_the_same_every_time() {
        let spec = big();
        let r = network_chart("generation 80", &spec).unwrap();
        let img = check(&r, &ACTIONS);
        assert!(img.count(POSITIVE, 8) > 100 && img.count(NEGATIVE, 8) > 100);
        assert_eq!(r, network_chart("generation 80", &spec).unwrap());
        let l = Layout::new(&spec).unwrap();
        assert_eq!(l.edges.len(), 500);
        let grid_right = l.grid.0 + 16.0 * l.cell;
        let out_x = l.outputs[0].0;
        for &(x, y) in &l.hidden {
            assert!(x > grid_right && x < out_x, "hidden node at x {x}");
            assert!(
                (BODY_TOP..=BODY_BOTTOM).contains(&y),
                "hidden node at y {y}"
            );
        }
    }

    #[test]
    fn odd_weights_are_drawn_or_skipped() {
        let mut spec = tiles();
        spec.edges = vec![
            (0, 209, f64::NAN),
            (1, 210, f64::INFINITY),
            (2, 211, f64::NEG_INFINITY),
            (3, 212, 0.0),
        ];
        let l = Layout::new(&spec).unwrap();
        assert_eq!(l.edges.len(), 3);
        assert_eq!(l.max_weight, 0.0);
        let img = check(&network_chart("odd", &spec).unwrap(), &[]);
        assert!(img.count(POSITIVE, 8) > 100 && img.count(NEGATIVE, 8) > 100);
        // A NaN weight still names its nodes, which are checked.
        spec.edges = vec![(0, 9999, f64::NAN)];
        assert!(matches!(
            network_chart("odd", &spec),
            Err(PlotError::Network(NetworkError::UnknownNode {
                node: 9999,
                ..
            }))
        ));
    }

    fn refusal(spec: &NetworkSpec) -> NetworkError {
        match network_chart("refused", spec) {
            Err(PlotError::Network(e)) => {
                let text = PlotError::Network(e.clone()).to_string();
                assert!(text.starts_with(|c: char| !c.is_uppercase()), "{text}");
                e
            }
            other => panic!("not refused: {other:?}"),
        }
    }

    #[test]
    fn inconsistent_specs_are_refused() {
        let e = refusal(&NetworkSpec {
            grid: Some((13, 15)),
            ..tiles()
        });
        assert_eq!(
            e,
            NetworkError::Grid {
                rows: 13,
                cols: 15,
                inputs: 208
            }
        );
        assert!(e.to_string().contains("rows * cols"), "{e}");
        // A grid whose cell count overflows.
        let e = refusal(&NetworkSpec {
            grid: Some((usize::MAX, 2)),
            ..tiles()
        });
        assert!(matches!(e, NetworkError::Grid { .. }), "{e}");

        let e = refusal(&NetworkSpec {
            input_values: Some(vec![0.0; 207]),
            ..tiles()
        });
        assert_eq!(
            e,
            NetworkError::InputValues {
                got: 207,
                inputs: 208
            }
        );

        let mut spec = tiles();
        spec.hidden = vec![300];
        spec.edges = vec![(0, 300, 1.0), (301, 209, 1.0)];
        let e = refusal(&spec);
        assert_eq!(
            e,
            NetworkError::UnknownNode {
                from: 301,
                to: 209,
                node: 301,
                inputs: 208,
                outputs: 7
            }
        );
        assert!(e.to_string().contains("NetworkSpec::hidden"), "{e}");
        spec.edges = vec![(0, 250, 1.0)];
        assert!(matches!(
            refusal(&spec),
            NetworkError::UnknownNode { node: 250, .. }
        ));

        // Hidden ids must lie above the last output (215).
        spec.hidden = vec![215];
        spec.edges.clear();
        assert_eq!(
            refusal(&spec),
            NetworkError::HiddenId {
                id: 215,
                first: 216
            }
        );

        // A thousand inputs in one column would be cells under a pixel.
        let e = refusal(&NetworkSpec {
            num_inputs: 1000,
            ..NetworkSpec::default()
        });
        assert!(matches!(e, NetworkError::TooManyInputs { .. }), "{e}");
        let e = refusal(&NetworkSpec {
            num_inputs: usize::MAX,
            ..NetworkSpec::default()
        });
        assert!(matches!(e, NetworkError::TooManyInputs { .. }), "{e}");
    }
}
