//! The charts of warpzone's reports: training curves ([`line_chart`]), learning curves with a
//! band per arm ([`band_chart`]), grouped histograms ([`bar_chart`]) and histograms of raw
//! values ([`histogram_chart`]), each drawn once into a PNG and once into an SVG
//! ([`Rendered`]) with a title, named axes and a legend; and drawings of NEAT networks
//! ([`network_chart`], in [`network`]) in the same size and formats.
//!
//! Text is drawn with DejaVu Sans compiled into the crate (`fonts/`), never with system
//! fonts: the evaluator runs in slim containers that have no fontconfig and no fonts.
//! Writing the bytes to files is left to the callers, which each have their own
//! (atomic) write and error type.

use std::ops::Range;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

mod network;
pub use network::{NetworkError, NetworkSpec, network_chart};

/// Width of every chart, in pixels (the SVG's user units too).
pub const WIDTH: u32 = 960;
/// Height of every chart, in pixels (the SVG's user units too).
pub const HEIGHT: u32 = 540;

/// Why a chart could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The embedded font did not parse; only a damaged build can cause this.
    #[error(
        "the embedded font plot/fonts/DejaVuSans.ttf does not parse; restore it from the \
         fonts-dejavu-core package and rebuild"
    )]
    Font,
    /// plotters failed to draw into the PNG or SVG canvas.
    #[error("drawing the {format} chart failed: {problem}")]
    Draw {
        format: &'static str,
        problem: String,
    },
    /// PNG encoding failed.
    #[error("png encoding: {0}")]
    Png(#[from] png::EncodingError),
    /// The values of one axis span more than an `f64` can hold, so no tick can be placed.
    #[error(
        "the {axis} values span {lo:e}..{hi:e}, too wide to plot; drop the outliers or \
         rescale the series"
    )]
    Span {
        axis: &'static str,
        lo: f64,
        hi: f64,
    },
    /// A [`bar_chart`]'s x range is empty, reversed or not finite.
    #[error("bar chart x range {lo}..{hi} must be finite with lo < hi; pass the bins' extent")]
    BarRange { lo: f64, hi: f64 },
    /// A [`histogram_chart`] got no finite value to count.
    #[error("a histogram needs at least one finite value; pass the values to count")]
    HistogramEmpty,
    /// A [`histogram_chart`]'s bin count is 0 or above [`MAX_HISTOGRAM_BINS`].
    #[error(
        "a histogram needs 1 to {max} bins, got {bins}; pass a bin count in that range",
        max = MAX_HISTOGRAM_BINS
    )]
    HistogramBins { bins: usize },
    /// A [`network_chart`]'s spec is inconsistent or too large to draw.
    #[error(transparent)]
    Network(#[from] NetworkError),
}

/// The words of a chart: its title and the names of its two axes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ChartText<'a> {
    /// Caption above the plot.
    pub title: &'a str,
    /// Name of the horizontal axis, with its unit where there is one.
    pub x: &'a str,
    /// Name of the vertical axis, with its unit where there is one.
    pub y: &'a str,
}

/// One chart in both formats, drawn from the same data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rendered {
    /// An 8-bit RGB PNG of [`WIDTH`] x [`HEIGHT`].
    pub png: Vec<u8>,
    /// A standalone SVG document of the same size.
    pub svg: String,
}

/// One series of a [`band_chart`]: a line through the mean over a shaded band from min to max.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BandSeries {
    /// Legend name; an empty label leaves the series out of the legend.
    pub label: String,
    /// (x, mean, min, max); points with a non-finite value are skipped.
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// Moving average over the last `window` points (fewer at the start); a window of 0 counts
/// as 1.
pub fn moving_average(ys: &[f64], window: usize) -> Vec<f64> {
    let w = window.max(1);
    let mut out = Vec::with_capacity(ys.len());
    let mut sum = 0.0;
    for (i, y) in ys.iter().enumerate() {
        sum += y;
        if i >= w {
            sum -= ys[i - w];
        }
        out.push(sum / (i + 1).min(w) as f64);
    }
    out
}

/// Colours of the series of a multi-series chart (matplotlib's tab10), cycled.
const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// Colour of series `i` in [`band_chart`] and [`bar_chart`].
pub fn series_colour(i: usize) -> [u8; 3] {
    PALETTE[i % PALETTE.len()]
}

