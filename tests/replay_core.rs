//! The sans-IO core: sum-tree selector against a naive model, sampling distribution, n-step
//! and episode boundaries, eviction, memory per transition, rate-limiter waits, and fuzzing of
//! the chunk and batch decoders.

#[path = "replay_support.rs"]
mod support;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use proptest::prelude::*;
use prost::Message;
use support::{episode_chunks, value};
use warpzone_common::batch::{ObsShape, SampledBatch};
use warpzone_common::nstep::StepEnd;
use warpzone_common::rng::Rng;
use warpzone_replay::ReplayConfig;
use warpzone_replay::batch::CompressedBatch;
use warpzone_replay::chunk::{Chunk, ChunkLimits};
use warpzone_replay::rate_limiter::RateLimiterConfig;
use warpzone_replay::selector::{Prioritized, Selector, SelectorError, SelectorKind};
use warpzone_replay::table::{InsertAck, Table, TableError};

#[derive(Debug, Clone)]
enum Op {
    Insert(f64),
    Update(usize, f64),
    Remove(usize),
    UpdateUnknown(u64),
    Sample(u64),
}

fn op() -> impl Strategy<Value = Op> {
    let prio = prop_oneof![Just(0.0), 0.0f64..100.0, 1e-6f64..1e-3];
    prop_oneof![
        3 => prio.clone().prop_map(Op::Insert),
        2 => (any::<usize>(), prio).prop_map(|(i, p)| Op::Update(i, p)),
        1 => any::<usize>().prop_map(Op::Remove),
        1 => (1_000_000u64..2_000_000).prop_map(Op::UpdateUnknown),
        3 => any::<u64>().prop_map(Op::Sample),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn prioritized_selector_matches_naive_model(ops in proptest::collection::vec(op(), 1..300), alpha in 0.0f64..1.5) {
        let mut sel = Selector::Prioritized(Prioritized::new(alpha, 4));
        let mut model: BTreeMap<u64, f64> = BTreeMap::new();
        let mut next = 0u64;
        for op in ops {
            match op {
                Op::Insert(p) => {
                    sel.insert(next, p).unwrap();
                    model.insert(next, p);
                    next += 1;
                }
                Op::Update(i, p) if !model.is_empty() => {
                    let k = *model.keys().nth(i % model.len()).unwrap();
                    sel.update(k, p).unwrap();
                    model.insert(k, p);
                }
                Op::Remove(i) if !model.is_empty() => {
                    let k = *model.keys().nth(i % model.len()).unwrap();
                    sel.remove(k).unwrap();
                    model.remove(&k);
                    prop_assert_eq!(sel.remove(k), Err(SelectorError::UnknownKey(k)));
                    prop_assert_eq!(sel.update(k, 1.0), Err(SelectorError::UnknownKey(k)));
                }
                Op::UpdateUnknown(k) => {
                    prop_assert_eq!(sel.update(k, 1.0), Err(SelectorError::UnknownKey(k)));
                }
                Op::Sample(seed) => {
                    let mut rng = Rng::new(seed);
                    let positive = model.values().any(|&p| p.powf(alpha) > 0.0);
                    match sel.sample(&mut rng) {
                        Ok(pick) => {
                            let p = model.get(&pick.key).copied();
                            prop_assert!(p.is_some(), "sampled deleted key {}", pick.key);
                            prop_assert!(p.unwrap().powf(alpha) > 0.0, "sampled zero-priority key {}", pick.key);
                            prop_assert!(pick.probability > 0.0 && pick.probability <= 1.0 + 1e-9);
                        }
                        Err(e) => {
                            prop_assert_eq!(e, SelectorError::Empty);
                            prop_assert!(!positive, "sampling failed though positive priorities exist");
                        }
                    }
                }
                _ => {}
            }
            prop_assert_eq!(sel.len(), model.len());
            if let Selector::Prioritized(p) = &sel {
                let want: f64 = model.values().map(|v| v.powf(alpha)).sum();
                prop_assert!((p.total() - want).abs() <= 1e-9 * want.max(1.0), "total {} vs model {}", p.total(), want);
                for (&k, &v) in &model {
                    let w = p.weight_of(k).unwrap();
                    prop_assert!((w - v.powf(alpha)).abs() <= 1e-12 * w.max(1.0));
                }
            }
        }
    }

    #[test]
    fn chunk_decoder_survives_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
        let limits = ChunkLimits { height: 8, width: 8, max_steps: 64, num_actions: None };
        let _ = Chunk::decode(&bytes, &limits);
    }

    #[test]
    fn chunk_decoder_survives_mutations(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..16), cut in any::<usize>()) {
        let limits = ChunkLimits { height: 8, width: 8, max_steps: 64, num_actions: None };
        let c = episode_chunks(1, 2, 5, 5, StepEnd::Terminated, 8, 8).remove(0);
        let mut bytes = c.encode();
        for (i, x) in flips {
            let i = i % bytes.len();
            bytes[i] ^= x;
        }
        bytes.truncate(cut % (bytes.len() + 1));
        if let Ok(ch) = Chunk::decode(&bytes, &limits) {
            // Whatever gets through is a well-formed chunk.
            prop_assert_eq!(ch.frames.len(), ch.actions.len());
            prop_assert!(ch.rewards.iter().all(|r| r.is_finite()));
            prop_assert_eq!(ch.reset_frame.is_some(), ch.first_step == 0);
            // Frames that pass the decoder's lz4 check really decompress.
            let mut out = vec![0u8; 64];
            for f in ch.frames.iter().chain(ch.reset_frame.iter()) {
                prop_assert!(warpzone_replay::frames::decompress_into(f, &mut out).is_ok());
            }
        }
    }

    #[test]
    fn image_encoder_round_trips_any_image(
        width in 1usize..100,
        rows in 0usize..40,
        levels in 1u8..=255,
        repeat in 0u32..4,
        seed in any::<u64>(),
    ) {
        // From noise to rows copied from the row above, as real frames mix them.
        let mut rng = Rng::new(seed);
        let mut img = vec![0u8; width * rows];
        for i in 0..img.len() {
            img[i] = if i >= width && rng.below(4) < repeat as usize {
                img[i - width]
            } else {
                (rng.below(levels as usize + 1) as u8).wrapping_mul(37)
            };
        }
        let c = warpzone_replay::frames::compress_image(&img, width);
        let mut ours = vec![0u8; img.len()];
        prop_assert!(warpzone_replay::frames::decompress_into(&c, &mut ours).is_ok());
        prop_assert_eq!(&ours, &img);
        prop_assert_eq!(lz4_flex::block::decompress(&c, img.len()).ok(), Some(img.clone()));
        prop_assert!(warpzone_replay::frames::validate(&c, img.len()).is_ok());
    }

    #[test]
    fn batch_decoder_survives_mutations(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..16)) {
        let table = table_with(ReplayConfig { selector: SelectorKind::Uniform, ..cfg(2, 1) }, 1, 12);
        let b = table.sample(4, 0.0, None, &AtomicBool::new(false)).unwrap();
        let mut bytes = b.into_proto().encode_to_vec();
        for (i, x) in flips {
            let i = i % bytes.len();
            bytes[i] ^= x;
        }
        if let Ok(p) = warpzone_proto::v1::SampleResponse::decode(bytes.as_slice()) {
            let _ = CompressedBatch::from_proto(p).decode();
        }
    }
}

