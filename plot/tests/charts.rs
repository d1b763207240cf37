//! The charts decoded and inspected: PNG size, pixels of each series inside the plot
//! area, text in the PNG's caption, and the title, axis names and legend labels in the SVG.

use warpzone_plot::{
    AVERAGE_COLOUR, BandSeries, ChartText, HEIGHT, MAX_HISTOGRAM_BINS, PlotError, RAW_COLOUR,
    Rendered, WIDTH, band_chart, bar_chart, histogram_chart, line_chart, moving_average,
    series_colour,
};

/// Well inside the frame of every chart (the axes sit at x = 100, y = 468), so that neither
/// tick labels nor the caption count as drawing there.
const PLOT_AREA: (std::ops::Range<usize>, std::ops::Range<usize>) = (110..930, 60..455);

struct Image {
    width: u32,
    height: u32,
    rgb: Vec<u8>,
}

impl Image {
    fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width as usize + x) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// How many pixels of the plot area are within `tol` of `c` in every channel.
    fn count_in_plot(&self, c: [u8; 3], tol: u8) -> usize {
        let (xs, ys) = PLOT_AREA;
        ys.flat_map(|y| xs.clone().map(move |x| (x, y)))
            .filter(|&(x, y)| {
                let p = self.pixel(x, y);
                (0..3).all(|k| p[k].abs_diff(c[k]) <= tol)
            })
            .count()
    }

    /// Pixels of the plot area that are not the white background.
    fn drawn_in_plot(&self) -> usize {
        self.count_in_plot([255, 255, 255], 0)
            .abs_diff(PLOT_AREA.0.len() * PLOT_AREA.1.len())
    }
}

fn decode(r: &Rendered) -> Image {
    let mut reader = png::Decoder::new(std::io::Cursor::new(&r.png))
        .read_info()
        .expect("png header");
    let mut rgb = vec![0; reader.output_buffer_size().expect("buffer size")];
    let info = reader.next_frame(&mut rgb).expect("png frame");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    rgb.truncate(info.buffer_size());
    Image {
        width: info.width,
        height: info.height,
        rgb,
    }
}

/// Decodes the PNG, checks its size and that the title was drawn (dark anti-aliased pixels
/// above the plot), and checks the SVG names every string in `words`.
fn check(r: &Rendered, words: &[&str]) -> Image {
    let img = decode(r);
    assert_eq!((img.width, img.height), (WIDTH, HEIGHT));
    let dark_in_caption = (0..44)
        .flat_map(|y| (300..660).map(move |x| (x, y)))
        .filter(|&(x, y)| img.pixel(x, y).iter().all(|&v| v < 100))
        .count();
    assert!(dark_in_caption > 50, "no title drawn: {dark_in_caption}");
    assert!(r.svg.starts_with("<svg") && r.svg.trim_end().ends_with("</svg>"));
    assert!(
        r.svg
            .contains(&format!("width=\"{WIDTH}\" height=\"{HEIGHT}\""))
    );
    for w in words {
        assert!(r.svg.contains(w), "svg lacks {w:?}");
    }
    img
}

const TEXT: ChartText = ChartText {
    title: "training reward",
    x: "learner steps",
    y: "episode reward",
};

#[test]
fn line_chart_draws_the_raw_series_under_its_average() {
    let pts: Vec<(f64, f64)> = (0..300)
        .map(|i| {
            (
                i as f64 * 1000.0,
                (i as f64 / 20.0).sin() * 10.0 + (i % 7) as f64,
            )
        })
        .collect();
    let r = line_chart(&TEXT, &pts, 10).unwrap();
    let img = check(
        &r,
        &[TEXT.title, TEXT.x, TEXT.y, "moving average over 10 points"],
    );
    assert!(img.count_in_plot(RAW_COLOUR, 0) > 200);
    assert!(img.count_in_plot(AVERAGE_COLOUR, 0) > 200);
}

#[test]
fn line_chart_of_one_point_marks_it() {
    let r = line_chart(&TEXT, &[(5.0, 1.0)], 1).unwrap();
    let img = check(&r, &[TEXT.title, "moving average over 1 point"]);
    assert!(img.count_in_plot(AVERAGE_COLOUR, 0) > 10);
}

