//! The `warpzone` binary: one entry point per component, plus set-up checks and benchmarks.

mod doctor;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "warpzone", version, about = "Distributed actor-learner RL for Super Mario Bros", long_about = None)]
struct Cli {
    /// Path to the Super Mario Bros ROM (default: WARPZONE_ROM, then .assets/ from set-up).
    #[arg(long, global = true, env = "WARPZONE_ROM")]
    rom: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train on one machine: replay server, learner, actors and evaluator over loopback.
    Train,
    /// Run the prioritised replay server.
    ReplayServer,
    /// Run the learner and its weight service.
    Learner,
    /// Run an actor: vectorised envs streaming transitions to replay.
    Actor,
    /// Evaluate a policy and write a report.
    Eval,
    /// Environment tools: trace, bench, play, record.
    Env {
        #[command(subcommand)]
        command: EnvCommand,
    },
    /// Benchmarks of each component against its peer.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// Check the set-up: ROM, libtorch, CUDA, Docker.
    Doctor,
}

#[derive(Subcommand, Debug)]
enum EnvCommand {
    /// Step the env with actions from a file or stdin, one JSON line per step.
    Trace,
    /// Emulator and pipeline throughput.
    Bench,
    /// Run a policy or action file and write a GIF and a PNG.
    Play,
    /// Record an action file to a GIF and a PNG.
    Record,
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// Replay server insert and sample rates.
    Replay,
    /// Learner updates per second.
    Learner,
    /// Actor agent steps per second per core.
    Actor,
}

/// Subcommands whose issue has not landed yet say so instead of pretending to work.
fn not_yet(what: &str, issue: u32) -> ExitCode {
    eprintln!(
        "error: `warpzone {what}` is not available in this build yet (tracked as issue {issue}); run `warpzone doctor` to check the set-up"
    );
    ExitCode::from(2)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match cli.command {
        Command::Doctor => doctor::run(cli.rom.as_deref()),
        Command::Train => not_yet("train", 7),
        Command::ReplayServer => not_yet("replay-server", 4),
        Command::Learner => not_yet("learner", 5),
        Command::Actor => not_yet("actor", 6),
        Command::Eval => not_yet("eval", 6),
        Command::Env { command } => match command {
            EnvCommand::Trace => not_yet("env trace", 3),
            EnvCommand::Bench => not_yet("env bench", 3),
            EnvCommand::Play => not_yet("env play", 3),
            EnvCommand::Record => not_yet("env record", 3),
        },
        Command::Bench { command } => match command {
            BenchCommand::Replay => not_yet("bench replay", 4),
            BenchCommand::Learner => not_yet("bench learner", 5),
            BenchCommand::Actor => not_yet("bench actor", 6),
        },
    }
}