/// Colour of the raw series of a [`line_chart`], light so that its average stands out.
pub const RAW_COLOUR: [u8; 3] = [150, 185, 230];
/// Colour of the moving average of a [`line_chart`].
pub const AVERAGE_COLOUR: [u8; 3] = [20, 70, 160];

/// Draws `points` (x, y) in a light colour with their moving average over `smooth` points on
/// top. Points with a non-finite coordinate are skipped; no points give empty axes.
pub fn line_chart(
    text: &ChartText,
    points: &[(f64, f64)],
    smooth: usize,
) -> Result<Rendered, PlotError> {
    let raw: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let ys: Vec<f64> = raw.iter().map(|p| p.1).collect();
    // The running sum of huge values can overflow, and an infinite average has no place on
    // the axis.
    let average: Vec<(f64, f64)> = raw
        .iter()
        .zip(moving_average(&ys, smooth))
        .map(|(p, a)| (p.0, a))
        .filter(|p| p.1.is_finite())
        .collect();
    let (x, y) = extent(raw.iter().map(|&(x, y)| (x, y, y)))?;
    render(&LineFigure {
        text,
        x,
        y,
        raw,
        average,
        window: smooth.max(1),
    })
}

/// Draws each series as its mean line over a translucent min..max band (e.g. the mean across
/// seeds over their range), one colour per series ([`series_colour`]) named in the legend.
pub fn band_chart(text: &ChartText, series: &[BandSeries]) -> Result<Rendered, PlotError> {
    let finite: Vec<Vec<BandPoint>> = series
        .iter()
        .map(|s| {
            s.points
                .iter()
                .copied()
                .filter(|p| [p.0, p.1, p.2, p.3].iter().all(|v| v.is_finite()))
                .collect()
        })
        .collect();
    let (x, y) = extent(
        finite
            .iter()
            .flatten()
            .map(|&(x, m, lo, hi)| (x, m.min(lo).min(hi), m.max(hi).max(lo))),
    )?;
    render(&BandFigure {
        text,
        x,
        y,
        series: series
            .iter()
            .map(|s| s.label.as_str())
            .zip(finite)
            .collect(),
    })
}

/// Grouped bars: `series[s].1[k]` is the height of series `s` in bin `k`, the bins evenly
/// spaced over `x_range`; a zero-based y axis, one colour per series ([`series_colour`]) named
/// in the legend by `series[s].0`. Non-finite and non-positive heights draw no bar.
pub fn bar_chart(
    text: &ChartText,
    series: &[(String, Vec<f64>)],
    x_range: (f64, f64),
) -> Result<Rendered, PlotError> {
    let (lo, hi) = x_range;
    if !(lo.is_finite() && hi.is_finite() && lo < hi && (hi - lo).is_finite()) {
        return Err(PlotError::BarRange { lo, hi });
    }
    let top = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let top = if top > 0.0 { top * 1.05 } else { 1.0 };
    if !top.is_finite() {
        return Err(PlotError::Span {
            axis: "y",
            lo: 0.0,
            hi: top,
        });
    }
    render(&BarFigure {
        text,
        x: lo..hi,
        y: 0.0..top,
        series,
    })
}

/// Most bins of a [`histogram_chart`]: more would draw bars narrower than two pixels.
pub const MAX_HISTOGRAM_BINS: usize = 400;

/// Counts of `values` in `bins` equal-width bins from their min to their max (the last bin
/// holds the max too), drawn with [`bar_chart`] on a zero-based count axis. Non-finite values
/// are skipped. When all values are equal (to within the axis' resolution) they make one bin
/// around their value, whatever `bins` is.
pub fn histogram_chart(
    text: &ChartText,
    values: &[f64],
    bins: usize,
) -> Result<Rendered, PlotError> {
    let (counts, range) = histogram(values, bins)?;
    bar_chart(text, &[(String::new(), counts)], range)
}

