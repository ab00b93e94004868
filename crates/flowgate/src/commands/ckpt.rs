//! `flowgate ckpt diff | movement | verify | export`: the checkpoint instruments
//! (docs/checkpoints.md). All the work is in the `ckpt` crate; this module parses flags and prints.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use ckpt::movement::{render_from_base, render_movement};
use ckpt::{Alias, DiffOptions, Groups};
use clap::{Args, Subcommand};

#[derive(Debug, Subcommand)]
pub enum CkptCommand {
    /// Element-by-element diff of two checkpoints (directories, verified first) or any two
    /// safetensors files: per group, bit-identical elements and tensors, relative Frobenius
    Diff(DiffArgs),
    /// Movement over a run's kept checkpoints: per window, and/or from a base iteration
    Movement(MovementArgs),
    /// Verify a checkpoint directory (manifest, lengths, sha256), or every checkpoint of a run
    Verify(VerifyArgs),
    /// Verify a checkpoint and write its model state alone as one self-describing file
    Export(ExportArgs),
}

#[derive(Debug, Args)]
pub struct GroupArgs {
    /// A group of tensors as NAME=PREFIX (repeatable; first match wins, the rest is `other`).
    /// Default: flowgate's groups frozen=instr. norm=norm. obs_encoder=obs. trunk=trunk.
    /// head=head. value=value. noise=noise. controller=controller.
    #[arg(long = "group", value_name = "NAME=PREFIX")]
    pub groups: Vec<String>,
    /// Names under DUP_PREFIX are second names for CANONICAL_PREFIX (repeatable); where both
    /// names hold equal data in both files the tensor is counted once
    #[arg(long = "alias", value_name = "DUP_PREFIX=CANONICAL_PREFIX")]
    pub aliases: Vec<String>,
}

impl GroupArgs {
    fn options(&self) -> anyhow::Result<DiffOptions> {
        let groups = if self.groups.is_empty() {
            Groups::flowgate_default()
        } else {
            Groups::parse(&self.groups)?
        };
        let aliases = self
            .aliases
            .iter()
            .map(|s| Alias::parse(s))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(DiffOptions { groups, aliases })
    }
}

