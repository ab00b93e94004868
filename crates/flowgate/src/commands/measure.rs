//! The measurement commands: `stats wilson|sd|fisher|spearman`, `collapse`, `survival`,
//! `rescoring`, `screen` and `allocation`. Each prints an aligned table, or JSON with `--json`;
//! the numbers come from the `measure` crate (see `docs/measure.md` for the input formats).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::{Args, Subcommand, ValueEnum};
use measure::input::{load, Dataset, LoadOptions};
use serde::Serialize;

#[derive(Debug, Subcommand)]
pub enum MeasureCommand {
    /// Plain statistics: Wilson interval, SDs, Fisher exact test, Spearman correlation
    #[command(subcommand)]
    Stats(StatsCommand),
    /// Per run: pooled window, the four collapse definitions, first crossings; per pair of arms
    /// the seed-level Fisher test
    Collapse(CollapseArgs),
    /// Kaplan–Meier time to first single-scan collapse, per run and per arm
    Survival(SurvivalArgs),
    /// Rescoring SD of repeat scans of one checkpoint against one scan's Wilson half-width
    Rescoring(InputArgs),
    /// Seed-level screening of return-valued results (run directories, interchange CSV with
    /// returns, or a RETURNS.csv): owner rule and strict rule
    Screen(ScreenArgs),
    /// Applied noise per run and per task from log.jsonl, tare groups, Spearman of tare vs σ
    Allocation(AllocationArgs),
}

#[derive(Debug, Subcommand)]
pub enum StatsCommand {
    /// Wilson score interval of K successes in N trials
    Wilson(WilsonArgs),
    /// Mean, sample SD (n−1) and population SD (n)
    Sd(SdArgs),
    /// Two-sided Fisher exact p for the 2×2 table [[A, B], [C, D]]
    Fisher(FisherArgs),
    /// Spearman rank correlation (average ranks for ties)
    Spearman(SpearmanArgs),
}

