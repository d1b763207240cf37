//! The `warpzone` binary: one entry point per component, plus set-up checks and benchmarks.

mod bench_neat;
mod certs;
mod config;
mod doctor;
mod env_cmd;
mod experiment;
mod ops;
mod overrides;
mod record;
mod rt;
mod run_files;
mod select_cmd;
mod self_exe;
mod services;
mod train;
mod watch;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "warpzone", version, about = "Distributed actor-learner RL for Super Mario Bros", long_about = None)]
struct Cli {
    /// Path to the Super Mario Bros ROM (default: WARPZONE_ROM, then .assets/ from set-up).
    #[arg(long, global = true, env = "WARPZONE_ROM")]
    rom: Option<PathBuf>,
    /// Serve on non-loopback addresses without a token and send the token in plaintext to
    /// other hosts (both refused otherwise); also WARPZONE_INSECURE=1. For trusted networks
    /// only.
    #[arg(long, global = true)]
    insecure: bool,
    /// Log lines as text or as one JSON object a line (also WARPZONE_LOG_FORMAT; child
    /// processes of `train` inherit it).
    #[arg(long, global = true, env = "WARPZONE_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train on one machine: replay server, learner, actors and evaluator over loopback.
    Train(train::TrainArgs),
    /// Run the prioritised replay server.
    ReplayServer(services::ReplayArgs),
    /// Run the learner and its weight service.
    Learner(services::LearnerArgs),
    /// Run an actor: vectorised envs streaming transitions to replay.
    Actor(services::ActorArgs),
    /// Evaluate a policy and write a report (`--run RUN_DIR`: a trained run as it was trained).
    Eval(services::EvalArgs),
    /// Rerun a trained run's final selection among its best-screened versions.
    Select(select_cmd::SelectArgs),
    /// Watch a trained run play: its best weights, the best episode as a GIF (and MP4 with ffmpeg).
    Play(watch::PlayArgs),
    /// Compare arms (presets, the random policy) over seeds: train, evaluate, report.
    Experiment(experiment::ExperimentArgs),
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
    /// Make a CA, a server certificate and a token for a deployment (TLS and auth).
    Certs(certs::CertsArgs),
    /// Check the set-up: ROM, libtorch, CUDA, Docker.
    Doctor,
    /// gRPC health check of a server: exits 0 when it is serving.
    Health(ops::HealthArgs),
    /// What a running system is doing: replay size and counters, learner weight version.
    Status(ops::StatusArgs),
    /// Configuration tools: print the resolved config of a preset, file and overrides.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
    /// Print a shell completion script, e.g. `warpzone completions bash > ~/.local/share/bash-completion/completions/warpzone`.
    Completions {
        /// The shell to complete for.
        shell: clap_complete::Shell,
    },
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum LogFormat {
    Text,
    Json,
}

#[derive(Subcommand, Debug)]
enum ConfigCommand {
    /// Print the resolved TOML of a preset, then --config, then --set, with every derived
    /// value filled in (`train` adds the run directory's paths and the split of the cores).
    Show(config::ConfigArgs),
    /// List the shipped presets with their first comment line.
    Presets,
}

#[derive(Subcommand, Debug)]
enum EnvCommand {
    /// Step the env with actions from a file or stdin, one JSON line per step.
    Trace(env_cmd::TraceArgs),
    /// Emulator and pipeline throughput.
    Bench(env_cmd::BenchArgs),
    /// Run a policy (random by default) or an action file and write a GIF and a PNG.
    Play(record::RecordArgs),
    /// Record an action file to a GIF and a PNG.
    Record(record::RecordArgs),
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// Replay server insert and sample rates.
    Replay(services::BenchReplayArgs),
    /// Replay server soak: actors and a sampler for minutes, then beside 1,000 idle
    /// connections; rates against the unloaded run, peak RSS, no acknowledged insert lost.
    Soak(services::BenchSoakArgs),
    /// Learner updates per second.
    Learner(services::BenchLearnerArgs),
    /// PPO learner samples per second: one epoch pass on the Nature CNN actor-critic.
    Ppo(services::BenchPpoArgs),
    /// Actor agent steps per second per core.
    Actor(services::BenchActorArgs),
    /// NEAT genome evaluations per second of one actor thread, on a generation file.
    Neat(bench_neat::BenchNeatArgs),
}

/// Prints an error chain in one line and maps it to a non-zero exit.
fn report(r: anyhow::Result<()>) -> ExitCode {
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Colour escapes only for a person at a terminal: never in log files (`train` sends its
/// children's stderr to `logs/`) and never with NO_COLOR set (<https://no-color.org>).
fn use_colour(is_terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    is_terminal && no_color.is_none_or(|v| v.is_empty())
}

fn init_logging(format: LogFormat) {
    use std::io::IsTerminal;
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let b = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Json => b.json().with_ansi(false).init(),
        LogFormat::Text => b
            .with_ansi(use_colour(
                std::io::stderr().is_terminal(),
                std::env::var_os("NO_COLOR"),
            ))
            .init(),
    }
}

fn main() -> ExitCode {
    // Before any thread starts, so every thread (libtorch's included) inherits it.
    warpzone_common::fp::flush_subnormals();
    let cli = Cli::parse();
    init_logging(cli.log_format);
    // Token and TLS apply to every server and client this process starts.
    let security = warpzone_proto::net::Security::from_env()
        .map(|s| {
            let insecure = s.is_insecure() || cli.insecure;
            s.insecure(insecure)
        })
        .and_then(warpzone_proto::net::install);
    if let Err(e) = security {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    if cli.command.reports_and_exits() {
        end_quietly_on_a_closed_pipe();
    }
    match cli.command {
        Command::Doctor => doctor::run(cli.rom.as_deref()),
        Command::Certs(a) => report(certs::run(&a)),
        Command::Health(a) => report(ops::health(&a)),
        Command::Status(a) => report(ops::status(&a)),
        Command::Config { command } => match command {
            ConfigCommand::Show(a) => report(config::show(&a)),
            ConfigCommand::Presets => report(config::list_presets()),
        },
        Command::Completions { shell } => {
            use clap::CommandFactory;
            clap_complete::generate(
                shell,
                &mut Cli::command(),
                "warpzone",
                &mut std::io::stdout(),
            );
            ExitCode::SUCCESS
        }
        Command::Train(a) => report(train::train(cli.rom.as_deref(), &a)),
        Command::ReplayServer(a) => report(services::replay_server(&a)),
        Command::Learner(a) => report(services::learner(&a)),
        Command::Actor(a) => report(services::actor(cli.rom.as_deref(), &a)),
        Command::Eval(a) => report(services::eval(cli.rom.as_deref(), &a)),
        Command::Play(a) => report(watch::play(cli.rom.as_deref(), &a)),
        Command::Select(a) => report(select_cmd::run(cli.rom.as_deref(), &a)),
        Command::Experiment(a) => report(experiment::main(cli.rom.as_deref(), &a)),
        Command::Env { command } => match command {
            EnvCommand::Trace(a) => report(env_cmd::trace(cli.rom.as_deref(), &a)),
            EnvCommand::Bench(a) => report(env_cmd::bench(cli.rom.as_deref(), &a)),
            EnvCommand::Play(a) => report(record::run(cli.rom.as_deref(), &a, false)),
            EnvCommand::Record(a) => report(record::run(cli.rom.as_deref(), &a, true)),
        },
        Command::Bench { command } => match command {
            BenchCommand::Replay(a) => report(services::bench_replay(cli.rom.as_deref(), &a)),
            BenchCommand::Soak(a) => report(services::bench_soak(&a)),
            BenchCommand::Learner(a) => report(services::bench_learner(&a)),
            BenchCommand::Ppo(a) => report(services::bench_ppo(&a)),
            BenchCommand::Actor(a) => report(services::bench_actor(cli.rom.as_deref(), &a)),
            BenchCommand::Neat(a) => report(bench_neat::bench_neat(cli.rom.as_deref(), &a)),
        },
    }
}

impl Command {
    /// Commands that print a report, a listing or progress lines: their output is what one
    /// pipes into `head`, `grep` or `jq`. `experiment` and `select` are among them although
    /// they run for long: a closed pipe already ended them (by the panic), now it ends them
    /// without one. Services, `train`, `eval` and `play` keep the ignored signal: they own
    /// children, sockets and checkpoints, and stop through their own shutdown, never by a
    /// signal from their output.
    fn reports_and_exits(&self) -> bool {
        matches!(
            self,
            Command::Doctor
                | Command::Certs(_)
                | Command::Health(_)
                | Command::Status(_)
                | Command::Config { .. }
                | Command::Completions { .. }
                | Command::Select(_)
                | Command::Experiment(_)
                | Command::Env { .. }
                | Command::Bench { .. }
        )
    }
}

/// Rust starts every program with SIGPIPE ignored, so that a write to a closed pipe returns
/// an error, and `println!` turns that error into a panic ("failed printing to stdout: Broken
/// pipe") when a reader such as `head` goes away early. For the commands above the reader
/// leaving is not an error: like other Unix tools they take the signal's default and end
/// without a word. Children inherit the default, but each `warpzone` child ignores SIGPIPE
/// again as it starts, and sockets are unaffected (the standard library sends with
/// MSG_NOSIGNAL).
fn end_quietly_on_a_closed_pipe() {
    // SAFETY: signal(2) with SIG_DFL touches no memory of this process; it only sets how the
    // kernel delivers SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(use_colour(true, None));
        assert!(!use_colour(false, None));
        assert!(!use_colour(true, Some("1".into())));
        // An empty NO_COLOR does not count, as the convention says.
        assert!(use_colour(true, Some("".into())));
    }

    #[test]
    fn the_command_line_definition_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
