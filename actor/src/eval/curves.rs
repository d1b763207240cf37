//! Training curves for a report, read from the files the other components write: the
//! actors' episode logs (JSONL) and the learner's TensorBoard event files.

use std::path::PathBuf;

use super::config::CurveSources;

/// Training-curve series: (name, points).
/// Named series of (x, y) points.
pub(super) type Series = Vec<(&'static str, Vec<(f64, f64)>)>;

pub(super) fn read_curves(src: &CurveSources) -> (Series, Vec<String>) {
    let mut used = Vec::new();
    let mut reward = Vec::new();
    let mut length = Vec::new();
    let mut recs: Vec<(i64, f64, f64)> = Vec::new();
    for p in &src.episodes {
        match std::fs::read_to_string(p) {
            Ok(text) => {
                used.push(format!("episodes: {}", p.display()));
                for line in text.lines().filter(|l| !l.trim().is_empty()) {
                    // A torn last line (the actor still writing) is skipped, not an error.
                    if let Ok(r) = serde_json::from_str::<crate::stats::EpisodeRecord>(line) {
                        recs.push((r.unix_ms, r.ret, r.length as f64));
                    }
                }
            }
            Err(e) => tracing::warn!(path = %p.display(), error = %e, "cannot read episode log"),
        }
    }
    recs.sort_by_key(|r| r.0);
    for (i, r) in recs.iter().enumerate() {
        reward.push((i as f64, r.1));
        length.push((i as f64, r.2));
    }
    let mut loss = Vec::new();
    let mut q = Vec::new();
    if let Some(dir) = &src.tensorboard_dir
        && let Ok(rd) = std::fs::read_dir(dir)
    {
        {
            let mut files: Vec<PathBuf> = rd
                .filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with("events.out.tfevents"))
                })
                .collect();
            files.sort();
            for f in files {
                match warpzone_telemetry::read_events(&f) {
                    Ok(events) => {
                        used.push(format!("tensorboard: {}", f.display()));
                        for e in events {
                            for v in e.summary.map(|s| s.value).unwrap_or_default() {
                                let Some(y) = v.simple_value else { continue };
                                match v.tag.as_str() {
                                    "loss" => loss.push((e.step as f64, f64::from(y))),
                                    "mean_q" => q.push((e.step as f64, f64::from(y))),
                                    _ => {}
                                }
                            }
                        }
                    }
                    Err(e) => {
                        tracing::warn!(path = %f.display(), error = %e, "cannot read event file")
                    }
                }
            }
        }
    }
    (
        vec![
            ("reward", reward),
            ("length", length),
            ("loss", loss),
            ("mean_q", q),
        ],
        used,
    )
}
