//! `cargo run -p warpzone-env --release --example env_bench [ROM] [SECONDS]`: the same
//! measurements as `warpzone env bench`, without the rest of the workspace.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let rom = args
        .next()
        .unwrap_or_else(|| ".assets/super-mario-bros.nes".to_owned());
    let seconds: f64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3.0);
    let rom = warpzone_emu::Rom::from_bytes(&std::fs::read(&rom)?)?;
    let opts = warpzone_env::bench::BenchOptions {
        seconds,
        ..Default::default()
    };
    let r = warpzone_env::bench::run(&rom, &opts, |w| eprintln!("measuring {w}"))?;
    println!("{r:#?}");
    Ok(())
}