#[test]
fn band_chart_draws_each_series_its_band_and_its_legend() {
    let text = ChartText {
        title: "max x over agent steps",
        x: "agent steps",
        y: "max x",
    };
    let s = vec![
        BandSeries {
            label: "ddqn".into(),
            points: (0..20)
                .map(|i| (i as f64, i as f64, i as f64 - 4.0, i as f64 + 4.0))
                .collect(),
        },
        BandSeries {
            label: "random (eval)".into(),
            points: vec![(3.0, 1.0, 1.0, 1.0), (f64::NAN, 0.0, 0.0, 0.0)],
        },
        BandSeries::default(),
    ];
    let r = band_chart(&text, &s).unwrap();
    let img = check(&r, &[text.title, text.x, text.y, "ddqn", "random (eval)"]);
    assert!(img.count_in_plot(series_colour(0), 0) > 100);
    assert!(img.count_in_plot(series_colour(1), 0) > 10);
    assert_eq!(img.count_in_plot(series_colour(3), 8), 0);
    // The band: series 0 at 20% over white, away from any mean line.
    let c = series_colour(0);
    let band = c.map(|v| (255.0 - 0.2 * (255.0 - f64::from(v))).round() as u8);
    assert!(img.count_in_plot(band, 3) > 2000, "no band drawn");
    // Translucent in the SVG too, so that overlapping bands stay visible.
    assert!(r.svg.contains("opacity=\"0.2\""));
}

#[test]
fn bar_chart_draws_bars_of_every_series() {
    let text = ChartText {
        title: "share of evaluation episodes by max x",
        x: "max x",
        y: "share of episodes",
    };
    let r = bar_chart(
        &text,
        &[
            ("ddqn".into(), vec![0.1, 0.0, 0.3]),
            ("random".into(), vec![0.2]),
        ],
        (0.0, 768.0),
    )
    .unwrap();
    let img = check(&r, &[text.title, text.x, text.y, "ddqn", "random"]);
    assert!(img.count_in_plot(series_colour(0), 0) > 1000);
    assert!(img.count_in_plot(series_colour(1), 0) > 1000);
}

#[test]
fn histogram_chart_draws_its_counts_as_bars() {
    let text = ChartText {
        title: "episode reward of the last 1000 episodes",
        x: "episode reward",
        y: "episodes",
    };
    let rewards: Vec<f64> = (0..1000)
        .map(|i| f64::from(i % 37) * 40.0 - 300.0)
        .collect();
    let r = histogram_chart(&text, &rewards, 20).unwrap();
    let img = check(&r, &[text.title, text.x, text.y]);
    assert!(img.count_in_plot(series_colour(0), 0) > 5000);
    // One bar per bin, the bins the only series: no legend.
    assert_eq!(r.svg.matches("fill=\"#1F77B4\"").count(), 20);
    // All equal: one bar, centred on the value.
    let r = histogram_chart(&text, &[3.0; 10], 50).unwrap();
    let img = check(&r, &[text.title]);
    assert!(img.count_in_plot(series_colour(0), 0) > 10_000);
    assert_eq!(r.svg.matches("fill=\"#1F77B4\"").count(), 1);
    assert_eq!(img.pixel(515, 300), series_colour(0));
}

#[test]
fn histogram_chart_refuses_what_it_cannot_count() {
    let e = histogram_chart(&TEXT, &[], 10).unwrap_err();
    assert!(matches!(e, PlotError::HistogramEmpty), "{e}");
    let e = histogram_chart(&TEXT, &[f64::NAN, f64::INFINITY], 10).unwrap_err();
    assert!(matches!(e, PlotError::HistogramEmpty), "{e}");
    for bins in [0, MAX_HISTOGRAM_BINS + 1, usize::MAX] {
        let e = histogram_chart(&TEXT, &[1.0, 2.0], bins).unwrap_err();
        assert!(
            matches!(e, PlotError::HistogramBins { bins: b } if b == bins),
            "{e}"
        );
        assert!(e.to_string().contains("bins"), "{e}");
    }
    let e = histogram_chart(&TEXT, &[-f64::MAX, f64::MAX], 10).unwrap_err();
    assert!(matches!(e, PlotError::Span { axis: "x", .. }), "{e}");
}

#[test]
fn empty_inputs_give_empty_axes() {
    let empty: [Rendered; 4] = [
        line_chart(&TEXT, &[], 10).unwrap(),
        band_chart(&TEXT, &[]).unwrap(),
        band_chart(&TEXT, &[BandSeries::default()]).unwrap(),
        bar_chart(&TEXT, &[], (0.0, 1.0)).unwrap(),
    ];
    for r in &empty {
        let img = check(r, &[TEXT.title, TEXT.x, TEXT.y]);
        // The grid is there, no series is.
        assert!(img.drawn_in_plot() > 500);
        for c in [RAW_COLOUR, AVERAGE_COLOUR, series_colour(0)] {
            assert_eq!(img.count_in_plot(c, 8), 0);
        }
    }
}

