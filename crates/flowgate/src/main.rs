//! `flowgate`: online RL fine-tuning of flow-matching policies, and the instruments that say
//! whether each task was kept. Library errors carry their context; they are printed with `{:#}`.
//!
//! The binary owns argument parsing, printing and exit codes only; the work is in the library
//! crates (docs/architecture.md), none of which depends on it.

use clap::{Parser, Subcommand};

mod commands;

// MKL's AVX-512 kernels on AMD processors that have AVX-512 (policy::cpu; docs/benchmarks.md).
policy::mkl_dispatch!();

#[derive(Parser)]
#[command(
    name = "flowgate",
    version,
    about = "Online RL fine-tuning of flow-matching policies across many tasks, with per-task collapse instruments"
)]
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
    #[command(flatten)]
    Measure(commands::measure::MeasureCommand),
    /// Demonstrations → behaviour cloning → checkpoint → tare scan
    Pretrain(commands::run::PretrainArgs),
    /// A PPO teacher on an in-process env and the dataset it rolls out (offline data for pretrain)
    #[command(subcommand)]
    Teacher(commands::teacher::TeacherCommand),
    /// Score a checkpoint with a canonical or repeat scan
    Eval(commands::run::EvalArgs),
    /// PPO fine-tuning from a pretrained checkpoint (or --resume a run)
    Train(commands::run::TrainArgs),
    /// Checkpoints: diff, parameter movement, verify, export
    #[command(subcommand)]
    Ckpt(commands::ckpt::CkptCommand),
    /// Arms × seeds as independent train processes (local pool or Slurm array), then the report
    Campaign(commands::campaign::CampaignArgs),
    /// Policy classes: parameter counts by group; run a LeRobot SmolVLA on given inputs
    #[command(subcommand)]
    Policy(commands::policy::PolicyCommand),
    /// The campaign report: tables and figures of the paper from run directories
    Report(commands::report::ReportArgs),
    /// Time the PPO update, the sampler and an iteration beside a PyTorch reference
    Bench(commands::bench::BenchArgs),
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Suite(c) => commands::suite::run(c),
        Command::Measure(c) => commands::measure::run(c),
        Command::Pretrain(a) => commands::run::pretrain(a),
        Command::Teacher(c) => commands::teacher::run(c),
        Command::Eval(a) => commands::run::eval(a),
        Command::Train(a) => commands::run::train(a),
        Command::Ckpt(c) => commands::ckpt::run(c),
        Command::Campaign(a) => commands::campaign::run(a),
        Command::Report(a) => commands::report::report(a),
        Command::Bench(a) => commands::bench::run(a),
        Command::Policy(c) => commands::policy::run(c),
    }
}

/// libtorch's OpenMP runtime (libgomp) spins at every parallel region's barrier by default. When
/// other processes hold the cores, a spinning thread keeps its core while the partner it waits
/// for sits descheduled, and each region costs up to a scheduler time slice: a `threads = 2`
/// update took 16, 33 and 52 s instead of 5 (issue 14; docs/benchmarks.md measures 10–30×).
/// libgomp reads its wait policy once, when it is loaded, so the process re-executes itself with
/// `OMP_WAIT_POLICY=PASSIVE` (waiting threads sleep) unless the caller chose a policy.
fn passive_openmp() {
    use std::os::unix::process::CommandExt;
    if std::env::var_os("OMP_WAIT_POLICY").is_some() || std::env::var_os("GOMP_SPINCOUNT").is_some()
    {
        return;
    }
    let Ok(exe) = std::env::current_exe() else {
        return;
    };
    let mut args = std::env::args_os();
    let arg0 = args.next().unwrap_or_default();
    let err = std::process::Command::new(exe)
        .arg0(arg0)
        .args(args)
        .env("OMP_WAIT_POLICY", "PASSIVE")
        .exec();
    eprintln!("warning: could not re-execute with OMP_WAIT_POLICY=PASSIVE ({err}); continuing");
}

fn main() {
    passive_openmp();
    policy::cpu::keep_freed_memory();
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