#[derive(Debug, Args)]
pub struct WilsonArgs {
    /// Successes
    pub k: u64,
    /// Trials
    pub n: u64,
    /// Normal quantile
    #[arg(long, default_value_t = measure::stats::Z95)]
    pub z: f64,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct SdArgs {
    /// Values
    #[arg(required = true, num_args = 1.., allow_negative_numbers = true)]
    pub values: Vec<f64>,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct FisherArgs {
    pub a: u64,
    pub b: u64,
    pub c: u64,
    pub d: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct SpearmanArgs {
    /// x values (space- or comma-separated)
    #[arg(long, required = true, num_args = 1.., value_delimiter = ',', allow_negative_numbers = true)]
    pub x: Vec<f64>,
    /// y values, paired with x
    #[arg(long, required = true, num_args = 1.., value_delimiter = ',', allow_negative_numbers = true)]
    pub y: Vec<f64>,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct InputArgs {
    /// Run directories, directories of runs, scan .json files or interchange .csv files
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Episodes per task a complete scan must have (default: each scan's protocol; for CSV the
    /// most seen for that task in the run)
    #[arg(long)]
    pub episodes_per_task: Option<usize>,
    #[arg(long)]
    pub json: bool,
}

/// What a collapse is read on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CollapseBy {
    /// Success rate against half of each task's own tare: the four definitions
    Success,
    /// Episode return against half of each family's common tare: Ever and the owner table
    Return,
}

#[derive(Debug, Args)]
pub struct CollapseArgs {
    #[command(flatten)]
    pub input: InputArgs,
    /// Complete canonical scans in the pooled window
    #[arg(long, default_value_t = 5)]
    pub window: usize,
    /// A run enters the seed-level counts only if its last complete scan is at or past this
    /// iteration (default: the runs' configured run.iterations, else the furthest series)
    #[arg(long, value_name = "N")]
    pub target_iteration: Option<u64>,
    /// Read collapse on success rates or on episode returns
    #[arg(long, value_enum, default_value_t = CollapseBy::Success)]
    pub by: CollapseBy,
}

#[derive(Debug, Args)]
pub struct SurvivalArgs {
    #[command(flatten)]
    pub input: InputArgs,
    /// Also draw the curves into this PNG
    #[arg(long)]
    pub png: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct ScreenArgs {
    /// Run directories, directories of runs, scan .json files or interchange .csv files with
    /// returns; or one RETURNS.csv with columns family,arm,seed,final_return,eval_sd
    #[command(flatten)]
    pub input: InputArgs,
    /// The fixed-noise reference arm
    #[arg(long, default_value = "F")]
    pub fixed_arm: String,
    /// Only runs whose last complete scan is at or past this iteration are screened (default:
    /// the runs' configured run.iterations, else the furthest series)
    #[arg(long, value_name = "N")]
    pub target_iteration: Option<u64>,
}

#[derive(Debug, Args)]
pub struct AllocationArgs {
    #[command(flatten)]
    pub input: InputArgs,
    /// Expected outer iterations 0..N (default: the iteration of each run's last complete scan)
    #[arg(long)]
    pub iterations: Option<u64>,
}

fn emit<T: Serialize>(json: bool, value: &T, text: impl FnOnce() -> String) -> anyhow::Result<()> {
    let out = if json {
        serde_json::to_string_pretty(value).context("encoding the result as JSON")? + "\n"
    } else {
        text()
    };
    std::io::stdout()
        .lock()
        .write_all(out.as_bytes())
        .context("writing to stdout")
}

/// Loads the inputs and labels each flowgate run with its arm as the report does (a campaign's
/// label, else `F0.15`-style labels from the stored configuration), so that an ablation is its own
/// arm in the seed-level tests rather than extra seeds of F.
fn dataset(a: &InputArgs) -> anyhow::Result<Dataset> {
    let mut ds = load(
        &a.inputs,
        &LoadOptions {
            episodes_per_task: a.episodes_per_task,
        },
    )
    .context("reading the inputs")?;
    let labels = crate::commands::report::labels(&ds);
    measure::report::relabel(&mut ds, &labels);
    Ok(ds)
}

fn given_target(n: Option<u64>) -> Option<measure::target::Target> {
    n.map(|n| measure::target::Target::given(n, "--target-iteration"))
}

/// A RETURNS.csv (one row per run) is screened as it is; any other inputs are read as scans and
/// screened family by family on the runs that reached the target.
fn screen(a: &ScreenArgs) -> anyhow::Result<measure::screen::ScreenReport> {
    use measure::screen::{is_returns_table, read_returns, screen, screen_families};
    let tables: Vec<&PathBuf> = a
        .input
        .inputs
        .iter()
        .filter(|p| is_returns_table(p))
        .collect();
    if let Some(t) = tables.first() {
        if a.input.inputs.len() > 1 {
            bail!(
                "{} is a RETURNS.csv (one row per run); screen it alone, not together with other \
                 inputs",
                t.display()
            );
        }
        if a.target_iteration.is_some() || a.input.episodes_per_task.is_some() {
            bail!(
                "{}: a RETURNS.csv holds final returns only; --target-iteration and --episodes-per-task apply to scans",
                t.display()
            );
        }
        return Ok(screen(&read_returns(t)?, &a.fixed_arm)?);
    }
    let ds = dataset(&a.input)?;
    let fams = measure::returns::return_collapse(&ds, given_target(a.target_iteration).as_ref())?;
    Ok(screen_families(&fams, &a.fixed_arm)?)
}

#[derive(Serialize)]
struct WilsonOut {
    successes: u64,
    #[serde(flatten)]
    interval: measure::stats::Wilson,
}

#[derive(Serialize)]
struct SpearmanOut {
    n: usize,
    rho: f64,
}

fn stats(cmd: StatsCommand) -> anyhow::Result<()> {
    use measure::stats::{fisher_two_sided, moments, spearman, wilson, FisherResult};
    use measure::table::{num, Table};
    match cmd {
        StatsCommand::Wilson(a) => {
            let w = wilson(a.k, a.n, a.z)?;
            emit(
                a.json,
                &WilsonOut {
                    successes: a.k,
                    interval: w,
                },
                || {
                    let mut t = Table::new(&["k/n", "rate", "lo", "hi", "half_width", "z"]);
                    t.row(vec![
                        format!("{}/{}", a.k, a.n),
                        format!("{:.4}", w.rate),
                        format!("{:.4}", w.lo),
                        format!("{:.4}", w.hi),
                        format!("{:.4}", w.half_width),
                        format!("{}", w.z),
                    ]);
                    t.render()
                },
            )
        }
        StatsCommand::Sd(a) => {
            let m = moments(&a.values)?;
            emit(a.json, &m, || {
                let mut t = Table::new(&["n", "mean", "sample_sd", "population_sd"]);
                t.row(vec![
                    m.n.to_string(),
                    format!("{:.4}", m.mean),
                    num(m.sample_sd, 4),
                    format!("{:.4}", m.population_sd),
                ]);
                t.render()
            })
        }
        StatsCommand::Fisher(a) => {
            let r = FisherResult {
                table: [[a.a, a.b], [a.c, a.d]],
                p: fisher_two_sided(a.a, a.b, a.c, a.d)?,
            };
            emit(a.json, &r, || {
                let mut t = Table::new(&["table", "p_two_sided"]);
                t.row(vec![
                    format!("[[{}, {}], [{}, {}]]", a.a, a.b, a.c, a.d),
                    format!("{:.4}", r.p),
                ]);
                t.render()
            })
        }
        StatsCommand::Spearman(a) => {
            let rho = spearman(&a.x, &a.y)?;
            let out = SpearmanOut { n: a.x.len(), rho };
            emit(a.json, &out, || {
                let mut t = Table::new(&["n", "rho"]);
                t.row(vec![out.n.to_string(), format!("{rho:.4}")]);
                t.render()
            })
        }
    }
}

pub fn run(cmd: MeasureCommand) -> anyhow::Result<()> {
    match cmd {
        MeasureCommand::Stats(c) => stats(c),
        MeasureCommand::Collapse(a) => {
            let ds = dataset(&a.input)?;
            let target = given_target(a.target_iteration);
            match a.by {
                CollapseBy::Success => {
                    let r = measure::collapse::collapse(
                        &ds,
                        &measure::collapse::CollapseOptions {
                            window: a.window,
                            target,
                        },
                    )?;
                    emit(a.input.json, &r, || r.to_text())
                }
                CollapseBy::Return => {
                    let r = measure::returns::return_collapse(&ds, target.as_ref())?;
                    emit(a.input.json, &r, || r.to_text())
                }
            }
        }
        MeasureCommand::Survival(a) => {
            let ds = dataset(&a.input)?;
            let r = measure::survival::survival(&ds)?;
            if let Some(p) = &a.png {
                r.save_png(p)?;
                eprintln!("figure: {}", p.display());
            }
            emit(a.input.json, &r, || r.to_text())
        }
        MeasureCommand::Rescoring(a) => {
            let ds = dataset(&a)?;
            let r = measure::rescoring::rescoring(&ds)?;
            emit(a.json, &r, || r.to_text())
        }
        MeasureCommand::Screen(a) => {
            let r = screen(&a)?;
            emit(a.input.json, &r, || r.to_text())
        }
        MeasureCommand::Allocation(a) => {
            let ds = dataset(&a.input)?;
            let r = measure::allocation::allocation(
                &ds,
                &measure::allocation::AllocationOptions {
                    iterations: a.iterations,
                },
            )?;
            emit(a.input.json, &r, || r.to_text())
        }
    }
}
