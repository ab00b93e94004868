//! `flowgate suite render SUITE --task NAME [--episode E] [--steps N] [--frames K] --out FILE.png`:
//! one episode played by the suite's scripted expert, its camera frames laid out as a strip
//! (columns: evenly spaced steps from the reset to the last step; rows: the cameras), so a user
//! can see what the policy sees.

use std::io::BufWriter;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use envs::{EpisodeId, StepOut, SuiteSpec};

use super::super::run::ConfigArgs;

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Suite name (as `suite.name`: builtin, libero-10, gym:<EnvId>, …)
    pub suite: String,
    /// Task name (as `flowgate suite list` shows it)
    #[arg(long)]
    pub task: String,
    /// Episode index: which initial state (with --seed)
    #[arg(long, default_value_t = 0)]
    pub episode: u64,
    /// Episode seed (the built-in suite's initial states depend on it; LIBERO's do not)
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Steps to play at most (default: until the episode ends, at most the horizon)
    #[arg(long)]
    pub steps: Option<usize>,
    /// Frames in the strip, evenly spaced over the steps played (the first is the reset)
    #[arg(long, default_value_t = 8)]
    pub frames: usize,
    /// Where to write the PNG
    #[arg(long, value_name = "FILE.png")]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Pixels between two frames of the strip.
const GAP: usize = 2;
const GAP_RGB: [u8; 3] = [255, 255, 255];

pub fn run(a: RenderArgs) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if a.steps == Some(0) {
        bail!("--steps must be at least 1");
    }
    let mut cfg = a.config.resolve()?;
    cfg.suite.name = a.suite.clone();
    let suite = train::suites::build_suite(&cfg.suite)?;
    let spec = suite.spec().clone();
    if spec.cameras.is_empty() {
        bail!(
            "suite {} has no cameras in this configuration (state only); give it some, e.g. \
             --set suite.builtin.cameras='[\"agentview\",\"wrist\"]' or \
             --set suite.libero.cameras='[\"agentview\",\"wrist\"]'",
            spec.name
        );
    }
    let task = task_index(&spec, &a.task)?;
    let max_steps = a.steps.unwrap_or(spec.horizon).min(spec.horizon);
    let mut env = suite.make(&[task])?;
    let episode = EpisodeId {
        task,
        index: a.episode,
        seed: a.seed,
    };
    let (frames, steps, last) = play(env.as_mut(), &spec, episode, max_steps)?;
    let picks = picks(steps + 1, a.frames);
    let (w, h, rgb) = strip(&spec, &frames, &picks);
    write_png(&a.out, w, h, &rgb)?;
    let outcome = if last.terminated {
        "success"
    } else if last.done() {
        "ended without success"
    } else {
        "stopped (--steps)"
    };
    println!(
        "{} task {} episode {}: {steps} expert steps, {outcome}; frames at steps {:?} \
         (rows: {}) written to {}",
        spec.name,
        a.task,
        a.episode,
        picks,
        spec.cameras
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        a.out.display()
    );
    Ok(())
}

/// The index of task `name` in the suite, or an error listing its tasks.
fn task_index(spec: &SuiteSpec, name: &str) -> Result<usize> {
    spec.tasks
        .iter()
        .position(|t| t.name == name)
        .with_context(|| {
            let names: Vec<&str> = spec.tasks.iter().map(|t| t.name.as_str()).collect();
            format!(
                "--task {:?}: suite {} has no such task (its tasks: {})",
                name,
                spec.name,
                names.join(", ")
            )
        })
}

/// Plays `episode` in slot 0 with the scripted expert for at most `max_steps` steps. Returns
/// every frame from the reset on (`image_bytes()` each), the steps played and the last step.
fn play(
    env: &mut dyn envs::VecEnv,
    spec: &SuiteSpec,
    episode: EpisodeId,
    max_steps: usize,
) -> Result<(Vec<u8>, usize, StepOut)> {
    env.reset(0, episode)?;
    let bytes = spec.image_bytes();
    let mut frames = vec![0u8; bytes];
    env.observe_images(0, &mut frames)?;
    let (mut act, mut out) = (vec![0f32; spec.act_dim], [StepOut::default()]);
    let mut steps = 0;
    while steps < max_steps && !out[0].done() {
        env.expert(&[0], &mut act)?;
        env.step(&[0], &act, &mut out)?;
        steps += 1;
        let at = frames.len();
        frames.resize(at + bytes, 0);
        env.observe_images(0, &mut frames[at..])?;
    }
    let [last] = out;
    Ok((frames, steps, last))
}

