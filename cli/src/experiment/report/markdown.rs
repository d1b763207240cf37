//! report.md: the tables of the source studies (results pooled over seeds, per seed, Welch's
//! t-tests, the distance histogram, the learning curves, the source's numbers beside ours, the
//! runs and their commands), rendered from a [`Report`].

use super::Report;
use crate::experiment::stats::MeanStd;
use std::fmt::Write as _;

fn num(v: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{v:.prec$}")
    } else {
        "–".to_owned()
    }
}

fn ms(m: MeanStd, prec: usize) -> String {
    if m.mean.is_finite() {
        format!("{} ± {}", num(m.mean, prec), num(m.std, prec))
    } else {
        "–".to_owned()
    }
}

fn rate(flags: usize, episodes: usize) -> String {
    if episodes == 0 {
        "–".to_owned()
    } else {
        format!(
            "{flags}/{episodes} ({:.1}%)",
            100.0 * flags as f64 / episodes as f64
        )
    }
}

fn md_header(r: &Report, s: &mut String) {
    let spec = &r.spec;
    let _ = writeln!(s, "# Experiment: {}\n", r.experiment);
    if !r.description.trim().is_empty() {
        let _ = writeln!(s, "{}\n", r.description.trim());
    }
    let seeds: Vec<String> = spec.seeds.iter().map(u64::to_string).collect();
    let _ = writeln!(
        s,
        "- budget: {} of training per run; seeds {}\n- evaluation: {} episodes per run at epsilon {}, the run's export (the final selection's, else the continuous evaluator's best, else a NEAT run's genome; the checkpoint column names it); random arms play the preset's env\n- speed is the final x position per NES frame (`warpzone eval`'s definition)",
        r.budget,
        seeds.join(", "),
        spec.eval.episodes,
        spec.eval.epsilon
    );
    for m in &r.machines {
        let commit = match (&m.git_commit, m.git_dirty) {
            (Some(c), Some(true)) => format!("warpzone {c} (uncommitted changes)"),
            (Some(c), _) => format!("warpzone {c}"),
            (None, _) => "warpzone commit unknown".to_owned(),
        };
        let _ = writeln!(s, "- machine: {} cores, {}; {commit}", m.nproc, m.cpu_model);
    }
    if r.machines.len() > 1 {
        let _ = writeln!(
            s,
            "- note: the runs were made on {} different machines or commits; minute budgets are not comparable across them",
            r.machines.len()
        );
    }
    if !r.missing.is_empty() {
        let _ = writeln!(s, "- not evaluated yet: {}", r.missing.join(", "));
    }
}

fn md_results(r: &Report, s: &mut String) {
    let _ = writeln!(s, "\n## Results (pooled over seeds)\n");
    let _ = writeln!(
        s,
        "| arm | episodes | max x | reward | speed (x/frame) | flags | clears per seed | seed means of max x |\n|---|---|---|---|---|---|---|---|"
    );
    for a in &r.arms {
        let clears: Vec<String> = a
            .per_seed
            .iter()
            .map(|p| format!("seed {}: {}", p.seed, p.clears))
            .collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            a.name,
            a.pooled.episodes,
            ms(a.pooled.max_x, 0),
            ms(a.pooled.reward, 0),
            ms(a.pooled.speed, 3),
            rate(a.pooled.flags, a.pooled.episodes),
            if clears.is_empty() {
                "–".to_owned()
            } else {
                clears.join(", ")
            },
            ms(a.seed_means_max_x, 0),
        );
    }
    let _ = writeln!(s, "\n## Per seed\n");
    let _ = writeln!(
        s,
        "| arm | seed | episodes | max x | reward | speed (x/frame) | flags | best x | checkpoint | agent steps at the last training episode | training episodes (flags, best x) |\n|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for a in &r.arms {
        for p in &a.per_seed {
            let training = if p.train_episodes == 0 {
                "–".to_owned()
            } else {
                format!(
                    "{} ({}, {})",
                    p.train_episodes,
                    p.train_flags,
                    num(p.train_best_x, 0)
                )
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                a.name,
                p.seed,
                p.summary.episodes,
                ms(p.summary.max_x, 0),
                ms(p.summary.reward, 0),
                ms(p.summary.speed, 3),
                p.clears,
                num(p.summary.best_x, 0),
                p.checkpoint.as_deref().unwrap_or("–"),
                if p.train_episodes == 0 {
                    "–".to_owned()
                } else {
                    num(p.train_agent_steps, 0)
                },
                training
            );
        }
    }
}

