//! In-process batch sources: a small prioritised replay with n-step returns (tests,
//! single-machine experiments) and a synthetic source (benchmarks). Both implement the
//! same [`BatchSource`]/[`PrioritySink`] traits as the gRPC replay adapter.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};

use warpzone_common::batch::{ObsShape, SampledBatch};
use warpzone_common::nstep::{StepEnd, n_step_return};
use warpzone_common::rng::Rng;

use crate::pipeline::{BatchSource, PrioritySink, ReplayConnector, SourceError};

/// One stored n-step transition.
#[derive(Debug, Clone)]
struct Item {
    obs: Vec<u8>,
    next_obs: Vec<u8>,
    action: u32,
    ret: f32,
    discount: f32,
    priority: f64,
    version: u64,
}

#[derive(Debug)]
struct Inner {
    shape: ObsShape,
    capacity: usize,
    alpha: f64,
    next_key: u64,
    order: VecDeque<u64>,
    items: HashMap<u64, Item>,
    max_priority: f64,
    rng: Rng,
}

/// A FIFO prioritised replay in memory. Items are keyed by an increasing u64 so a late
/// priority update for an evicted item is ignored instead of landing on its successor.
#[derive(Debug, Clone)]
pub struct MemoryReplay {
    inner: Arc<Mutex<Inner>>,
}

impl MemoryReplay {
    /// `alpha` 0 gives uniform sampling.
    pub fn new(shape: ObsShape, capacity: usize, alpha: f64, seed: u64) -> Self {
        Self {
            inner: Arc::new(Mutex::new(Inner {
                shape,
                capacity: capacity.max(1),
                alpha,
                next_key: 0,
                order: VecDeque::new(),
                items: HashMap::new(),
                max_priority: 1.0,
                rng: Rng(seed),
            })),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves plain data; keep using it.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Transitions stored (at most the capacity).
    pub fn len(&self) -> usize {
        self.lock().items.len()
    }

    /// Whether no transition is stored.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Inserts an already n-step transition at max priority; returns its key.
    pub fn insert(
        &self,
        obs: &[u8],
        action: u32,
        ret: f32,
        discount: f32,
        next_obs: &[u8],
        version: u64,
    ) -> u64 {
        let mut g = self.lock();
        let key = g.next_key;
        g.next_key += 1;
        let priority = g.max_priority;
        g.items.insert(
            key,
            Item {
                obs: obs.to_vec(),
                next_obs: next_obs.to_vec(),
                action,
                ret,
                discount,
                priority,
                version,
            },
        );
        g.order.push_back(key);
        while g.order.len() > g.capacity {
            if let Some(old) = g.order.pop_front() {
                g.items.remove(&old);
            }
        }
        key
    }

    /// Samples proportionally to priority^alpha with IS weights (N P)^-beta / max.
    pub fn sample(&self, batch: usize, beta: f64) -> SampledBatch {
        let mut g = self.lock();
        let shape = g.shape;
        let n = g.order.len();
        let mut out = SampledBatch {
            shape: Some(shape),
            ..Default::default()
        };
        if n == 0 {
            return out;
        }
        let alpha = g.alpha;
        let ps: Vec<f64> = g
            .order
            .iter()
            .map(|k| g.items[k].priority.powf(alpha))
            .collect();
        let total: f64 = ps.iter().sum();
        let mut cum = Vec::with_capacity(n);
        let mut acc = 0.0;
        for p in &ps {
            acc += p;
            cum.push(acc);
        }
        let mut weights = Vec::with_capacity(batch);
        for _ in 0..batch {
            let u = g.rng.next_f64() * total;
            let idx = cum.partition_point(|&c| c <= u).min(n - 1);
            let key = g.order[idx];
            let it = &g.items[&key];
            out.keys.push(key);
            out.obs.extend_from_slice(&it.obs);
            out.next_obs.extend_from_slice(&it.next_obs);
            out.actions.push(it.action);
            out.returns.push(it.ret);
            out.discounts.push(it.discount);
            out.policy_versions.push(it.version);
            let prob = ps[idx] / total;
            weights.push((n as f64 * prob).powf(-beta));
        }
        let max = weights.iter().cloned().fold(f64::MIN_POSITIVE, f64::max);
        out.weights = weights.iter().map(|w| (w / max) as f32).collect();
        out
    }

    /// Sets priorities of items that still exist.
    pub fn update_priorities(&self, keys: &[u64], priorities: &[f32]) {
        let mut g = self.lock();
        for (k, &p) in keys.iter().zip(priorities) {
            let p = if p.is_finite() {
                (p as f64).max(1e-6)
            } else {
                continue;
            };
            if let Some(it) = g.items.get_mut(k) {
                it.priority = p;
            }
            g.max_priority = g.max_priority.max(p);
        }
    }
}

/// Builds n-step transitions from a single actor's step stream.
#[derive(Debug)]
pub struct NStepBuilder {
    n: usize,
    gamma: f32,
    window: VecDeque<(Vec<u8>, u32, f32, StepEnd)>,
}

impl NStepBuilder {
    /// `n`-step returns (`n` raised to 1) discounted by `gamma`.
    pub fn new(n: usize, gamma: f32) -> Self {
        Self {
            n: n.max(1),
            gamma,
            window: VecDeque::new(),
        }
    }

    /// Records (obs, action, reward) leading to `next_obs`. `terminated` ends the episode
    /// without bootstrap; `truncated` ends it with bootstrap. Emits finished transitions
    /// into `replay`.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        replay: &MemoryReplay,
        obs: &[u8],
        action: u32,
        reward: f32,
        next_obs: &[u8],
        terminated: bool,
        truncated: bool,
        version: u64,
    ) {
        let end = StepEnd::from_flags(terminated, truncated);
        self.window.push_back((obs.to_vec(), action, reward, end));
        let emit = |w: &VecDeque<(Vec<u8>, u32, f32, StepEnd)>| {
            let steps: Vec<(f32, StepEnd)> = w.iter().map(|x| (x.2, x.3)).collect();
            let Some(t) = n_step_return(&steps, self.n, f64::from(self.gamma)) else {
                return;
            };
            if let Some(first) = w.front() {
                let (ret, discount) = (t.ret as f32, t.discount as f32);
                replay.insert(&first.0, first.1, ret, discount, next_obs, version);
            }
        };
        if end.ends_episode() {
            while !self.window.is_empty() {
                emit(&self.window);
                self.window.pop_front();
            }
        } else if self.window.len() == self.n {
            emit(&self.window);
            self.window.pop_front();
        }
    }
}

/// [`BatchSource`] + [`PrioritySink`] over a [`MemoryReplay`].
#[derive(Debug, Clone)]
pub struct MemorySource {
    /// The replay sampled and updated; shared, so clones see the same items.
    pub replay: MemoryReplay,
    /// Transitions per batch.
    pub batch_size: usize,
    /// Importance-sampling exponent of every sample (fixed, not annealed).
    pub beta: f64,
}

impl BatchSource for MemorySource {
    fn next_batch(&mut self) -> Result<Option<SampledBatch>, SourceError> {
        if self.replay.is_empty() {
            return Err(SourceError::Unavailable(
                "in-memory replay is empty: insert transitions before sampling".into(),
            ));
        }
        Ok(Some(self.replay.sample(self.batch_size, self.beta)))
    }
}

impl PrioritySink for MemorySource {
    fn update_priorities(&mut self, keys: &[u64], priorities: &[f32]) -> Result<(), SourceError> {
        self.replay.update_priorities(keys, priorities);
        Ok(())
    }
}

impl ReplayConnector for MemorySource {
    fn batch_source(&self, _sampler: usize) -> Result<Box<dyn BatchSource>, SourceError> {
        Ok(Box::new(self.clone()))
    }
    fn priority_sink(&self) -> Result<Box<dyn PrioritySink>, SourceError> {
        Ok(Box::new(self.clone()))
    }
}

/// Random batches of a fixed shape; batch i depends only on (seed, i), so runs that
/// consume the same number of batches see the same data. Priorities are discarded.
#[derive(Debug, Clone)]
pub struct SyntheticSource {
    /// Observation shape of every batch.
    pub shape: ObsShape,
    /// Actions are drawn uniformly from `0..num_actions`.
    pub num_actions: usize,
    /// Transitions per batch.
    pub batch_size: usize,
    /// Seed of the data; batch i depends on (seed, i) only.
    pub seed: u64,
    /// Index of the batch `next_batch` returns next.
    pub next_index: u64,
    /// Stop after this many batches (`None`: endless).
    pub limit: Option<u64>,
}

impl SyntheticSource {
    /// An endless source starting at batch 0.
    pub fn new(shape: ObsShape, num_actions: usize, batch_size: usize, seed: u64) -> Self {
        Self {
            shape,
            num_actions,
            batch_size,
            seed,
            next_index: 0,
            limit: None,
        }
    }

