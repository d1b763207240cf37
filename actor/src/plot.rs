//! Minimal line charts drawn into an RGB buffer and written as PNG: enough to show a
//! training curve (raw series in light colour, moving average on top), with the value range
//! and x range printed in a 3x5 pixel font. Drawn by hand to keep the dependency list short.

use std::io::Write;

/// Why a chart could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// PNG encoding or writing failed.
    #[error("png: {0}")]
    Png(#[from] png::EncodingError),
}

const W: usize = 480;
const H: usize = 270;
const LEFT: usize = 44;
const RIGHT: usize = 12;
const TOP: usize = 12;
const BOTTOM: usize = 22;

struct Canvas {
    px: Vec<u8>,
}

impl Canvas {
    fn new() -> Self {
        Canvas {
            px: vec![255; W * H * 3],
        }
    }
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < W && (y as usize) < H {
            let i = (y as usize * W + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            self.set(
                (x0 + t * (x1 - x0)).round() as i64,
                (y0 + t * (y1 - y0)).round() as i64,
                c,
            );
        }
    }
    fn text(&mut self, x: usize, y: usize, s: &str, c: [u8; 3]) {
        let mut cx = x;
        for ch in s.chars() {
            if let Some(g) = glyph(ch) {
                for (row, bits) in g.iter().enumerate() {
                    for col in 0..3 {
                        if bits & (4 >> col) != 0 {
                            self.set((cx + col) as i64, (y + row) as i64, c);
                        }
                    }
                }
            }
            cx += 4;
        }
    }
}

/// 3x5 glyphs for digits and the characters number labels need.
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '-' => [0, 0, 7, 0, 0],
        '.' => [0, 0, 0, 0, 2],
        'e' => [0, 7, 7, 4, 7],
        'k' => [4, 5, 6, 5, 5],
        'M' => [5, 7, 7, 5, 5],
        // Letters for legends, drawn small-caps; upper case reads as lower case.
        'a' => [2, 5, 7, 5, 5],
        'b' => [6, 5, 6, 5, 6],
        'c' => [3, 4, 4, 4, 3],
        'd' => [6, 5, 5, 5, 6],
        'f' => [7, 4, 6, 4, 4],
        'g' => [3, 4, 5, 5, 3],
        'h' => [5, 5, 7, 5, 5],
        'i' => [7, 2, 2, 2, 7],
        'j' => [1, 1, 1, 5, 2],
        'l' => [4, 4, 4, 4, 7],
        'm' => [5, 7, 7, 5, 5],
        'n' => [6, 5, 5, 5, 5],
        'o' => [2, 5, 5, 5, 2],
        'p' => [6, 5, 6, 4, 4],
        'q' => [2, 5, 5, 6, 3],
        'r' => [6, 5, 6, 5, 5],
        's' => [3, 4, 2, 1, 6],
        't' => [7, 2, 2, 2, 2],
        'u' => [5, 5, 5, 5, 7],
        'v' => [5, 5, 5, 5, 2],
        'w' => [5, 5, 7, 7, 5],
        'x' => [5, 5, 2, 5, 5],
        'y' => [5, 5, 2, 2, 2],
        'z' => [7, 1, 2, 4, 7],
        '_' => [0, 0, 0, 0, 7],
        '+' => [0, 2, 7, 2, 0],
        '%' => [5, 1, 2, 4, 5],
        '/' => [1, 1, 2, 4, 4],
        ':' => [0, 2, 0, 2, 0],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        c if c.is_ascii_uppercase() => return glyph(c.to_ascii_lowercase()),
        _ => return None,
    })
}

fn label(v: f64) -> String {
    let a = v.abs();
    if a >= 1e7 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 1e4 {
        format!("{:.0}k", v / 1e3)
    } else if a >= 100.0 || a == 0.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

/// Moving average over the last `window` points.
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

/// Draws `points` (x, y) as a line chart with its moving average and writes a PNG.
pub fn line_chart<Wr: Write>(
    out: Wr,
    points: &[(f64, f64)],
    smooth: usize,
) -> Result<(), PlotError> {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let range = extent(pts.iter().map(|&(x, y)| (x, y, y)));
    let map = to_pixels(range);
    let mut c = Canvas::new();
    c.frame(range, "", &[]);
    let raw = [150, 185, 230];
    for w in pts.windows(2) {
        c.line(map(w[0]), map(w[1]), raw);
    }
    if pts.len() == 1 {
        let (x, y) = map(pts[0]);
        c.line((x - 2.0, y), (x + 2.0, y), raw);
    }
    let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
    let avg = moving_average(&ys, smooth);
    for i in 1..pts.len() {
        c.line(
            map((pts[i - 1].0, avg[i - 1])),
            map((pts[i].0, avg[i])),
            [20, 70, 160],
        );
    }
    write_png(out, &c)
}

/// The (x0, x1, y0, y1) ranges of points given as (x, y low, y high), widened so that
/// neither is empty; (0, 1, 0, 1) when there are no points.
fn extent(points: impl Iterator<Item = (f64, f64, f64)>) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, lo, hi) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(lo);
        y1 = y1.max(hi);
    }
    if x0 > x1 {
        return (0.0, 1.0, 0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
    }
    (x0, x1, y0, y1)
}

