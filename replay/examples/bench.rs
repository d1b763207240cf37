//! `cargo run -p warpzone-replay --release --example bench -- [seconds] [actors] [samples_per_insert]`: prints the
//! replay benchmark's JSON report. `WARPZONE_BENCH_NO_RECYCLE=1` drops every batch instead of
//! recycling its buffers.

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let mut opts = warpzone_replay::bench::BenchOptions {
        recycle: std::env::var_os("WARPZONE_BENCH_NO_RECYCLE").is_none(),
        ..Default::default()
    };
    if let Some(s) = args.next() {
        opts.duration_s = s.parse()?;
    }
    if let Some(a) = args.next() {
        opts.actors = a.parse()?;
    }
    if let Some(r) = args.next().filter(|r| r != "-") {
        opts.samples_per_insert = Some(r.parse()?);
    }
    let report = warpzone_replay::bench::run(&opts)?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