/// The counts of [`histogram_chart`] and the x range they span.
fn histogram(values: &[f64], bins: usize) -> Result<(Vec<f64>, (f64, f64)), PlotError> {
    if bins == 0 || bins > MAX_HISTOGRAM_BINS {
        return Err(PlotError::HistogramBins { bins });
    }
    let finite = || values.iter().copied().filter(|v| v.is_finite());
    let (lo, hi) = finite().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if lo > hi {
        return Err(PlotError::HistogramEmpty);
    }
    let span = hi - lo;
    if !span.is_finite() {
        return Err(PlotError::Span { axis: "x", lo, hi });
    }
    if span < min_span(lo, hi) {
        // One bin, as wide as the axis that widen() gives a constant series.
        let r = widen("x", lo, hi, 0.0)?;
        return Ok((vec![finite().count() as f64], (r.start, r.end)));
    }
    let mut counts = vec![0.0; bins];
    for v in finite() {
        // The float-to-int cast saturates, and the max lands on `bins` itself, so both are
        // clamped into the last bin.
        let k = (((v - lo) / span) * bins as f64) as usize;
        counts[k.min(bins - 1)] += 1.0;
    }
    Ok((counts, (lo, hi)))
}

/// The x and y ranges of points given as (x, y low, y high), padded so that no line runs
/// along the frame and so that neither range is empty; (0..1, 0..1) without points.
fn extent(
    points: impl Iterator<Item = (f64, f64, f64)>,
) -> Result<(Range<f64>, Range<f64>), PlotError> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, lo, hi) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(lo);
        y1 = y1.max(hi);
    }
    if x0 > x1 {
        return Ok((0.0..1.0, 0.0..1.0));
    }
    // The x axis keeps its ends (steps start where the data starts); y gets a margin.
    Ok((widen("x", x0, x1, 0.0)?, widen("y", y0, y1, 0.05)?))
}

/// `lo..hi` grown by `margin` of its span on each side, or to a minimum span around its
/// centre when it is (nearly) empty.
fn widen(axis: &'static str, lo: f64, hi: f64, margin: f64) -> Result<Range<f64>, PlotError> {
    let span = hi - lo;
    let (a, b) = if span < min_span(lo, hi) {
        let mid = lo / 2.0 + hi / 2.0;
        let half = (lo.abs().max(hi.abs()) * 0.05).max(0.5);
        (mid - half, mid + half)
    } else {
        (lo - span * margin, hi + span * margin)
    };
    if (b - a).is_finite() && b > a {
        Ok(a..b)
    } else {
        Err(PlotError::Span { axis, lo, hi })
    }
}

/// The smallest span an axis from `lo` to `hi` may have. plotters' tick placement loops
/// forever on an infinite span and on one that underflows, so spans are kept finite and well
/// above the smallest normal f64.
fn min_span(lo: f64, hi: f64) -> f64 {
    (lo.abs().max(hi.abs()) * 1e-6).max(1e-100)
}

/// Registers the embedded DejaVu Sans as plotters' "sans-serif", once per process. plotters'
/// `ab_glyph` text looks fonts up only in its own table, so every chart needs this first.
fn register_font() -> Result<(), PlotError> {
    static FONT: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

/// The family every text uses; "sans-serif" so that SVG viewers that lack DejaVu Sans fall
/// back to a similar face.
const FAMILY: &str = "sans-serif";

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A chart that can be drawn on any plotters backend, so that the PNG and the SVG come from
/// the same code.
trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

fn render(figure: &impl Figure) -> Result<Rendered, PlotError> {
    register_font()?;
    let mut rgb = vec![0u8; WIDTH as usize * HEIGHT as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        figure
            .draw(&root)
            .and_then(|()| root.present())
            .map_err(|e| draw_error("png", &e))?;
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        figure
            .draw(&root)
            .and_then(|()| root.present())
            .map_err(|e| draw_error("svg", &e))?;
    }
    Ok(Rendered {
        png: encode_png(&rgb)?,
        svg,
    })
}

fn draw_error(format: &'static str, e: &dyn std::fmt::Display) -> PlotError {
    PlotError::Draw {
        format,
        problem: e.to_string(),
    }
}

/// plotters' own PNG encoder would pull in the `image` crate; the workspace already has `png`.
fn encode_png(rgb: &[u8]) -> Result<Vec<u8>, PlotError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, WIDTH, HEIGHT);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(rgb)?;
    w.finish()?;
    Ok(out)
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

