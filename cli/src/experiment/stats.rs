//! The numbers of a report, computed from evaluation episodes and training-episode logs:
//! summaries (pooled over seeds and per seed), Welch's t-tests, the distance histogram and
//! learning curves binned on a common agent-step axis with a band across seeds. No I/O.

use serde::{Deserialize, Serialize};
use warpzone_actor::welch::{mean_std, welch};

/// One evaluation episode, as read from an eval report's `per_episode`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalEpisode {
    #[serde(rename = "return")]
    pub ret: f64,
    pub steps: u64,
    pub max_x: f64,
    pub flag: bool,
    /// Final x position per NES frame, as `warpzone eval` defines it.
    pub speed: f64,
}

/// One training episode: where it ended on the agent-step axis and how far it got.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainPoint {
    /// Agent steps of all actors together when the episode ended.
    pub steps: f64,
    pub max_x: f64,
    pub flag: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

impl MeanStd {
    pub fn of(x: &[f64]) -> Self {
        let (mean, std) = mean_std(x);
        MeanStd { mean, std }
    }
}

/// Statistics of a set of evaluation episodes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub episodes: usize,
    pub max_x: MeanStd,
    pub reward: MeanStd,
    /// Final x per NES frame.
    pub speed: MeanStd,
    pub flags: usize,
    pub flag_rate: f64,
    /// Largest max x of any episode.
    pub best_x: f64,
}

pub fn summarise(eps: &[EvalEpisode]) -> Summary {
    let col = |f: fn(&EvalEpisode) -> f64| eps.iter().map(f).collect::<Vec<f64>>();
    let flags = eps.iter().filter(|e| e.flag).count();
    Summary {
        episodes: eps.len(),
        max_x: MeanStd::of(&col(|e| e.max_x)),
        reward: MeanStd::of(&col(|e| e.ret)),
        speed: MeanStd::of(&col(|e| e.speed)),
        flags,
        flag_rate: if eps.is_empty() {
            f64::NAN
        } else {
            flags as f64 / eps.len() as f64
        },
        best_x: eps.iter().map(|e| e.max_x).fold(f64::NAN, f64::max),
    }
}

/// Welch's t-test of arm `a` against arm `b` on one metric.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    pub metric: &'static str,
    pub a: String,
    pub b: String,
    pub mean_a: f64,
    pub mean_b: f64,
    pub t: f64,
    pub df: f64,
    pub p_value: f64,
}

/// Every pair of arms (in the given order) on max x and on speed, episodes pooled over
/// seeds. Arms without episodes are left out.
pub fn pairwise(arms: &[(String, Vec<EvalEpisode>)]) -> Vec<Comparison> {
    let metrics: [Metric; 2] = [("max_x", |e| e.max_x), ("speed", |e| e.speed)];
    let with: Vec<&(String, Vec<EvalEpisode>)> =
        arms.iter().filter(|(_, e)| !e.is_empty()).collect();
    let mut out = Vec::new();
    for (metric, f) in metrics {
        for i in 0..with.len() {
            for j in i + 1..with.len() {
                let a: Vec<f64> = with[i].1.iter().map(f).collect();
                let b: Vec<f64> = with[j].1.iter().map(f).collect();
                let w = welch(&a, &b);
                out.push(Comparison {
                    metric,
                    a: with[i].0.clone(),
                    b: with[j].0.clone(),
                    mean_a: mean_std(&a).0,
                    mean_b: mean_std(&b).0,
                    t: w.t,
                    df: w.df,
                    p_value: w.p_value,
                });
            }
        }
    }
    out
}

/// Width of a distance-histogram bin in pixels.
pub const HIST_BIN: f64 = 256.0;
/// Bins over 0..3328: 1-1's flag is at about x = 3,160; anything further counts in the last.
pub const HIST_BINS: usize = 13;

/// Episodes per max-x bin.
pub fn histogram(xs: impl IntoIterator<Item = f64>) -> Vec<usize> {
    let mut h = vec![0; HIST_BINS];
    for x in xs {
        let i = ((x.max(0.0) / HIST_BIN) as usize).min(HIST_BINS - 1);
        h[i] += 1;
    }
    h
}