#[test]
fn sampling_follows_priorities_chi_square() {
    let alpha = 0.7;
    let mut sel = Selector::new(SelectorKind::Prioritized, alpha, 16);
    let prios: Vec<f64> = (1..=10).map(|i| i as f64).collect();
    for (k, &p) in prios.iter().enumerate() {
        sel.insert(k as u64 * 3 + 100, p).unwrap();
    }
    sel.insert(7, 0.0).unwrap();
    let total: f64 = prios.iter().map(|p| p.powf(alpha)).sum();
    let draws = 200_000;
    let mut counts = vec![0u64; prios.len()];
    let mut rng = Rng::new(42);
    for _ in 0..draws {
        let pick = sel.sample(&mut rng).unwrap();
        assert_ne!(pick.key, 7, "zero-priority item was sampled");
        counts[((pick.key - 100) / 3) as usize] += 1;
    }
    let chi2: f64 = counts
        .iter()
        .zip(&prios)
        .map(|(&c, &p)| {
            let e = draws as f64 * p.powf(alpha) / total;
            (c as f64 - e).powi(2) / e
        })
        .sum();
    // 9 degrees of freedom: p = 0.001 is at 27.9; 60 is generous yet catches any real skew.
    assert!(chi2 < 60.0, "chi-square {chi2} for counts {counts:?}");
}