/// Maps data coordinates within `range` to canvas pixels inside the plot area.
fn to_pixels((x0, x1, y0, y1): (f64, f64, f64, f64)) -> impl Fn((f64, f64)) -> (f64, f64) {
    let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
    move |(x, y)| {
        (
            LEFT as f64 + (x - x0) / (x1 - x0) * pw,
            TOP as f64 + (1.0 - (y - y0) / (y1 - y0)) * ph,
        )
    }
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

/// One series of a [`band_chart`]: a line through `y` over a shaded band from `lo` to `hi`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BandSeries {
    /// Legend name (characters the 3x5 font lacks are drawn blank).
    pub label: String,
    /// (x, y, lo, hi); points with a non-finite value are skipped.
    pub points: Vec<(f64, f64, f64, f64)>,
}

impl Canvas {
    /// Mixes `c` into the pixel with weight `alpha`, so that overlapping bands stay visible.
    fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f64) {
        if x >= 0 && y >= 0 && (x as usize) < W && (y as usize) < H {
            let i = (y as usize * W + x as usize) * 3;
            for (p, &v) in self.px[i..i + 3].iter_mut().zip(&c) {
                let old = f64::from(*p);
                *p = (old + alpha * (f64::from(v) - old)).round() as u8;
            }
        }
    }

    /// Axes, grid, the value and x ranges, a title above the plot on the right, and a
    /// legend of `labels` in series colours.
    fn frame(&mut self, (x0, x1, y0, y1): (f64, f64, f64, f64), title: &str, labels: &[&str]) {
        let axis = [60, 60, 60];
        let (l, r, t, b) = (
            LEFT as f64,
            (W - RIGHT) as f64,
            TOP as f64,
            (H - BOTTOM) as f64,
        );
        for k in 1..4 {
            let gy = t + (b - t) * k as f64 / 4.0;
            self.line((l + 1.0, gy), (r, gy), [225, 225, 225]);
        }
        self.line((l, t), (l, b), axis);
        self.line((l, b), (r, b), axis);
        let txt = [30, 30, 30];
        self.text(2, TOP, &label(y1), txt);
        self.text(2, H - BOTTOM - 5, &label(y0), txt);
        self.text(LEFT, H - BOTTOM + 6, &label(x0), txt);
        let xl = label(x1);
        self.text(W - RIGHT - 4 * xl.len(), H - BOTTOM + 6, &xl, txt);
        self.text(
            W.saturating_sub(RIGHT + 4 * title.chars().count()),
            3,
            title,
            txt,
        );
        for (i, name) in labels.iter().enumerate() {
            let y = TOP + 4 + 8 * i;
            for dy in 0..5 {
                for dx in 0..5 {
                    self.set((LEFT + 6 + dx) as i64, (y + dy) as i64, series_colour(i));
                }
            }
            self.text(LEFT + 14, y, name, txt);
        }
    }
}

fn write_png<Wr: Write>(out: Wr, c: &Canvas) -> Result<(), PlotError> {
    let mut enc = png::Encoder::new(out, W as u32, H as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(&c.px)?;
    w.finish()?;
    Ok(())
}

/// Draws each series as a line over its band (e.g. the mean across seeds over their
/// min-max), one colour per series with a legend, and writes a PNG.
pub fn band_chart<Wr: Write>(out: Wr, title: &str, series: &[BandSeries]) -> Result<(), PlotError> {
    let pts: Vec<Vec<(f64, f64, f64, f64)>> = series
        .iter()
        .map(|s| {
            s.points
                .iter()
                .copied()
                .filter(|p| [p.0, p.1, p.2, p.3].iter().all(|v| v.is_finite()))
                .collect()
        })
        .collect();
    let range = extent(
        pts.iter()
            .flatten()
            .map(|&(x, y, lo, hi)| (x, y.min(lo), y.max(hi))),
    );
    let map = to_pixels(range);
    let sx = |x: f64| map((x, 0.0)).0;
    let sy = |y: f64| map((0.0, y)).1;
    let mut c = Canvas::new();
    let labels: Vec<&str> = series.iter().map(|s| s.label.as_str()).collect();
    c.frame(range, title, &labels);
    for (i, p) in pts.iter().enumerate() {
        let col = series_colour(i);
        let mut fill = |px: i64, lo: f64, hi: f64| {
            for py in sy(hi).round() as i64..=sy(lo).round() as i64 {
                c.blend(px, py, col, 0.25);
            }
        };
        if p.len() == 1 {
            for dx in -2..=2 {
                fill(sx(p[0].0).round() as i64 + dx, p[0].2, p[0].3);
            }
        }
        for (k, w) in p.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            let (ax, bx) = (sx(a.0).round() as i64, sx(b.0).round() as i64);
            // Half-open columns so that neighbouring segments do not shade one twice.
            let end = if k + 2 == p.len() { bx + 1 } else { bx };
            for px in ax..end {
                let t = if bx > ax {
                    (px - ax) as f64 / (bx - ax) as f64
                } else {
                    0.0
                };
                fill(px, a.2 + t * (b.2 - a.2), a.3 + t * (b.3 - a.3));
            }
        }
    }
    for (i, p) in pts.iter().enumerate() {
        let col = series_colour(i);
        if p.len() == 1 {
            let (x, y) = (sx(p[0].0), sy(p[0].1));
            c.line((x - 2.0, y), (x + 2.0, y), col);
        }
        for w in p.windows(2) {
            c.line((sx(w[0].0), sy(w[0].1)), (sx(w[1].0), sy(w[1].1)), col);
        }
    }
    write_png(out, &c)
}

