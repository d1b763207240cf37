//! Stand-in for `warpzone bench learner` until the CLI wires it:
//! `cargo run --release -p warpzone-learner --example bench_learner -- [cpu|cuda] [batch] [seconds] [threads]`.
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut o = warpzone_learner::bench::BenchOptions::default();
    if let Some(d) = args.get(1) {
        o.device = d.clone();
    }
    if let Some(b) = args.get(2).and_then(|b| b.parse().ok()) {
        o.batch = b;
    }
    if let Some(s) = args.get(3).and_then(|s| s.parse().ok()) {
        o.seconds = s;
    }
    o.threads = args.get(4).and_then(|t| t.parse().ok());
    o.peer_python = warpzone_learner::bench::default_peer_python();
    match warpzone_learner::bench::run(&o) {
        Ok(r) => println!("{}", serde_json::to_string(&r).unwrap_or_default()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