fn cfg(stack: usize, n: u32) -> ReplayConfig {
    ReplayConfig {
        capacity: 10_000,
        obs: ObsShape {
            stack,
            height: 4,
            width: 4,
        },
        n_step: n,
        gamma: 0.5,
        selector: SelectorKind::Fifo,
        max_times_sampled: 1,
        rate_limiter: RateLimiterConfig {
            min_size: 1,
            ..Default::default()
        },
        ..Default::default()
    }
}

fn table_with(config: ReplayConfig, episodes: u64, len: u64) -> Table {
    let t = Table::new(&config);
    let never = AtomicBool::new(false);
    for e in 0..episodes {
        for c in episode_chunks(0, e, len, 3, StepEnd::Terminated, 4, 4) {
            t.insert(c, &never).unwrap();
        }
    }
    t
}

/// Reads every item in key order (FIFO selector, sampled out once).
fn drain(t: &Table) -> SampledBatch {
    let n = t.info().size as usize;
    t.sample(
        n,
        0.0,
        Some(Duration::from_secs(5)),
        &AtomicBool::new(false),
    )
    .unwrap()
    .decode()
    .unwrap()
}

fn first_pixels(b: &SampledBatch, obs: &[u8], i: usize) -> Vec<u8> {
    let s = b.shape.unwrap();
    (0..s.stack)
        .map(|j| obs[i * s.len() + j * s.frame_len()])
        .collect()
}

#[test]
fn n_step_transitions_respect_termination_and_padding() {
    let gamma = 0.5f32;
    let t = table_with(cfg(3, 2), 1, 4);
    let b = drain(&t);
    assert_eq!(b.len(), 4, "one transition per step");
    let v = |p| value(0, p);
    // Step 0: obs [r, r, r] padded with the reset frame, next obs at position 2.
    assert_eq!(first_pixels(&b, &b.obs, 0), vec![v(0), v(0), v(0)]);
    assert_eq!(first_pixels(&b, &b.next_obs, 0), vec![v(0), v(1), v(2)]);
    assert_eq!(b.returns[0], 1.0 + gamma);
    assert_eq!(b.discounts[0], gamma * gamma);
    // Step 2: two steps left (2, 3), the last terminates: no bootstrap.
    assert_eq!(first_pixels(&b, &b.obs, 2), vec![v(0), v(1), v(2)]);
    assert_eq!(first_pixels(&b, &b.next_obs, 2), vec![v(2), v(3), v(4)]);
    assert_eq!(b.discounts[2], 0.0);
    // Step 3: the terminal step alone; next obs is the real last frame.
    assert_eq!(b.returns[3], 1.0);
    assert_eq!(b.discounts[3], 0.0);
    assert_eq!(first_pixels(&b, &b.next_obs, 3), vec![v(2), v(3), v(4)]);
    assert_eq!(b.actions, vec![0, 1, 2, 3]);
}

#[test]
fn truncation_bootstraps_with_gamma_to_the_k() {
    let t = Table::new(&cfg(2, 3));
    let never = AtomicBool::new(false);
    for c in episode_chunks(0, 5, 2, 2, StepEnd::Truncated, 4, 4) {
        t.insert(c, &never).unwrap();
    }
    let b = drain(&t);
    assert_eq!(b.len(), 2);
    assert_eq!(b.discounts, vec![0.25, 0.5]);
    assert_eq!(b.returns, vec![1.5, 1.0]);
}