fn font(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&RGBColor(30, 30, 30))
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// White canvas, title, frame, grid and the two named axes with their tick labels.
fn axes<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    text: &ChartText,
    x: Range<f64>,
    y: Range<f64>,
) -> Result<Chart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(text.title, font(26))
        .margin(16)
        .x_label_area_size(56)
        .y_label_area_size(84)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc(text.x)
        .y_desc(text.y)
        .x_labels(10)
        .y_labels(8)
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style(font(16))
        .axis_desc_style(font(20))
        .axis_style(RGBColor(60, 60, 60))
        .bold_line_style(RGBColor(225, 225, 225))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    Ok(chart)
}

fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    position: SeriesLabelPosition,
) -> DrawResult<DB> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font(font(16))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()
}

/// A tick label short enough for the axis: SI suffixes for large numbers (training steps run
/// into the millions), three decimals at most for small ones.
fn tick(v: &f64) -> String {
    let v = *v;
    let a = v.abs();
    let (scaled, suffix) = if a >= 1e9 {
        (v / 1e9, "G")
    } else if a >= 1e6 {
        (v / 1e6, "M")
    } else if a >= 1e4 {
        (v / 1e3, "k")
    } else {
        (v, "")
    };
    if a != 0.0 && a < 1e-3 {
        return format!("{v:.1e}");
    }
    let s = format!("{scaled:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    let s = if s == "-0" { "0" } else { s };
    format!("{s}{suffix}")
}

struct LineFigure<'a> {
    text: &'a ChartText<'a>,
    x: Range<f64>,
    y: Range<f64>,
    raw: Vec<(f64, f64)>,
    average: Vec<(f64, f64)>,
    window: usize,
}

impl Figure for LineFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let mut chart = axes(root, self.text, self.x.clone(), self.y.clone())?;
        if self.raw.is_empty() {
            return Ok(());
        }
        let (raw, avg) = (rgb(RAW_COLOUR), rgb(AVERAGE_COLOUR));
        // A lone point makes no line; markers keep it visible.
        let single = self.raw.len() == 1;
        chart
            .draw_series(LineSeries::new(
                self.raw.iter().copied(),
                raw.stroke_width(1),
            ))?
            .label(if self.text.y.is_empty() {
                "raw"
            } else {
                self.text.y
            })
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], raw.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(
                self.average.iter().copied(),
                avg.stroke_width(2),
            ))?
            .label(format!(
                "moving average over {} point{}",
                self.window,
                if self.window == 1 { "" } else { "s" }
            ))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], avg.stroke_width(2)));
        if single {
            chart.draw_series(
                self.average
                    .iter()
                    .map(|&p| Circle::new(p, 4, avg.filled())),
            )?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)
    }
}

/// (x, mean, min, max), as in [`BandSeries::points`].
type BandPoint = (f64, f64, f64, f64);

struct BandFigure<'a> {
    text: &'a ChartText<'a>,
    x: Range<f64>,
    y: Range<f64>,
    series: Vec<(&'a str, Vec<BandPoint>)>,
}

impl Figure for BandFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let mut chart = axes(root, self.text, self.x.clone(), self.y.clone())?;
        // Bands first, so that no band covers another series' mean line.
        for (i, (_, pts)) in self.series.iter().enumerate() {
            let band = rgb(series_colour(i)).mix(0.2);
            if pts.len() == 1 {
                let (x, _, lo, hi) = pts[0];
                chart.draw_series(std::iter::once(PathElement::new(
                    [(x, lo), (x, hi)],
                    band.stroke_width(10),
                )))?;
            } else if pts.len() > 1 {
                let outline = pts
                    .iter()
                    .map(|p| (p.0, p.3))
                    .chain(pts.iter().rev().map(|p| (p.0, p.2)));
                chart.draw_series(std::iter::once(Polygon::new(
                    outline.collect::<Vec<_>>(),
                    band.filled(),
                )))?;
            }
        }
        for (i, (label, pts)) in self.series.iter().enumerate() {
            let colour = rgb(series_colour(i));
            let ann = chart.draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                colour.stroke_width(2),
            ))?;
            if !label.is_empty() {
                ann.label(*label).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 20, y + 6)], colour.filled())
                });
            }
            if pts.len() == 1 {
                chart.draw_series(std::iter::once(Circle::new(
                    (pts[0].0, pts[0].1),
                    4,
                    colour.filled(),
                )))?;
            }
        }
        if self.series.iter().any(|s| !s.0.is_empty()) {
            legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    }
}