fn md_tests_and_histogram(r: &Report, s: &mut String) {
    let _ = writeln!(
        s,
        "\n## Welch's t-tests (two-sided, episodes pooled over seeds)\n"
    );
    if r.welch.is_empty() {
        let _ = writeln!(s, "Needs two arms with evaluations.");
    } else {
        let _ = writeln!(
            s,
            "| metric | a | b | mean a | mean b | t | df | p |\n|---|---|---|---|---|---|---|---|"
        );
        for w in &r.welch {
            let prec = if w.metric == "speed" { 3 } else { 1 };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                w.metric,
                w.a,
                w.b,
                num(w.mean_a, prec),
                num(w.mean_b, prec),
                num(w.t, 3),
                num(w.df, 1),
                if w.p_value.is_finite() && w.p_value < 1e-4 {
                    format!("{:.1e}", w.p_value)
                } else {
                    num(w.p_value, 4)
                }
            );
        }
    }
    let _ = writeln!(
        s,
        "\n## Distance histogram (max x of evaluation episodes, bins of {} px)\n",
        r.histogram.bin_width
    );
    let names: Vec<&str> = r.histogram.arms.iter().map(|a| a.arm.as_str()).collect();
    let _ = writeln!(
        s,
        "| max x | {} |\n|---|{}",
        names.join(" | "),
        "---|".repeat(names.len())
    );
    for (i, l) in r.histogram.labels.iter().enumerate() {
        let cells: Vec<String> = r
            .histogram
            .arms
            .iter()
            .map(|a| format!("{} ({:.0}%)", a.counts[i], 100.0 * a.fractions[i]))
            .collect();
        let _ = writeln!(s, "| {l} | {} |", cells.join(" | "));
    }
    let _ = writeln!(s, "\n![distance histogram](histogram.png)");
}

fn md_curves(r: &Report, s: &mut String) {
    let _ = writeln!(s, "\n## Learning curves\n");
    if r.curves.arms.is_empty() {
        let _ = writeln!(s, "No training-episode logs found.");
        return;
    }
    let _ = writeln!(
        s,
        "Training episodes (with the actors' exploration) on one axis of agent steps, all actors together, in {} bins of {:.0} steps: each point is the mean over the episodes that ended in its bin (a bin without one repeats the last value); the line is the mean across seeds, the band their min-max (late bins that only the longer runs reached hold fewer seeds: `n` in report.json). Random arms are drawn flat at their evaluation mean. The binned numbers are in report.json (`curves`).\n",
        r.curves.bins, r.curves.bin_width
    );
    let _ = writeln!(
        s,
        "![max x over agent steps](curves.png)\n\n![flag rate over agent steps](curves-flags.png)"
    );
}

/// A share as a percentage without float noise: 0.0005 is "0.05%".
fn percent(f: f64) -> String {
    let p = format!("{:.3}", 100.0 * f);
    format!("{}%", p.trim_end_matches('0').trim_end_matches('.'))
}

fn md_reference(r: &Report, s: &mut String) {
    let Some(rf) = &r.reference else { return };
    let _ = writeln!(s, "\n## Beside the source ({})\n", rf.source);
    let _ = writeln!(
        s,
        "| arm | source's name | source max x | our max x | source reward | our reward | source flag rate | our flag rate | source best x | our best x | note |\n|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let pair = |m: Option<f64>, sd: Option<f64>| match (m, sd) {
        (Some(m), Some(sd)) => format!("{m} ± {sd}"),
        (Some(m), None) => m.to_string(),
        _ => "–".to_owned(),
    };
    for l in &rf.rows {
        let src = &l.source;
        let o = l.ours.as_ref();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            src.arm,
            src.label.as_deref().unwrap_or(&src.arm),
            pair(src.max_x_mean, src.max_x_std),
            o.map_or("not run".to_owned(), |o| ms(o.max_x, 1)),
            pair(src.reward_mean, src.reward_std),
            o.map_or("–".to_owned(), |o| ms(o.reward, 1)),
            src.flag_rate.map_or("–".to_owned(), percent),
            o.map_or("–".to_owned(), |o| rate(o.flags, o.episodes)),
            src.best_x.map_or("–".to_owned(), |b| b.to_string()),
            o.map_or("–".to_owned(), |o| num(o.best_x, 0)),
            src.note.as_deref().unwrap_or("")
        );
    }
}

fn md_runs(r: &Report, s: &mut String) {
    let _ = writeln!(s, "\n## Runs\n");
    let _ = writeln!(
        s,
        "| run | checkpoint | training (s) | evaluation (s) |\n|---|---|---|---|"
    );
    for run in &r.runs {
        let ck = match (&run.checkpoint, &run.checkpoint_note) {
            (Some(c), Some(n)) => format!("{c} ({n})"),
            (Some(c), None) => c.clone(),
            _ => "–".to_owned(),
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            run.run,
            ck,
            run.train_elapsed_s.map_or("–".to_owned(), |t| num(t, 0)),
            run.eval_elapsed_s.map_or("–".to_owned(), |t| num(t, 0)),
        );
    }
    let _ = writeln!(s, "\nCommands, in the order they ran:\n\n```sh");
    for run in &r.runs {
        for c in [&run.train_command, &run.eval_command]
            .into_iter()
            .flatten()
        {
            let _ = writeln!(s, "{c}");
        }
    }
    let _ = writeln!(s, "```");
}

/// The whole of report.md.
pub(super) fn render(r: &Report) -> String {
    let mut s = String::new();
    md_header(r, &mut s);
    md_results(r, &mut s);
    md_tests_and_histogram(r, &mut s);
    md_curves(r, &mut s);
    md_reference(r, &mut s);
    md_runs(r, &mut s);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentages_without_float_noise() {
        assert_eq!(percent(0.0005), "0.05%");
        assert_eq!(percent(0.005), "0.5%");
        assert_eq!(percent(1.0), "100%");
    }
}
