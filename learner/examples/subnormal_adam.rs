//! What subnormal Adam moments cost, and what flushing them saves: the time of one Adam
//! step over the tiles-1-1 MLP's parameters (448 -> 256 -> 256 -> 5) with its moment
//! buffers at a normal value, at a subnormal one, and at the subnormal one again after
//! `warpzone_common::fp::flush_subnormals` (what every warpzone process does first).
//! Zero gradients keep the moments where they are set.
//! `cargo run --release -p warpzone-learner --example subnormal_adam -- [steps]`
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn};
use warpzone_learner::config::OptimizerConfig;
use warpzone_learner::optim::Adam;

fn per_step_us(adam: &mut Adam, grads: &[Tensor], moment: f32, steps: usize) -> f64 {
    tch::no_grad(|| {
        for (_, t) in adam.state() {
            let _ = t.shallow_clone().fill_(f64::from(moment));
        }
    });
    let t0 = Instant::now();
    for _ in 0..steps {
        adam.step(grads).expect("adam step");
    }
    t0.elapsed().as_secs_f64() * 1e6 / steps as f64
}

fn main() {
    let steps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    tch::set_num_threads(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    for (i, (rows, cols)) in [(256, 448), (256, 256), (5, 256)].into_iter().enumerate() {
        let _ = root.zeros(&format!("w{i}"), &[rows, cols]);
        let _ = root.zeros(&format!("b{i}"), &[rows]);
    }
    let mut adam = Adam::new(&vs, &OptimizerConfig::default());
    // In Adam's parameter order: by name.
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let grads: Vec<Tensor> = vars
        .iter()
        .map(|(_, p)| Tensor::zeros(p.size(), (Kind::Float, Device::Cpu)))
        .collect();
    // Subnormal f32 lies below 1.18e-38; beta2 = 0.999 keeps 1e-39 subnormal for the run.
    let normal = per_step_us(&mut adam, &grads, 1e-20, steps);
    let subnormal = per_step_us(&mut adam, &grads, 1e-39, steps);
    let flushed_ok = warpzone_common::fp::flush_subnormals();
    let flushed = per_step_us(&mut adam, &grads, 1e-39, steps);
    println!(
        "{{\"steps\": {steps}, \"normal_us\": {normal:.1}, \"subnormal_us\": {subnormal:.1}, \"subnormal_flushed_us\": {flushed:.1}, \"flush_available\": {flushed_ok}, \"slowdown\": {:.2}, \"saved\": {:.2}}}",
        subnormal / normal,
        subnormal / flushed
    );
}