#[test]
fn non_finite_values_are_skipped() {
    let mut pts: Vec<(f64, f64)> = (0..50).map(|i| (i as f64, i as f64)).collect();
    pts.extend([
        (f64::NAN, 1.0),
        (3.0, f64::INFINITY),
        (f64::NEG_INFINITY, 2.0),
        (4.0, f64::NAN),
    ]);
    let img = check(&line_chart(&TEXT, &pts, 5).unwrap(), &[TEXT.title]);
    assert!(img.count_in_plot(AVERAGE_COLOUR, 0) > 100);
    let all_nan = [(f64::NAN, f64::NAN), (1.0, f64::INFINITY)];
    check(&line_chart(&TEXT, &all_nan, 5).unwrap(), &[TEXT.title]);

    let s = [BandSeries {
        label: "a".into(),
        points: vec![
            (0.0, 1.0, 0.0, 2.0),
            (1.0, f64::INFINITY, 0.0, 2.0),
            (2.0, 1.0, f64::NEG_INFINITY, 2.0),
            (3.0, 1.0, 0.0, f64::NAN),
            (4.0, 2.0, 1.0, 3.0),
        ],
    }];
    let img = check(&band_chart(&TEXT, &s).unwrap(), &["a"]);
    assert!(img.count_in_plot(series_colour(0), 0) > 100);

    let bars = [("a".to_string(), vec![f64::NAN, 1.0, f64::INFINITY, -1.0])];
    let img = check(&bar_chart(&TEXT, &bars, (0.0, 4.0)).unwrap(), &["a"]);
    assert!(img.count_in_plot(series_colour(0), 0) > 1000);
}

#[test]
fn extreme_values_give_a_chart_or_a_clear_error() {
    // Spans an f64 cannot hold are refused; plotters would loop forever placing ticks.
    let wide = [(0.0, -f64::MAX), (1.0, f64::MAX)];
    let e = line_chart(&TEXT, &wide, 1).unwrap_err();
    assert!(matches!(e, PlotError::Span { axis: "y", .. }), "{e}");
    assert!(e.to_string().contains("too wide to plot"), "{e}");
    let e = bar_chart(&TEXT, &[("a".into(), vec![f64::MAX])], (0.0, 1.0)).unwrap_err();
    assert!(matches!(e, PlotError::Span { axis: "y", .. }), "{e}");
    // Huge, tiny and constant values are drawn.
    for pts in [
        vec![(0.0, 1e300), (1.0, 1e300), (2.0, 5e299)],
        vec![(0.0, 1e-310), (1.0, 2e-310)],
        vec![(1e15, 7.0), (1e15 + 0.125, 7.0)],
        // The running sum of the average overflows to infinity.
        vec![(0.0, 1.7e308), (1.0, 1.7e308), (2.0, 1.7e308)],
    ] {
        let img = check(&line_chart(&TEXT, &pts, 2).unwrap(), &[TEXT.title]);
        assert!(img.count_in_plot(AVERAGE_COLOUR, 0) > 0, "{pts:?}");
    }
    for range in [
        (1.0, 1.0),
        (2.0, 1.0),
        (f64::NAN, 1.0),
        (0.0, f64::INFINITY),
    ] {
        let e = bar_chart(&TEXT, &[("a".into(), vec![1.0])], range).unwrap_err();
        assert!(matches!(e, PlotError::BarRange { .. }), "{e}");
    }
}

#[test]
fn text_is_escaped_in_the_svg() {
    let text = ChartText {
        title: "q <mean> & max",
        x: "steps",
        y: "q",
    };
    let r = line_chart(&text, &[(0.0, 1.0), (1.0, 2.0)], 1).unwrap();
    check(&r, &["q &lt;mean&gt; &amp; max"]);
}

#[test]
fn moving_average_keeps_its_behaviour() {
    assert_eq!(moving_average(&[1.0, 3.0, 5.0], 2), vec![1.0, 2.0, 4.0]);
    assert_eq!(moving_average(&[1.0, 3.0, 5.0], 0), vec![1.0, 3.0, 5.0]);
    assert_eq!(moving_average(&[2.0, 4.0], 10), vec![2.0, 3.0]);
    assert!(moving_average(&[], 3).is_empty());
}
