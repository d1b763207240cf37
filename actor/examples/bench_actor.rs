//! Runs the actor bench without the CLI: `cargo run --release -p warpzone-actor --example
//! bench_actor -- [seconds] [num_envs] [nature|tiles-mlp]`; prints the report as one JSON line.

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut opts = warpzone_actor::bench::BenchOptions::default();
    if let Some(s) = args.get(1).and_then(|s| s.parse().ok()) {
        opts.seconds = s;
    }
    if let Some(n) = args.get(2).and_then(|s| s.parse().ok()) {
        opts.num_envs = n;
    }
    if let Some(m) = args.get(3) {
        opts.models = vec![if m == "tiles-mlp" {
            warpzone_actor::bench::BenchModel::TilesMlp
        } else {
            warpzone_actor::bench::BenchModel::Nature
        }];
    }
    let rom = match warpzone_common::rom::locate(None) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    let rom = match warpzone_emu::Rom::from_bytes(&rom.bytes) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    match warpzone_actor::bench::run(&opts, &rom) {
        Ok(r) => println!("{}", serde_json::to_string(&r).unwrap_or_default()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
