//! `cargo run -p warpzone-replay --release --example bench -- [seconds] [actors] [samples_per_insert]`: prints the
//! replay benchmark's JSON report.

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let mut opts = warpzone_replay::bench::BenchOptions::default();
    if let Some(s) = args.next() {
        opts.duration_s = s.parse()?;
    }
    if let Some(a) = args.next() {
        opts.actors = a.parse()?;
    }
    if let Some(r) = args.next() {
        opts.samples_per_insert = Some(r.parse()?);
    }
    let report = warpzone_replay::bench::run(&opts)?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