/// Label of histogram bin `i`, e.g. `256-511`, the last `3072+`.
pub fn hist_label(i: usize) -> String {
    let lo = i as f64 * HIST_BIN;
    if i + 1 == HIST_BINS {
        format!("{lo:.0}+")
    } else {
        format!("{lo:.0}-{:.0}", lo + HIST_BIN - 1.0)
    }
}

/// Orders training episodes by when they ended and places each on the agent-step axis:
/// the sum over actors of each one's latest reported step count. `episodes` holds
/// (actor id, unix ms, actor step, max x, flag).
pub fn train_points(mut episodes: Vec<(String, i64, u64, f64, bool)>) -> Vec<TrainPoint> {
    episodes.sort_by(|a, b| (a.1, &a.0, a.2).cmp(&(b.1, &b.0, b.2)));
    let mut latest: std::collections::BTreeMap<String, u64> = Default::default();
    let mut total = 0u64;
    episodes
        .into_iter()
        .map(|(actor, _, step, max_x, flag)| {
            let prev = latest.insert(actor, step).unwrap_or(0);
            // A step count never shrinks within an actor; guard against a restarted one.
            total = total + step.max(prev) - prev;
            TrainPoint {
                steps: total as f64,
                max_x,
                flag,
            }
        })
        .collect()
}

/// Means of `ys` per bin of width `width` over `(x, y)` points; a bin in which no episode
/// ended holds the previous bin's value, bins before the first and after the last point
/// are empty.
pub fn bin_series(points: &[(f64, f64)], width: f64, bins: usize) -> Vec<Option<f64>> {
    let mut sum = vec![0.0; bins];
    let mut n = vec![0usize; bins];
    let mut last = None;
    for &(x, y) in points {
        let i = ((x / width).floor().max(0.0) as usize).min(bins - 1);
        // An episode ending exactly on a bin's right edge belongs to that bin.
        let i = if i > 0 && x == i as f64 * width {
            i - 1
        } else {
            i
        };
        sum[i] += y;
        n[i] += 1;
        last = Some(last.map_or(i, |l: usize| l.max(i)));
    }
    let mut out = vec![None; bins];
    let mut prev = None;
    for i in 0..bins {
        if last.is_none_or(|l| i > l) {
            break;
        }
        if n[i] > 0 {
            prev = Some(sum[i] / n[i] as f64);
        }
        out[i] = prev;
    }
    out
}

/// Per bin, across seeds: mean, sample std, min and max of the seeds that have a value.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Band {
    pub mean: Vec<Option<f64>>,
    pub std: Vec<Option<f64>>,
    pub min: Vec<Option<f64>>,
    pub max: Vec<Option<f64>>,
    /// Seeds with a value in the bin.
    pub n: Vec<usize>,
}

pub fn band(seeds: &[Vec<Option<f64>>], bins: usize) -> Band {
    let mut b = Band::default();
    for i in 0..bins {
        let v: Vec<f64> = seeds.iter().filter_map(|s| s.get(i).copied()?).collect();
        let some = !v.is_empty();
        let (m, s) = mean_std(&v);
        b.mean.push(some.then_some(m));
        b.std.push(some.then_some(s));
        b.min
            .push(some.then(|| v.iter().copied().fold(f64::INFINITY, f64::min)));
        b.max
            .push(some.then(|| v.iter().copied().fold(f64::NEG_INFINITY, f64::max)));
        b.n.push(v.len());
    }
    b
}

/// One seed's binned curves.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedCurve {
    pub seed: u64,
    pub max_x: Vec<Option<f64>>,
    pub flag_rate: Vec<Option<f64>>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmCurve {
    pub arm: String,
    pub max_x: Band,
    pub flag_rate: Band,
    pub seeds: Vec<SeedCurve>,
}