#[test]
fn stacks_never_cross_episodes_and_streams_interleave() {
    let t = Table::new(&cfg(4, 3));
    let never = AtomicBool::new(false);
    let a = episode_chunks(1, 10, 6, 2, StepEnd::Terminated, 4, 4);
    let b = episode_chunks(1, 11, 6, 4, StepEnd::Truncated, 4, 4);
    let c = episode_chunks(2, 12, 9, 3, StepEnd::Terminated, 4, 4);
    let mut cs = c.into_iter();
    for ch in a.into_iter().chain(b) {
        t.insert(ch, &never).unwrap();
        if let Some(x) = cs.next() {
            t.insert(x, &never).unwrap();
        }
    }
    for x in cs {
        t.insert(x, &never).unwrap();
    }
    let batch = drain(&t);
    assert_eq!(batch.len(), 6 + 6 + 9);
    let s = batch.shape.unwrap();
    for i in 0..batch.len() {
        support::check_stack(&batch.obs[i * s.len()..], s.frame_len(), s.stack);
        support::check_stack(&batch.next_obs[i * s.len()..], s.frame_len(), s.stack);
        let ep = batch.policy_versions[i];
        // Every frame of the stack belongs to the transition's own episode.
        let first = batch.obs[i * s.len()];
        let pos = (first as i64 - value(ep, 0) as i64).rem_euclid(251);
        assert!(pos <= 9, "frame {first} is not from episode {ep}");
    }
    assert_eq!(t.info().open_streams, 0);
    assert_eq!(t.info().frames, 0, "sampled-out items free every frame");
}

#[test]
fn restarting_an_episode_abandons_pending_steps() {
    let t = Table::new(&cfg(2, 3));
    let never = AtomicBool::new(false);
    let mut a = episode_chunks(3, 1, 10, 5, StepEnd::Terminated, 4, 4);
    t.insert(a.remove(0), &never).unwrap(); // 5 steps: steps 0..=2 complete, 3 and 4 pending
    for c in episode_chunks(3, 2, 4, 4, StepEnd::Terminated, 4, 4) {
        t.insert(c, &never).unwrap();
    }
    let info = t.info();
    assert_eq!(info.abandoned_steps, 2);
    assert_eq!(info.size, 3 + 4);
    // The old episode cannot continue.
    let err = t.insert(a.remove(0), &never).unwrap_err();
    assert!(matches!(err, TableError::UnknownStream { .. }), "{err}");
}

#[test]
fn out_of_order_chunks_are_refused_without_losing_state() {
    let t = Table::new(&cfg(2, 1));
    let never = AtomicBool::new(false);
    let mut cs = episode_chunks(0, 0, 9, 3, StepEnd::Terminated, 4, 4);
    t.insert(cs.remove(0), &never).unwrap();
    let skipped = cs.remove(1);
    let err = t.insert(skipped, &never).unwrap_err();
    assert!(
        err.to_string().contains("expects episode 0 from step 3"),
        "{err}"
    );
    t.insert(cs.remove(0), &never).unwrap();
    assert_eq!(t.info().size, 6);
}

#[test]
fn exact_resends_are_acknowledged_and_stored_once() {
    let t = Table::new(&cfg(2, 3));
    let never = AtomicBool::new(false);
    let cs = episode_chunks(4, 1, 9, 3, StepEnd::Terminated, 4, 4);
    let first = t.insert(cs[0].clone(), &never).unwrap();
    assert!(!first.duplicate);
    // A resent first chunk must not restart the open episode.
    let again = t.insert(cs[0].clone(), &never).unwrap();
    assert_eq!(
        again,
        InsertAck {
            items_created: 0,
            duplicate: true,
            ..first
        }
    );
    let second = t.insert(cs[1].clone(), &never).unwrap();
    assert_eq!((second.next_step, second.duplicate), (6, false));
    let frames_before = t.info().frames;
    for c in [&cs[1], &cs[0], &cs[1]] {
        let ack = t.insert(c.clone(), &never).unwrap();
        assert!(ack.duplicate, "{ack:?}");
        assert_eq!(ack.next_step, c.end_step());
    }
    assert_eq!(t.info().frames, frames_before, "a resend stored frames");

    // Other content claiming stored steps is no resend.
    let mut forged = cs[1].clone();
    forged.rewards[0] = 5.0;
    let err = t.insert(forged, &never).unwrap_err();
    assert!(matches!(err, TableError::OutOfOrder { .. }), "{err}");

    // The episode goes on where it was, and a resend of its last chunk after it ended is
    // acknowledged too.
    let last = t.insert(cs[2].clone(), &never).unwrap();
    assert!(!last.duplicate);
    assert!(t.insert(cs[2].clone(), &never).unwrap().duplicate);
    let info = t.info();
    assert_eq!(info.duplicate_chunks, 5);
    assert_eq!(info.abandoned_steps, 0);
    assert_eq!(info.size, 9, "every step once");
    let b = drain(&t);
    let mut keys = b.keys.clone();
    keys.dedup();
    assert_eq!(keys.len(), 9);
    // Step t's obs ends at position t (the frame before it): each step appears exactly once.
    let ends: Vec<u8> = (0..9).map(|i| first_pixels(&b, &b.obs, i)[1]).collect();
    let want: Vec<u8> = (0..9).map(|p| value(1, p)).collect();
    assert_eq!(ends, want);
}

