//! The report's PNGs: the learning curves (max x and flag rate over agent steps, a band per
//! arm) and the distance histogram, drawn from a [`Report`].

use super::Report;
use crate::experiment::ExperimentError;
use crate::experiment::results::write;
use crate::experiment::spec::ArmPolicy;
use crate::experiment::stats::{HIST_BIN, HIST_BINS};
use std::path::Path;
use warpzone_actor::plot::{self, BandSeries};

/// Writes curves.png, curves-flags.png and histogram.png into `dir`.
pub(super) fn write_pngs(dir: &Path, r: &Report) -> Result<(), ExperimentError> {
    png(dir, "curves.png", |b| {
        plot::band_chart(b, "max x over agent steps", &band_series(r, false))
    })?;
    png(dir, "curves-flags.png", |b| {
        plot::band_chart(b, "flag rate over agent steps", &band_series(r, true))
    })?;
    let bars: Vec<(String, Vec<f64>)> = r
        .histogram
        .arms
        .iter()
        .map(|a| (a.arm.clone(), a.fractions.clone()))
        .collect();
    png(dir, "histogram.png", |b| {
        plot::bar_chart(
            b,
            "share of evaluation episodes by max x",
            &bars,
            (0.0, HIST_BIN * HIST_BINS as f64),
        )
    })
}

fn png(
    dir: &Path,
    name: &str,
    draw: impl FnOnce(&mut Vec<u8>) -> Result<(), plot::PlotError>,
) -> Result<(), ExperimentError> {
    let mut buf = Vec::new();
    draw(&mut buf).map_err(|e| ExperimentError::Plot(e.to_string()))?;
    write(&dir.join(name), &buf)
}

/// One band series per trained arm, plus each random arm flat at its evaluation mean.
fn band_series(r: &Report, flags: bool) -> Vec<BandSeries> {
    let c = &r.curves;
    let mut out: Vec<BandSeries> = c
        .arms
        .iter()
        .map(|a| {
            let b = if flags { &a.flag_rate } else { &a.max_x };
            let points = (0..c.bins)
                .filter_map(|i| Some((c.x[i], b.mean[i]?, b.min[i]?, b.max[i]?)))
                .collect();
            BandSeries {
                label: a.arm.clone(),
                points,
            }
        })
        .collect();
    let end = c.x.last().map_or(1.0, |x| x + c.bin_width / 2.0);
    for a in r.arms.iter().filter(|a| a.policy == ArmPolicy::Random) {
        let y = if flags {
            a.pooled.flag_rate
        } else {
            a.pooled.max_x.mean
        };
        if y.is_finite() && !c.arms.is_empty() {
            out.push(BandSeries {
                label: format!("{} (eval)", a.name),
                points: vec![(0.0, y, y, y), (end, y, y, y)],
            });
        }
    }
    out
}
