//! The `mrta` command line. Each command lives in its own file under `cli/`; this file only
//! parses and dispatches, and turns failures into exit codes.

mod cli;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use cli::Failure;

#[derive(Parser)]
#[command(
    name = "mrta",
    version,
    about = "Multi-robot task allocation with deadlines on grid maps",
    after_help = "Example:\n  mrta scenario gen --preset basic --map maps/maze-100-c10.map --count 10 --out set\n  mrta eval --policy edf set\n  mrta solve --policy bigmrta set/instance-0000.json\n\nExit codes: 0 success, 2 bad input (one line on stderr), 1 internal error."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect, generate and resample MovingAI grid maps.
    Maps {
        #[command(subcommand)]
        command: cli::maps::MapsCommand,
    },
    /// Generate instance sets from the paper's presets, or print the presets.
    Scenario {
        #[command(subcommand)]
        command: cli::scenario::ScenarioCommand,
    },
    Solve(cli::solve::SolveArgs),
    Serve(cli::serve::ServeArgs),
    /// Whether a server is ready (its /readyz answers 200), as the exit code: a container's
    /// HEALTHCHECK and a compose or cluster probe.
    Health(cli::health::HealthArgs),
    /// Make and list the API keys `mrta serve --keys FILE` accepts.
    Keys {
        #[command(subcommand)]
        command: cli::keys::KeysCommand,
    },
    Loadtest(cli::loadtest::LoadtestArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        command: cli::bench::BenchCommand,
    },
    Eval(cli::eval::EvalArgs),
    Replay(cli::eval::ReplayArgs),
    Label(cli::eval::LabelArgs),
}

/// Logs go to stderr; RUST_LOG sets the level (default: warnings, info for the service,
/// which sets up its own telemetry).
fn main() -> ExitCode {
    let command = Cli::parse().command;
    if !matches!(command, Command::Serve(_)) {
        mrta_service::telemetry::init("warn", false, false);
    }
    let result = match command {
        Command::Maps { command } => cli::maps::run(command),
        Command::Scenario { command } => cli::scenario::run(command),
        Command::Solve(args) => cli::solve::run(&args),
        Command::Serve(args) => cli::serve::run(&args),
        Command::Health(args) => cli::health::run(&args),
        Command::Keys { command } => cli::keys::run(command),
        Command::Loadtest(args) => cli::loadtest::run(&args),
        Command::Bench { command } => cli::bench::run(command),
        Command::Eval(args) => cli::eval::eval(&args),
        Command::Replay(args) => cli::eval::replay(&args),
        Command::Label(args) => cli::eval::label(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::BadInput(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(2)
        }
        Err(Failure::Internal(msg)) => {
            eprintln!("internal error: {msg}");
            ExitCode::from(1)
        }
    }
}