/// `k` indices spread evenly over `0..n`, first and last included (fewer when `n < k`).
fn picks(n: usize, k: usize) -> Vec<usize> {
    if k == 1 || n == 1 {
        return vec![n - 1];
    }
    let mut v: Vec<usize> = (0..k)
        .map(|i| (i * (n - 1) + (k - 1) / 2) / (k - 1))
        .collect();
    v.dedup();
    v
}

/// The frames at `picks` (each a slot's `image_bytes()` from `frames`) as one RGB image:
/// one column per pick, one row per camera (each row as tall as its tallest frame).
fn strip(spec: &SuiteSpec, frames: &[u8], picks: &[usize]) -> (usize, usize, Vec<u8>) {
    let col_w = spec.cameras.iter().map(|c| c.width).max().unwrap_or(0);
    let w = picks.len() * col_w + (picks.len() - 1) * GAP;
    let h = spec.cameras.iter().map(|c| c.height).sum::<usize>() + (spec.cameras.len() - 1) * GAP;
    let mut rgb: Vec<u8> = GAP_RGB.iter().copied().cycle().take(w * h * 3).collect();
    let per = spec.image_bytes();
    for (col, &p) in picks.iter().enumerate() {
        let mut top = 0;
        for (c, cam) in spec.cameras.iter().enumerate() {
            let f = &frames[p * per..(p + 1) * per][spec.camera_range(c)];
            for y in 0..cam.height {
                let dst = ((top + y) * w + col * (col_w + GAP)) * 3;
                rgb[dst..dst + cam.width * 3]
                    .copy_from_slice(&f[y * cam.width * 3..(y + 1) * cam.width * 3]);
            }
            top += cam.height + GAP;
        }
    }
    (w, h, rgb)
}

fn write_png(path: &std::path::Path, w: usize, h: usize, rgb: &[u8]) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| format!("writing {}: {e}", path.display());
    let file = std::fs::File::create(path).with_context(|| err(&"cannot create the file"))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(|e| anyhow::anyhow!(err(&e)))?;
    writer
        .write_image_data(rgb)
        .map_err(|e| anyhow::anyhow!(err(&e)))?;
    writer.finish().map_err(|e| anyhow::anyhow!(err(&e)))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_spread_evenly_with_both_ends() {
        assert_eq!(picks(9, 3), vec![0, 4, 8]);
        assert_eq!(picks(10, 4), vec![0, 3, 6, 9]);
        assert_eq!(picks(3, 8), vec![0, 1, 2]);
        assert_eq!(picks(5, 1), vec![4]);
        assert_eq!(picks(1, 4), vec![0]);
    }

    #[test]
    fn the_strip_puts_steps_in_columns_and_cameras_in_rows() {
        let spec = SuiteSpec {
            name: "t".into(),
            obs_dim: 1,
            act_dim: 1,
            horizon: 1,
            success_hold: 1,
            tasks: vec![],
            cameras: vec![
                envs::CameraSpec {
                    name: "a".into(),
                    height: 2,
                    width: 3,
                },
                envs::CameraSpec {
                    name: "b".into(),
                    height: 1,
                    width: 2,
                },
            ],
        };
        // Two steps; every byte of step s, camera c is 10 s + c.
        let per = spec.image_bytes();
        let mut frames = vec![0u8; 2 * per];
        for s in 0..2 {
            for c in 0..2 {
                let r = spec.camera_range(c);
                frames[s * per..][r].fill((10 * s + c) as u8);
            }
        }
        let (w, h, rgb) = strip(&spec, &frames, &[0, 1]);
        assert_eq!((w, h), (3 + GAP + 3, 2 + GAP + 1));
        let px = |x: usize, y: usize| rgb[(y * w + x) * 3];
        assert_eq!(px(0, 0), 0);
        assert_eq!(px(2, 1), 0);
        assert_eq!(px(3, 0), 255, "the gap between columns");
        assert_eq!(px(5, 0), 10);
        assert_eq!(px(0, 4), 1, "camera b of step 0 under the gap");
        assert_eq!(px(2, 4), 255, "camera b is narrower than the column");
        assert_eq!(px(6, 4), 11);
    }
}