/// Learning curves of every trained arm on one agent-step grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Curves {
    pub bins: usize,
    /// Agent steps per bin.
    pub bin_width: f64,
    /// Bin centres.
    pub x: Vec<f64>,
    pub arms: Vec<ArmCurve>,
}

/// `arms` holds, per arm, each seed's training episodes. The grid spans the longest run.
/// A named per-episode quantity that Welch's test compares.
type Metric = (&'static str, fn(&EvalEpisode) -> f64);

/// One arm's training points per seed: (arm, [(seed, points)]).
pub type ArmTraining = (String, Vec<(u64, Vec<TrainPoint>)>);

pub fn curves(arms: &[ArmTraining], bins: usize) -> Curves {
    let end = arms
        .iter()
        .flat_map(|(_, s)| s.iter().flat_map(|(_, p)| p.last().map(|p| p.steps)))
        .fold(0.0, f64::max);
    let width = if end > 0.0 { end / bins as f64 } else { 1.0 };
    let mut out = Curves {
        bins,
        bin_width: width,
        x: (0..bins).map(|i| (i as f64 + 0.5) * width).collect(),
        arms: Vec::new(),
    };
    for (arm, seeds) in arms {
        let seeds: Vec<SeedCurve> = seeds
            .iter()
            .filter(|(_, p)| !p.is_empty())
            .map(|(seed, p)| {
                let xs: Vec<(f64, f64)> = p.iter().map(|p| (p.steps, p.max_x)).collect();
                let fl: Vec<(f64, f64)> = p
                    .iter()
                    .map(|p| (p.steps, if p.flag { 1.0 } else { 0.0 }))
                    .collect();
                SeedCurve {
                    seed: *seed,
                    max_x: bin_series(&xs, width, bins),
                    flag_rate: bin_series(&fl, width, bins),
                }
            })
            .collect();
        if seeds.is_empty() {
            continue;
        }
        let mx: Vec<Vec<Option<f64>>> = seeds.iter().map(|s| s.max_x.clone()).collect();
        let fr: Vec<Vec<Option<f64>>> = seeds.iter().map(|s| s.flag_rate.clone()).collect();
        out.arms.push(ArmCurve {
            arm: arm.clone(),
            max_x: band(&mx, bins),
            flag_rate: band(&fr, bins),
            seeds,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(max_x: f64, ret: f64, speed: f64, flag: bool) -> EvalEpisode {
        EvalEpisode {
            ret,
            steps: 100,
            max_x,
            flag,
            speed,
        }
    }

    #[test]
    fn summary_is_mean_and_sample_std() {
        let s = summarise(&[ep(100.0, 1.0, 0.5, false), ep(300.0, 3.0, 1.5, true)]);
        assert_eq!(s.episodes, 2);
        assert_eq!(s.max_x.mean, 200.0);
        assert!((s.max_x.std - 141.421_356).abs() < 1e-5);
        assert_eq!(s.reward.mean, 2.0);
        assert_eq!(s.speed.mean, 1.0);
        assert_eq!((s.flags, s.flag_rate, s.best_x), (1, 0.5, 300.0));
        let e = summarise(&[]);
        assert!(e.max_x.mean.is_nan() && e.flag_rate.is_nan());
    }

    #[test]
    fn pairwise_covers_each_pair_and_metric_once() {
        let arms = vec![
            (
                "a".into(),
                vec![ep(1.0, 0.0, 1.0, false), ep(2.0, 0.0, 2.0, false)],
            ),
            (
                "b".into(),
                vec![ep(5.0, 0.0, 1.0, false), ep(6.0, 0.0, 3.0, false)],
            ),
            ("c".into(), vec![]),
            (
                "d".into(),
                vec![ep(9.0, 0.0, 1.0, false), ep(9.5, 0.0, 2.0, false)],
            ),
        ];
        let c = pairwise(&arms);
        assert_eq!(c.len(), 6, "3 pairs x 2 metrics: {c:?}");
        assert_eq!(
            (c[0].metric, c[0].a.as_str(), c[0].b.as_str()),
            ("max_x", "a", "b")
        );
        assert_eq!(c[0].mean_a, 1.5);
        assert!(c[0].t < 0.0 && c[0].p_value < 0.05, "{:?}", c[0]);
        assert!(c.iter().all(|c| c.a != "c" && c.b != "c"));
        assert_eq!(c[3].metric, "speed");
    }

    #[test]
    fn histogram_bins_of_256_with_an_open_last_bin() {
        let h = histogram([0.0, 255.0, 256.0, 3071.0, 3072.0, 5000.0, -3.0]);
        assert_eq!(h.len(), HIST_BINS);
        assert_eq!(h[0], 3);
        assert_eq!(h[1], 1);
        assert_eq!(h[11], 1);
        assert_eq!(h[12], 2);
        assert_eq!(hist_label(1), "256-511");
        assert_eq!(hist_label(12), "3072+");
    }

    #[test]
    fn train_points_sum_actor_steps_in_time_order() {
        let p = train_points(vec![
            ("b".into(), 20, 50, 7.0, false),
            ("a".into(), 10, 100, 5.0, false),
            ("a".into(), 30, 300, 9.0, true),
        ]);
        let steps: Vec<f64> = p.iter().map(|p| p.steps).collect();
        assert_eq!(steps, vec![100.0, 150.0, 350.0]);
        assert_eq!(p[0].max_x, 5.0);
        assert!(p[2].flag);
    }

    #[test]
    fn binning_averages_carries_forward_and_stops_at_the_last_episode() {
        // Width 10, 5 bins: bin 0 has 2 and 4, bin 1 none (held), bin 2 has 9, the last
        // episode ends in bin 2, so bins 3 and 4 are empty.
        let b = bin_series(&[(1.0, 2.0), (10.0, 4.0), (25.0, 9.0)], 10.0, 5);
        assert_eq!(b, vec![Some(3.0), Some(3.0), Some(9.0), None, None]);
        // Points beyond the grid land in the last bin.
        assert_eq!(bin_series(&[(99.0, 1.0)], 10.0, 2), vec![None, Some(1.0)]);
        assert_eq!(bin_series(&[], 10.0, 2), vec![None, None]);
    }

    #[test]
    fn band_across_seeds() {
        let b = band(
            &[
                vec![Some(1.0), Some(2.0), None],
                vec![Some(3.0), None, None],
            ],
            3,
        );
        assert_eq!(b.mean, vec![Some(2.0), Some(2.0), None]);
        assert_eq!(b.min, vec![Some(1.0), Some(2.0), None]);
        assert_eq!(b.max, vec![Some(3.0), Some(2.0), None]);
        assert_eq!(b.n, vec![2, 1, 0]);
        assert!((b.std[0].unwrap() - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(b.std[1], Some(0.0));
    }

    #[test]
    fn curves_share_one_grid_over_the_longest_run() {
        let pt = |steps, max_x| TrainPoint {
            steps,
            max_x,
            flag: max_x > 3000.0,
        };
        let c = curves(
            &[
                (
                    "a".into(),
                    vec![
                        (1, vec![pt(50.0, 100.0), pt(100.0, 200.0)]),
                        (2, vec![pt(40.0, 300.0), pt(200.0, 3100.0)]),
                    ],
                ),
                ("random".into(), vec![]),
            ],
            2,
        );
        assert_eq!((c.bins, c.bin_width), (2, 100.0));
        assert_eq!(c.x, vec![50.0, 150.0]);
        assert_eq!(
            c.arms.len(),
            1,
            "arms without training episodes have no curve"
        );
        let a = &c.arms[0];
        assert_eq!(a.seeds[0].max_x, vec![Some(150.0), None]);
        assert_eq!(a.seeds[1].max_x, vec![Some(300.0), Some(3100.0)]);
        assert_eq!(a.max_x.mean, vec![Some(225.0), Some(3100.0)]);
        assert_eq!(a.max_x.n, vec![2, 1]);
        assert_eq!(a.flag_rate.mean, vec![Some(0.0), Some(1.0)]);
    }
}