struct BarFigure<'a> {
    text: &'a ChartText<'a>,
    x: Range<f64>,
    y: Range<f64>,
    series: &'a [(String, Vec<f64>)],
}

impl Figure for BarFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let mut chart = axes(root, self.text, self.x.clone(), self.y.clone())?;
        let bins = self
            .series
            .iter()
            .map(|s| s.1.len())
            .max()
            .unwrap_or(0)
            .max(1);
        let group = (self.x.end - self.x.start) / bins as f64;
        // 10% of each bin is left free on either side, so that neighbouring groups part.
        let bar = group * 0.8 / self.series.len().max(1) as f64;
        for (s, (label, values)) in self.series.iter().enumerate() {
            let colour = rgb(series_colour(s));
            let left = |k: usize| self.x.start + k as f64 * group + group * 0.1 + s as f64 * bar;
            let ann = chart.draw_series(
                values
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| v.is_finite() && **v > 0.0)
                    .map(|(k, &v)| {
                        Rectangle::new([(left(k), 0.0), (left(k) + bar, v)], colour.filled())
                    }),
            )?;
            if !label.is_empty() {
                ann.label(label.as_str()).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 20, y + 6)], colour.filled())
                });
            }
        }
        if self.series.iter().any(|s| !s.0.is_empty()) {
            legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_short_and_keep_their_value() {
        for (v, want) in [
            (0.0, "0"),
            (-0.0, "0"),
            (2500.0, "2500"),
            (10_000.0, "10k"),
            (-12_500.0, "-12.5k"),
            (1.5e6, "1.5M"),
            (3e9, "3G"),
            (0.125, "0.125"),
            (0.1 + 0.2, "0.3"),
            (2e-4, "2.0e-4"),
        ] {
            assert_eq!(tick(&v), want, "{v}");
        }
    }

    #[test]
    fn ranges_are_never_empty_nor_infinite() {
        assert_eq!(widen("y", 3.0, 3.0, 0.05).unwrap(), 2.5..3.5);
        assert_eq!(widen("x", 0.0, 10.0, 0.0).unwrap(), 0.0..10.0);
        let r = widen("y", 0.0, 10.0, 0.05).unwrap();
        assert!((r.start + 0.5).abs() < 1e-12 && (r.end - 10.5).abs() < 1e-12);
        // Subnormal spans would make plotters' tick search loop forever.
        assert!(widen("y", 0.0, 1e-310, 0.05).unwrap().end >= 0.5);
        assert!(matches!(
            widen("y", -f64::MAX, f64::MAX, 0.05),
            Err(PlotError::Span { axis: "y", .. })
        ));
        assert_eq!(extent(std::iter::empty()).unwrap(), (0.0..1.0, 0.0..1.0));
    }

    #[test]
    fn histograms_count_over_equal_bins_from_min_to_max() {
        let (counts, range) = histogram(&[0.0, 1.0, 2.4, 2.6, 4.0, f64::NAN], 4).unwrap();
        assert_eq!((counts, range), (vec![1.0, 1.0, 2.0, 1.0], (0.0, 4.0)));
        // The max lands in the last bin, however many bins there are.
        let (counts, _) = histogram(&[-3.0, 7.0, 7.0], 1).unwrap();
        assert_eq!(counts, vec![3.0]);
        let (counts, _) = histogram(&[0.0, 1.0, 1.0], MAX_HISTOGRAM_BINS).unwrap();
        assert_eq!((counts[0], counts[MAX_HISTOGRAM_BINS - 1]), (1.0, 2.0));
        // Equal values, exactly or to within the axis' resolution, make one bin around them.
        let (counts, range) = histogram(&[5.0, 5.0, f64::INFINITY], 10).unwrap();
        assert_eq!((counts, range), (vec![2.0], (4.5, 5.5)));
        let (counts, range) = histogram(&[1e15, 1e15 + 0.125], 10).unwrap();
        assert_eq!(counts, vec![2.0]);
        assert!(range.0 < 1e15 && range.1 > 1e15 + 0.125);
        // Values that span more than an f64 holds have no bin width.
        assert!(matches!(
            histogram(&[-f64::MAX, f64::MAX], 3),
            Err(PlotError::Span { axis: "x", .. })
        ));
    }
}