#[test]
fn fifo_eviction_at_capacity_and_key_checks_in_updates() {
    let config = ReplayConfig {
        capacity: 10,
        max_times_sampled: 0,
        selector: SelectorKind::Prioritized,
        ..cfg(2, 1)
    };
    let t = table_with(config, 3, 10);
    let info = t.info();
    assert_eq!(info.size, 10);
    assert_eq!(info.evictions_total, 20);
    let out = t.update_priorities(&[0, 25], &[2.0, 3.0]).unwrap();
    assert_eq!((out.updated, out.skipped_removed), (1, 1));
    let err = t.update_priorities(&[29, 30], &[1.0, 1.0]).unwrap_err();
    assert_eq!(
        err,
        TableError::UnknownKey {
            key: 30,
            next_key: 30
        }
    );
    assert!(matches!(
        t.update_priorities(&[29], &[f64::NAN]),
        Err(TableError::BadPriority { .. })
    ));
    let b = t.sample(64, 1.0, None, &AtomicBool::new(false)).unwrap();
    assert!(
        b.keys.iter().all(|&k| (20..30).contains(&k)),
        "evicted keys sampled: {:?}",
        b.keys
    );
    let max = b.weights.iter().cloned().fold(0.0f32, f32::max);
    assert_eq!(max, 1.0);
    assert!(b.weights.iter().all(|&w| w > 0.0 && w <= 1.0));
}

#[test]
fn mario_frames_fit_a_million_transitions_in_8_gb_and_budget_is_enforced() {
    let shape = ObsShape {
        stack: 4,
        height: 84,
        width: 84,
    };
    let config = ReplayConfig {
        capacity: 100_000,
        obs: shape,
        ..Default::default()
    };
    let t = Table::new(&config);
    let never = AtomicBool::new(false);
    let mut x = 0;
    for e in 0..10u64 {
        let mut step = 0;
        while step < 500 {
            let mut c = Chunk::new(0, e, step, 84, 84, 0);
            if step == 0 {
                c.set_reset_frame(&warpzone_replay::bench::synthetic_frame(84, 84, x, 40))
                    .unwrap();
            }
            for _ in 0..50 {
                x += 2;
                let f =
                    warpzone_replay::bench::synthetic_frame(84, 84, x, 40 + (step as usize % 30));
                step += 1;
                c.push_step(warpzone_replay::chunk::Step {
                    action: 0,
                    reward: 0.0,
                    next_frame: &f,
                    terminated: step == 500,
                    truncated: false,
                    priority: None,
                })
                .unwrap();
            }
            t.insert(c, &never).unwrap();
        }
    }
    let info = t.info();
    assert_eq!(info.size, 5000);
    let per = info.bytes_per_transition();
    assert!(
        per * 1e6 < 8e9,
        "{per} bytes per transition would not fit 1 M in 8 GB"
    );

    let budget = info.bytes / 2;
    let small = ReplayConfig {
        byte_budget: budget,
        ..config
    };
    let t2 = Table::new(&small);
    let snap = t.snapshot(1000);
    t2.restore(snap).unwrap();
    let i2 = t2.info();
    assert!(
        i2.bytes <= budget,
        "{} bytes over a budget of {budget}",
        i2.bytes
    );
    assert!(i2.size > 0 && i2.size < 5000);
}

#[test]
fn rate_limiter_waits_time_out_and_close_cancels() {
    let config = ReplayConfig {
        rate_limiter: RateLimiterConfig {
            min_size: 5,
            ..Default::default()
        },
        ..cfg(2, 1)
    };
    let t = Arc::new(table_with(config, 1, 3));
    let err = t
        .sample(
            1,
            0.0,
            Some(Duration::from_millis(20)),
            &AtomicBool::new(false),
        )
        .unwrap_err();
    match &err {
        TableError::Timeout { reason, .. } => assert!(reason.contains("min_size is 5"), "{reason}"),
        other => panic!("expected a timeout, got {other}"),
    }
    assert!(t.info().sample_blocked > Duration::ZERO);
    let waiter = {
        let t = t.clone();
        std::thread::spawn(move || t.sample(1, 0.0, None, &AtomicBool::new(false)))
    };
    t.close();
    assert_eq!(waiter.join().unwrap().unwrap_err(), TableError::Closed);
    let cancelled = AtomicBool::new(true);
    let t3 = table_with(cfg(2, 1), 0, 0);
    assert_eq!(
        t3.sample(1, 0.0, None, &cancelled).unwrap_err(),
        TableError::Cancelled
    );
}