    /// Batch number `i`.
    pub fn batch(&self, i: u64) -> SampledBatch {
        let mut rng = Rng(self.seed ^ i.wrapping_mul(0xD6E8_FEB8_6659_FD93));
        let n = self.batch_size;
        let len = self.shape.len();
        let mut bytes = |k: usize| {
            (0..k)
                .map(|_| (rng.next_u64() >> 56) as u8)
                .collect::<Vec<u8>>()
        };
        let obs = bytes(n * len);
        let next_obs = bytes(n * len);
        let mut rng = Rng(self.seed ^ i.wrapping_add(1).wrapping_mul(0xA076_1D64_78BD_642F));
        SampledBatch {
            shape: Some(self.shape),
            keys: (0..n as u64).map(|k| i * n as u64 + k).collect(),
            obs,
            next_obs,
            actions: (0..n).map(|_| rng.below(self.num_actions) as u32).collect(),
            returns: (0..n).map(|_| rng.next_f64() as f32 * 2.0 - 1.0).collect(),
            discounts: (0..n)
                .map(|_| if rng.next_f64() < 0.1 { 0.0 } else { 0.99 })
                .collect(),
            weights: (0..n).map(|_| 0.5 + 0.5 * rng.next_f64() as f32).collect(),
            policy_versions: vec![0; n],
        }
    }
}

impl BatchSource for SyntheticSource {
    fn next_batch(&mut self) -> Result<Option<SampledBatch>, SourceError> {
        if self.limit.is_some_and(|l| self.next_index >= l) {
            return Ok(None);
        }
        let b = self.batch(self.next_index);
        self.next_index += 1;
        Ok(Some(b))
    }
}

impl PrioritySink for SyntheticSource {
    fn update_priorities(&mut self, _keys: &[u64], _priorities: &[f32]) -> Result<(), SourceError> {
        Ok(())
    }
}

impl ReplayConnector for SyntheticSource {
    fn batch_source(&self, sampler: usize) -> Result<Box<dyn BatchSource>, SourceError> {
        // Each sampler draws from its own seed stream.
        let mut s = self.clone();
        s.seed ^= (sampler as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        Ok(Box::new(s))
    }
    fn priority_sink(&self) -> Result<Box<dyn PrioritySink>, SourceError> {
        Ok(Box::new(self.clone()))
    }
}
