//! Minimal line charts drawn into an RGB buffer and written as PNG: enough to show a
//! training curve (raw series in light colour, moving average on top), with the value range
//! and x range printed in a 3x5 pixel font. Drawn by hand to keep the dependency list short.

use std::io::Write;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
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
    let mut c = Canvas::new();
    let pts: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
    let axis = [60, 60, 60];
    c.line(
        (LEFT as f64, TOP as f64),
        (LEFT as f64, (H - BOTTOM) as f64),
        axis,
    );
    c.line(
        (LEFT as f64, (H - BOTTOM) as f64),
        ((W - RIGHT) as f64, (H - BOTTOM) as f64),
        axis,
    );
    if !pts.is_empty() {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in &pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        if y1 <= y0 {
            y1 = y0 + 1.0;
        }
        let map = |(x, y): (f64, f64)| {
            (
                LEFT as f64 + (x - x0) / (x1 - x0) * pw,
                TOP as f64 + (1.0 - (y - y0) / (y1 - y0)) * ph,
            )
        };
        for k in 1..4 {
            let gy = TOP as f64 + ph * k as f64 / 4.0;
            c.line(
                (LEFT as f64 + 1.0, gy),
                ((W - RIGHT) as f64, gy),
                [225, 225, 225],
            );
        }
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
        let line = [20, 70, 160];
        for i in 1..pts.len() {
            c.line(
                map((pts[i - 1].0, avg[i - 1])),
                map((pts[i].0, avg[i])),
                line,
            );
        }
        let txt = [30, 30, 30];
        c.text(2, TOP, &label(y1), txt);
        c.text(2, H - BOTTOM - 5, &label(y0), txt);
        c.text(LEFT, H - BOTTOM + 6, &label(x0), txt);
        let xl = label(x1);
        c.text(W - RIGHT - 4 * xl.len(), H - BOTTOM + 6, &xl, txt);
    }
    let mut enc = png::Encoder::new(out, W as u32, H as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(&c.px)?;
    w.finish()?;
    Ok(())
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
}
