//! Helpers shared by the replay integration tests (included with `#[path]`, not a test).
#![allow(dead_code)]

use std::future::Future;
use std::time::{Duration, Instant};

use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use warpzone_common::nstep::StepEnd;
use warpzone_replay::ReplayConfig;
use warpzone_replay::chunk::{Chunk, Step};
use warpzone_replay::server::{ServeSummary, ServerError};

/// Pixel value of the frame at `pos` (0 = reset) of `episode`: lets tests check stacks.
pub fn value(episode: u64, pos: u64) -> u8 {
    ((episode * 37 + pos) % 251) as u8
}

/// A frame of `h` x `w` with a recognisable value and a little texture.
pub fn frame(h: usize, w: usize, v: u8) -> Vec<u8> {
    let mut f = vec![v; h * w];
    for (i, p) in f.iter_mut().enumerate().skip(1).step_by(17) {
        *p = v ^ (i as u8 & 0x0f) ^ 0x0f;
    }
    f[0] = v;
    f
}

/// The chunks of one whole episode of `len` steps on `stream`, ending with `end`.
pub fn episode_chunks(
    stream: u64,
    episode: u64,
    len: u64,
    chunk_steps: u64,
    end: StepEnd,
    h: usize,
    w: usize,
) -> Vec<Chunk> {
    let mut out = Vec::new();
    let mut step = 0;
    while step < len {
        let mut c = Chunk::new(stream, episode, step, h as u32, w as u32, episode);
        if step == 0 {
            c.set_reset_frame(&frame(h, w, value(episode, 0))).unwrap();
        }
        let stop = (step + chunk_steps).min(len);
        while step < stop {
            let last = step + 1 == len;
            c.push_step(Step {
                action: (step % 7) as u32,
                reward: 1.0,
                next_frame: &frame(h, w, value(episode, step + 1)),
                terminated: last && end == StepEnd::Terminated,
                truncated: last && end == StepEnd::Truncated,
                priority: None,
            })
            .unwrap();
            step += 1;
        }
        out.push(c);
    }
    out
}

/// Checks a stack's first pixels: consecutive positions of one episode, padding only at the
/// start. Returns the position offset of the last frame relative to the first.
pub fn check_stack(stack: &[u8], frame_len: usize, n: usize) {
    let vals: Vec<u8> = (0..n).map(|i| stack[i * frame_len]).collect();
    let mut seen_step = false;
    for pair in vals.windows(2) {
        let d = (pair[1] as i32 - pair[0] as i32).rem_euclid(251);
        assert!(d == 0 || d == 1, "stack {vals:?} is not consecutive");
        if d == 1 {
            seen_step = true;
        } else {
            assert!(
                !seen_step,
                "stack {vals:?} repeats a frame after the episode start"
            );
        }
    }
}

pub struct TestServer {
    pub addr: String,
    stop: Option<oneshot::Sender<()>>,
    handle: JoinHandle<Result<ServeSummary, ServerError>>,
}

impl TestServer {
    pub async fn start(config: ReplayConfig) -> TestServer {
        Self::start_with_metrics(config, None).await
    }

    pub async fn start_with_metrics(
        config: ReplayConfig,
        metrics: Option<TcpListener>,
    ) -> TestServer {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let (tx, rx) = oneshot::channel::<()>();
        let handle = tokio::spawn(warpzone_replay::server::serve_with(
            config,
            listener,
            metrics,
            async move {
                let _ = rx.await;
            },
        ));
        TestServer {
            addr,
            stop: Some(tx),
            handle,
        }
    }

    pub async fn stop(mut self) -> ServeSummary {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        let handle = std::mem::replace(
            &mut self.handle,
            tokio::spawn(async { Err(ServerError::Worker("stopped".into())) }),
        );
        tokio::time::timeout(Duration::from_secs(30), handle)
            .await
            .expect("server did not stop within 30 s")
            .expect("server task panicked")
            .expect("server failed")
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        // A failing test must not leave rate-limiter waiters blocking the runtime's shutdown.
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
    }
}

/// Polls `cond` until it holds, failing the test after `timeout`.
pub async fn wait_until<F, Fut>(timeout: Duration, what: &str, mut cond: F)
where
    F: FnMut() -> Fut,
    Fut: Future<Output = bool>,
{
    let start = Instant::now();
    while !cond().await {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        tokio::task::yield_now().await;
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

pub fn small_config(h: usize, w: usize) -> ReplayConfig {
    ReplayConfig {
        capacity: 100_000,
        obs: warpzone_common::batch::ObsShape {
            stack: 4,
            height: h,
            width: w,
        },
        n_step: 3,
        gamma: 0.9,
        ..Default::default()
    }
}