/// A table config whose rate limiter lets about one insert in per sample, after 2 items.
fn one_sample_per_insert() -> ReplayConfig {
    ReplayConfig {
        selector: SelectorKind::Uniform,
        max_times_sampled: 0,
        rate_limiter: RateLimiterConfig {
            min_size: 2,
            samples_per_insert: Some(1.0),
            error_buffer: 2.0,
        },
        ..cfg(2, 1)
    }
}

#[test]
fn samples_per_insert_holds_inserts_back_until_samples_come() {
    let config = one_sample_per_insert();
    let t = Arc::new(Table::new(&config));
    let chunks = episode_chunks(0, 0, 40, 1, StepEnd::Terminated, 4, 4);
    let inserter = {
        let t = t.clone();
        std::thread::spawn(move || {
            let never = AtomicBool::new(false);
            for c in chunks {
                t.insert(c, &never).unwrap();
            }
        })
    };
    // Each sample of one lets about one more insert in; 40 inserts need ~36 samples.
    let mut sampled = 0;
    while !inserter.is_finished() {
        let info = t.info();
        let limit = 2 + 2 + info.samples_total;
        assert!(
            info.inserts_total <= limit + 1,
            "{} inserts ran ahead of {} samples",
            info.inserts_total,
            info.samples_total
        );
        if t.sample(
            1,
            0.0,
            Some(Duration::from_secs(10)),
            &AtomicBool::new(false),
        )
        .is_ok()
        {
            sampled += 1;
        }
        assert!(sampled < 1000, "inserter never finished");
    }
    inserter.join().unwrap();
    assert_eq!(t.info().inserts_total, 40);
    assert!(sampled >= 30);
}

#[test]
fn try_insert_stores_without_waiting_and_hands_back_what_would_wait() {
    let config = one_sample_per_insert();
    let t = Table::new(&config);
    let chunks = episode_chunks(0, 0, 40, 1, StepEnd::Terminated, 4, 4);
    let mut stored = 0;
    let held = loop {
        let c = chunks[stored].clone();
        match t.try_insert(c).unwrap() {
            Ok(ack) => {
                assert!(!ack.duplicate);
                stored += 1;
            }
            Err(back) => break back,
        }
        assert!(stored < 20, "the rate limiter never held an insert back");
    };
    // Handed back whole, and nothing of it stored.
    assert_eq!(held, chunks[stored]);
    let before = t.info();
    assert!(t.try_insert(held.clone()).unwrap().is_err());
    assert_eq!(t.info().inserts_total, before.inserts_total);
    // A resend of a stored chunk is acknowledged even while inserts are held back.
    let dup = t.try_insert(chunks[stored - 1].clone()).unwrap().unwrap();
    assert!(dup.duplicate);
    // A sample lets the held chunk in, as it would a waiting insert.
    t.sample(
        1,
        0.0,
        Some(Duration::from_secs(5)),
        &AtomicBool::new(false),
    )
    .unwrap();
    let ack = t.try_insert(held).unwrap().unwrap();
    assert!(!ack.duplicate);
    assert!(t.info().inserts_total > before.inserts_total);
    // Bad chunks are refused as by insert.
    let mut bad = chunks[stored + 1].clone();
    bad.width = 5;
    assert!(matches!(t.try_insert(bad), Err(TableError::Shape { .. })));
    t.close();
    assert!(matches!(
        t.try_insert(chunks[stored + 1].clone()),
        Err(TableError::Closed)
    ));
}

/// A fresh table that stored `chunks`.
fn table_fed(config: &ReplayConfig, chunks: &[Chunk]) -> Table {
    let t = Table::new(config);
    for c in chunks {
        t.insert(c.clone(), &AtomicBool::new(false)).unwrap();
    }
    t
}