/// Grouped bars: `series[s].1[k]` is the height of series `s` in category `k`, categories
/// evenly spaced over `x_range` (which labels the axis ends); zero-based y axis.
pub fn bar_chart<Wr: Write>(
    out: Wr,
    title: &str,
    series: &[(String, Vec<f64>)],
    x_range: (f64, f64),
) -> Result<(), PlotError> {
    let cats = series.iter().map(|s| s.1.len()).max().unwrap_or(0).max(1);
    let top = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let top = if top > 0.0 { top } else { 1.0 };
    let mut c = Canvas::new();
    let labels: Vec<&str> = series.iter().map(|s| s.0.as_str()).collect();
    c.frame((x_range.0, x_range.1, 0.0, top), title, &labels);
    let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
    let group = pw / cats as f64;
    let bar = (group * 0.8 / series.len().max(1) as f64).max(1.0);
    for (s, (_, values)) in series.iter().enumerate() {
        for (k, &v) in values.iter().enumerate() {
            if !(v.is_finite() && v > 0.0) {
                continue;
            }
            let left = LEFT as f64 + 1.0 + k as f64 * group + group * 0.1 + s as f64 * bar;
            let y = TOP as f64 + (1.0 - v / top) * ph;
            for px in left.round() as i64..(left + bar).round().max(left.round() + 1.0) as i64 {
                for py in y.round() as i64..(H - BOTTOM) as i64 {
                    c.set(px, py, series_colour(s));
                }
            }
        }
    }
    write_png(out, &c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_pngs_for_empty_single_and_many_points() {
        for pts in [
            vec![],
            vec![(0.0, 1.0)],
            (0..200)
                .map(|i| (i as f64, (i as f64).sin()))
                .collect::<Vec<_>>(),
        ] {
            let mut v = Vec::new();
            line_chart(&mut v, &pts, 10).unwrap();
            assert_eq!(&v[1..4], b"PNG");
        }
        assert_eq!(moving_average(&[1.0, 3.0, 5.0], 2), vec![1.0, 2.0, 4.0]);
    }

    fn pixels(png_bytes: &[u8]) -> Vec<u8> {
        let dec = png::Decoder::new(std::io::Cursor::new(png_bytes));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        r.next_frame(&mut buf).unwrap();
        buf
    }

    fn has_colour(px: &[u8], c: [u8; 3]) -> bool {
        px.chunks(3).any(|p| p == c)
    }

    #[test]
    fn band_chart_draws_each_series_in_its_colour() {
        let s = vec![
            BandSeries {
                label: "ddqn".into(),
                points: (0..20)
                    .map(|i| (i as f64, i as f64, i as f64 - 2.0, i as f64 + 2.0))
                    .collect(),
            },
            BandSeries {
                label: "random".into(),
                points: vec![(3.0, 1.0, 1.0, 1.0), (f64::NAN, 0.0, 0.0, 0.0)],
            },
            BandSeries::default(),
        ];
        let mut v = Vec::new();
        band_chart(&mut v, "max x", &s).unwrap();
        let px = pixels(&v);
        assert!(has_colour(&px, series_colour(0)) && has_colour(&px, series_colour(1)));
        assert!(!has_colour(&px, series_colour(3)));
        let mut v = Vec::new();
        band_chart(&mut v, "", &[]).unwrap();
        assert_eq!(&v[1..4], b"PNG");
    }

    #[test]
    fn bar_chart_draws_bars_of_every_series() {
        let mut v = Vec::new();
        bar_chart(
            &mut v,
            "share",
            &[("a".into(), vec![1.0, 0.0, 3.0]), ("b".into(), vec![2.0])],
            (0.0, 768.0),
        )
        .unwrap();
        let px = pixels(&v);
        assert!(has_colour(&px, series_colour(0)) && has_colour(&px, series_colour(1)));
        let mut v = Vec::new();
        bar_chart(&mut v, "", &[], (0.0, 1.0)).unwrap();
        assert_eq!(&v[1..4], b"PNG");
    }
}