#[derive(Debug, Args)]
pub struct DiffArgs {
    /// Checkpoint directory or .safetensors file (the reference, A)
    pub a: PathBuf,
    /// Checkpoint directory or .safetensors file (B)
    pub b: PathBuf,
    #[command(flatten)]
    pub groups: GroupArgs,
    /// Also print one line per tensor
    #[arg(long)]
    pub tensors: bool,
    /// Print the full report as JSON
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct MovementArgs {
    /// Run directory (holding ckpt/iter_NNNNNN/)
    pub run: PathBuf,
    /// Windows START-END, comma-separated (e.g. 0-40,100-140,160-200)
    #[arg(long)]
    pub windows: Option<String>,
    /// Movement of every group from this iteration at every kept checkpoint
    #[arg(long = "from", value_name = "ITER")]
    pub from: Option<u64>,
    /// With --from: draw the movement on a log y-axis to this PNG
    #[arg(long, requires = "from")]
    pub png: Option<PathBuf>,
    #[command(flatten)]
    pub groups: GroupArgs,
    /// Print JSON ({"windows": ..., "from": ...})
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// A checkpoint directory, or a run directory (every ckpt/iter_NNNNNN is checked)
    pub dir: PathBuf,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Checkpoint directory
    pub dir: PathBuf,
    /// Output .safetensors file (written atomically)
    #[arg(long)]
    pub out: PathBuf,
}

fn print(text: &str) -> anyhow::Result<()> {
    std::io::stdout()
        .lock()
        .write_all(text.as_bytes())
        .context("writing to stdout")
}

fn json(v: &impl serde::Serialize) -> anyhow::Result<String> {
    Ok(serde_json::to_string_pretty(v).context("encoding the report as JSON")? + "\n")
}

pub fn run(cmd: CkptCommand) -> anyhow::Result<()> {
    match cmd {
        CkptCommand::Diff(a) => diff(a),
        CkptCommand::Movement(a) => movement(a),
        CkptCommand::Verify(a) => verify(a),
        CkptCommand::Export(a) => export(a),
    }
}

fn diff(args: DiffArgs) -> anyhow::Result<()> {
    let opts = args.groups.options()?;
    let fa = ckpt::model_file_for_diff(&args.a).context("side A")?;
    let fb = ckpt::model_file_for_diff(&args.b).context("side B")?;
    let report = ckpt::diff_files(&fa, &fb, &opts)?;
    if args.json {
        print(&json(&report)?)
    } else {
        print(&ckpt::render::render_diff(&report, args.tensors))
    }
}

fn movement(args: MovementArgs) -> anyhow::Result<()> {
    if args.windows.is_none() && args.from.is_none() {
        anyhow::bail!("ckpt movement needs --windows START-END[,...] and/or --from ITER");
    }
    let opts = args.groups.options()?;
    let windows = match &args.windows {
        Some(spec) => Some(ckpt::movement(
            &args.run,
            &ckpt::parse_windows(spec)?,
            &opts,
        )?),
        None => None,
    };
    let from = match args.from {
        Some(base) => Some(ckpt::movement_from(&args.run, base, &opts)?),
        None => None,
    };
    let mut notes = String::new();
    if let (Some(png), Some(f)) = (&args.png, &from) {
        let n = measure::report::plot_from_base(f, png)?;
        notes += &format!("wrote {} (drawn: {})\n", png.display(), n.drawn.join(", "));
        if !n.omitted.is_empty() {
            notes += &format!("{}\n", n.omitted_line());
        }
        if !n.points_left_out.is_empty() {
            let pts: Vec<String> = n
                .points_left_out
                .iter()
                .map(|(g, it)| format!("{g}@{it}"))
                .collect();
            notes += &format!(
                "points not drawn (0 or undefined on a log axis): {}\n",
                pts.join(", ")
            );
        }
    }
    if args.json {
        print(&json(
            &serde_json::json!({ "windows": windows, "from": from }),
        )?)?;
        // Keep stdout pure JSON; the plot notes go to stderr.
        eprint!("{notes}");
        return Ok(());
    }
    let mut out = String::new();
    if let Some(w) = &windows {
        out += &render_movement(w);
    }
    if let Some(f) = &from {
        if !out.is_empty() {
            out.push('\n');
        }
        out += &render_from_base(f);
    }
    out += &notes;
    print(&out)
}

fn verify(args: VerifyArgs) -> anyhow::Result<()> {
    if args.dir.join(ckpt::MANIFEST_FILE).exists() || !args.dir.join("ckpt").is_dir() {
        let m = ckpt::verify(&args.dir)?;
        let files: Vec<String> = m
            .files
            .iter()
            .map(|(n, d)| format!("{n} ({} bytes, sha256 {})", d.bytes, d.sha256))
            .collect();
        return print(&format!(
            "ok: {} iteration {} precision {}\n  {}\n",
            args.dir.display(),
            m.iteration,
            m.precision,
            files.join("\n  ")
        ));
    }
    // A run directory: every kept checkpoint, then which one a resume would use.
    let kept = ckpt::list_checkpoints(&args.dir)?;
    if kept.is_empty() {
        anyhow::bail!(
            "no iter_NNNNNN checkpoints in {}",
            args.dir.join("ckpt").display()
        );
    }
    let mut out = String::new();
    let mut bad = 0;
    for (it, dir) in kept {
        match ckpt::verify(&dir) {
            Ok(_) => out += &format!("ok      iter_{it:06}\n"),
            Err(e) => {
                bad += 1;
                out += &format!("FAILED  iter_{it:06}: {e}\n");
            }
        }
    }
    print(&out)?;
    if bad > 0 {
        anyhow::bail!(
            "{bad} checkpoint(s) of {} failed verification",
            args.dir.display()
        );
    }
    Ok(())
}

fn export(args: ExportArgs) -> anyhow::Result<()> {
    let m = ckpt::export(&args.dir, &args.out)?;
    print(&format!(
        "wrote {} (iteration {}, precision {}, from model.safetensors sha256 {})\n",
        m.model_file.display(),
        m.iteration,
        m.precision,
        m.source_sha256
    ))
}