/// Chunks of three streams, split at a checkpoint: two episodes mid-way (one with initial
/// priorities), one that ended before it.
fn split_streams() -> (Vec<Chunk>, Vec<Chunk>) {
    let mut s1 = episode_chunks(1, 20, 10, 3, StepEnd::Terminated, 4, 4);
    let mut s2 = episode_chunks(2, 21, 7, 2, StepEnd::Truncated, 4, 4);
    for (i, c) in s2.iter_mut().enumerate() {
        c.priorities = Some((0..c.len()).map(|k| 0.5 + (i * 2 + k) as f32).collect());
    }
    let s3 = episode_chunks(3, 22, 4, 4, StepEnd::Terminated, 4, 4);
    let after = vec![s1.remove(2), s2.remove(2), s1.remove(2), s2.remove(2)];
    let before = [s1, s2, s3].concat();
    (before, after)
}

#[test]
fn open_streams_survive_a_checkpoint_and_continue_like_a_never_restarted_table() {
    let config = cfg(3, 3);
    let never = AtomicBool::new(false);
    let (before, after) = split_streams();
    let reference = Table::new(&config);
    let first = Table::new(&config);
    for c in &before {
        let a = reference.insert(c.clone(), &never).unwrap();
        assert_eq!(first.insert(c.clone(), &never).unwrap(), a);
    }
    let held = first.info();
    assert_eq!(held.open_streams, 2);

    let dir = tempfile::tempdir().unwrap();
    let snap = first.snapshot(2);
    assert_eq!(snap.streams.len(), 2);
    let pending: usize = snap.streams.iter().map(|s| s.pending.len()).sum();
    assert_eq!(pending, 2 + 2, "n-1 steps of each open episode are pending");
    let written = warpzone_replay::checkpoint::write(dir.path(), &snap).unwrap();
    assert_eq!(written.streams, 2);
    let read = warpzone_replay::checkpoint::read(dir.path())
        .unwrap()
        .unwrap();
    assert_eq!(read, snap);

    let restored = Table::new(&config);
    let report = restored.restore(read).unwrap();
    assert_eq!((report.streams, report.skipped_streams), (2, 0));
    let info = restored.info();
    assert_eq!((info.open_streams, info.restored_streams), (2, 2));
    // Window frames hold their references: same frames, same bytes as the live table.
    assert_eq!((info.frames, info.bytes), (held.frames, held.bytes));
    // And it snapshots back to what it was restored from.
    let again = restored.snapshot(1000);
    assert_eq!(
        (&again.streams, &again.recent),
        (&snap.streams, &snap.recent)
    );
    assert_eq!(again.items, snap.items);

    // Resends of chunks stored before the checkpoint are recognised, an ended episode's too.
    for c in [&before[1], &before[3], &before[before.len() - 1]] {
        let ack = restored.insert(c.clone(), &never).unwrap();
        assert!(ack.duplicate, "{ack:?}");
        assert!(reference.insert(c.clone(), &never).unwrap().duplicate);
    }
    // The continuation makes exactly the items a never-restarted table makes.
    for c in &after {
        let want = reference.insert(c.clone(), &never).unwrap();
        let got = restored.insert(c.clone(), &never).unwrap();
        assert_eq!(got, want);
    }
    let (ri, ti) = (reference.info(), restored.info());
    assert_eq!(
        (ti.size, ti.next_key, ti.open_streams),
        (ri.size, ri.next_key, 0)
    );
    assert_eq!(ti.abandoned_steps, 0);
    let (want, got) = (drain(&reference), drain(&restored));
    assert_eq!(got.len(), 10 + 7 + 4);
    assert_eq!(got.keys, want.keys);
    assert_eq!(got.actions, want.actions);
    assert_eq!(got.returns, want.returns);
    assert_eq!(got.discounts, want.discounts);
    assert_eq!(got.policy_versions, want.policy_versions);
    assert!(
        got.obs == want.obs && got.next_obs == want.next_obs,
        "stacks differ"
    );
    // Every reference taken at the restore was given back: sampled out, nothing is left.
    assert_eq!(restored.info().frames, 0);
}

