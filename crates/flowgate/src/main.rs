//! `flowgate`: online RL fine-tuning of flow-matching policies, and the instruments that say
//! whether each task was kept. Library errors carry their context; they are printed with `{:#}`.

use clap::{Parser, Subcommand};

mod commands;

#[derive(Parser)]
#[command(name = "flowgate", version, about = "Online RL fine-tuning of flow-matching policies across many tasks, with per-task collapse instruments")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    // Each group of commands lives in its own module; add new ones here and in `run` below.
    /// Benchmark suites and their tasks
    #[command(subcommand)]
    Suite(commands::suite::SuiteCommand),
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Suite(c) => commands::suite::run(c),
    }
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
