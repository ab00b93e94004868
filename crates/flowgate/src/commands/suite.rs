//! `flowgate suite list [--json]`: every embedded suite with its tasks and protocol facts.

use std::io::Write;

use anyhow::Context;
use clap::{Args, Subcommand};
use envs::SuiteSpec;

#[derive(Debug, Subcommand)]
pub enum SuiteCommand {
    /// List every suite and its tasks (name, instruction, obs/act dims, horizon, hold)
    List(ListArgs),
}

#[derive(Debug, Args)]
pub struct ListArgs {
    /// Print JSON (an array of suite specs) instead of a table
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: SuiteCommand) -> anyhow::Result<()> {
    match cmd {
        SuiteCommand::List(args) => {
            let specs: Vec<SuiteSpec> = envs::embedded_suites()
                .iter()
                .map(|s| s.spec().clone())
                .collect();
            let text = if args.json {
                serde_json::to_string_pretty(&specs).context("encoding the suite list as JSON")?
                    + "\n"
            } else {
                list_text(&specs)
            };
            std::io::stdout()
                .lock()
                .write_all(text.as_bytes())
                .context("writing the suite list to stdout")
        }
    }
}

/// One header line per suite, then one line per task: index, name, instruction.
fn list_text(specs: &[SuiteSpec]) -> String {
    let mut out = String::new();
    for spec in specs {
        out += &format!(
            "{}: {} tasks, obs {}, act {}, horizon {}, success hold {}\n",
            spec.name,
            spec.tasks.len(),
            spec.obs_dim,
            spec.act_dim,
            spec.horizon,
            spec.success_hold
        );
        let width = spec.tasks.iter().map(|t| t.name.len()).max().unwrap_or(0);
        for (i, t) in spec.tasks.iter().enumerate() {
            out += &format!("  {i:>2}  {:<width$}  {}\n", t.name, t.instruction);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::Suite;

    #[test]
    fn text_lists_the_builtin_suite_header_and_every_task() {
        let spec = envs::BuiltinSuite::default().spec().clone();
        let text = list_text(std::slice::from_ref(&spec));
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "builtin: 8 tasks, obs 32, act 3, horizon 480, success hold 10"
        );
        assert_eq!(lines.len(), 1 + spec.tasks.len());
        assert_eq!(lines[1], "   0  press-red        press the red button");
        assert!(lines[8].starts_with("   7  drawer-blue  "));
        assert!(lines[8].ends_with("open the drawer and put the blue block in it"));
    }

    #[test]
    fn json_round_trips_to_the_same_specs() {
        let specs: Vec<SuiteSpec> = envs::embedded_suites()
            .iter()
            .map(|s| s.spec().clone())
            .collect();
        let json = serde_json::to_string_pretty(&specs).unwrap();
        let back: Vec<SuiteSpec> = serde_json::from_str(&json).unwrap();
        assert_eq!(back, specs);
        assert!(json.contains("\"instruction\": \"stack the green block on the red block\""));
    }
}