#[test]
fn without_its_streams_a_restored_table_refuses_their_continuations() {
    // What a format 1 checkpoint restores: items and frames only.
    let config = cfg(3, 3);
    let never = AtomicBool::new(false);
    let (before, after) = split_streams();
    let first = table_fed(&config, &before);
    let mut snap = first.snapshot(1000);
    snap.streams.clear();
    snap.recent.clear();
    let restored = Table::new(&config);
    let report = restored.restore(snap).unwrap();
    assert_eq!(report.streams, 0);
    assert_eq!(restored.info().frames, {
        // Only the items' frames are kept.
        let t = Table::new(&config);
        let mut s = first.snapshot(1000);
        s.streams.clear();
        t.restore(s).unwrap();
        t.info().frames
    });
    let err = restored.insert(after[0].clone(), &never).unwrap_err();
    assert!(matches!(err, TableError::UnknownStream { .. }), "{err}");
    // A resend is not recognised either: it claims steps of an episode the table lacks.
    let err = restored.insert(before[1].clone(), &never).unwrap_err();
    assert!(matches!(err, TableError::UnknownStream { .. }), "{err}");
}

#[test]
fn a_restored_stream_missing_a_frame_is_skipped_but_its_records_kept() {
    let config = cfg(3, 3);
    let never = AtomicBool::new(false);
    let (before, after) = split_streams();
    let first = table_fed(&config, &before);
    let mut snap = first.snapshot(1000);
    let victim = snap.streams[0].stream_id;
    let last = *snap.streams[0].window.last().unwrap();
    snap.frames.retain(|(id, _)| *id != last);
    let restored = Table::new(&config);
    let report = restored.restore(snap).unwrap();
    assert_eq!((report.streams, report.skipped_streams), (1, 1));
    assert_eq!(restored.info().open_streams, 1);
    let c = after.iter().find(|c| c.stream_id == victim).unwrap();
    let err = restored.insert(c.clone(), &never).unwrap_err();
    assert!(matches!(err, TableError::UnknownStream { .. }), "{err}");
    // Its records are kept: a resend of a stored chunk is acknowledged, not stored twice.
    let frames = restored.info().frames;
    let resend = before.iter().find(|c| c.stream_id == victim).unwrap();
    assert!(restored.insert(resend.clone(), &never).unwrap().duplicate);
    assert_eq!(restored.info().frames, frames);
    let other = after.iter().find(|c| c.stream_id != victim).unwrap();
    assert!(restored.insert(other.clone(), &never).is_ok());
}

/// A checkpoint frame that does not decode to one frame of the table's shape is left out on
/// restore, with every item that needs it; what is restored samples and decodes cleanly.
#[test]
fn restore_leaves_out_frames_that_do_not_decode() {
    let config = cfg(2, 1);
    let t = table_with(config.clone(), 3, 6);
    let mut snap = t.snapshot(1000);
    let items = snap.items.len() as u64;
    // One frame that decodes to the wrong size, one that is not lz4 at all.
    snap.frames[0].1 = warpzone_replay::frames::compress(&[7u8; 15]);
    snap.frames[1].1 = bytes::Bytes::from_static(&[0xff; 9]);
    let restored = Table::new(&config);
    let report = restored.restore(snap).unwrap();
    assert_eq!(report.bad_frames, 2);
    assert!(
        report.skipped > 0 && report.items + report.skipped == items,
        "{report:?}"
    );
    let n = restored.info().size as usize;
    assert_eq!(n as u64, report.items);
    let batch = restored
        .sample(
            n,
            0.0,
            Some(Duration::from_secs(5)),
            &AtomicBool::new(false),
        )
        .unwrap();
    batch.decode().unwrap();
}

#[test]
fn a_giant_sample_holds_the_table_lock_per_slice_not_for_the_whole_batch() {
    let config = ReplayConfig {
        selector: SelectorKind::Uniform,
        max_times_sampled: 0,
        ..cfg(4, 1)
    };
    // 100 episodes of 30 steps: 3,000 transitions to pick the batch from.
    let t = table_with(config, 100, 30);
    let never = AtomicBool::new(false);
    let max = warpzone_replay::table::MAX_BATCH;
    let b = t.sample(max, 0.0, None, &never).unwrap();
    assert_eq!(b.keys.len(), max);
    // Held for the whole batch this would be 16,384.
    assert_eq!(t.info().sample_longest_hold, 1024);
    // A small batch fits in one hold.
    let u = table_with(cfg(4, 1), 2, 30);
    u.sample(40, 0.0, None, &never).unwrap();
    assert_eq!(u.info().sample_longest_hold, 40);
}
