//! The report's charts (PNG and SVG): the learning curves (max x and flag rate over agent steps, a band per
//! arm) and the distance histogram, drawn from a [`Report`].

use super::Report;
use crate::experiment::ExperimentError;
use crate::experiment::results::write;
use crate::experiment::spec::ArmPolicy;
use crate::experiment::stats::{HIST_BIN, HIST_BINS};
use std::path::Path;
use warpzone_plot::{self as plot, BandSeries, ChartText, Rendered};

/// Writes curves, curves-flags and histogram into `dir`, each as .png and .svg.
pub(super) fn write_charts(dir: &Path, r: &Report) -> Result<(), ExperimentError> {
    let steps = "agent steps";
    save(
        dir,
        "curves",
        plot::band_chart(
            &ChartText {
                title: "max x over agent steps",
                x: steps,
                y: "max x (mean over seeds, band min..max)",
            },
            &band_series(r, false),
        ),
    )?;
    save(
        dir,
        "curves-flags",
        plot::band_chart(
            &ChartText {
                title: "flag rate over agent steps",
                x: steps,
                y: "flag rate (mean over seeds, band min..max)",
            },
            &band_series(r, true),
        ),
    )?;
    let bars: Vec<(String, Vec<f64>)> = r
        .histogram
        .arms
        .iter()
        .map(|a| (a.arm.clone(), a.fractions.clone()))
        .collect();
    save(
        dir,
        "histogram",
        plot::bar_chart(
            &ChartText {
                title: "share of evaluation episodes by max x",
                x: "max x",
                y: "share of episodes",
            },
            &bars,
            (0.0, HIST_BIN * HIST_BINS as f64),
        ),
    )
}

fn save(
    dir: &Path,
    stem: &str,
    chart: Result<Rendered, plot::PlotError>,
) -> Result<(), ExperimentError> {
    let chart = chart.map_err(|e| ExperimentError::Plot(e.to_string()))?;
    write(&dir.join(format!("{stem}.png")), &chart.png)?;
    write(&dir.join(format!("{stem}.svg")), chart.svg.as_bytes())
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
