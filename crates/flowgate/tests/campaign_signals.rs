//! A campaign takes its `train` children down with it (issue 12, item 2): killed with SIGKILL its
//! children die too (their own process group, `PR_SET_PDEATHSIG`); SIGTERM makes it stop them at
//! their next safe point and wait for them. And the stress test of "Keep it that way": a tiny
//! campaign killed with SIGKILL at seeded random moments and run again ends with the same final
//! weights and report as one that ran uninterrupted, and no process outlives its campaign.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{flowgate, logged, ok, text};

const TINY_SETS: &str = r#"["bc.demos_per_task=2", "bc.epochs=2", "bc.batch_size=128",
  "scan.episodes_per_task=2", "scan.envs=8", "rollout.slots_per_task=1", "rollout.steps=6",
  "rollout.accumulation=2", "ppo.micro_batch=20", "policy.hidden=64", "policy.depth=2",
  "policy.prefix_dim=32", "policy.value_hidden=[64, 32]"]"#;

fn write_campaign(root: &Path, iterations: u64) -> PathBuf {
    let text = format!(
        "name = \"tiny\"\noutput = \"out\"\niterations = {iterations}\nscan_every = 2\n\
         seeds = [1, 2]\n[base]\nset = {TINY_SETS}\n[pretrained]\nmake = true\n\
         [[arms]]\nname = \"F\"\nset = [\"arm.kind=F\"]\n\
         [repeats]\nnoise_seeds = [11]\n[executor]\njobs = 2\n"
    );
    let p = root.join("tiny.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn spawn_campaign(root: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_flowgate"))
        .args(["campaign", "tiny.toml", "--quiet"])
        .current_dir(root)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Every live process (zombies count as dead) whose command line mentions `root`, but for
/// `except`.
fn processes_under(root: &Path, except: &[u32]) -> Vec<(u32, String)> {
    let needle = root.display().to_string();
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if except.contains(&pid) || pid == std::process::id() {
            continue;
        }
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        let state = stat
            .rsplit(')')
            .next()
            .and_then(|r| r.split_whitespace().next());
        if matches!(state, None | Some("Z") | Some("X")) {
            continue;
        }
        let cmd = std::fs::read(e.path().join("cmdline"))
            .map(|b| String::from_utf8_lossy(&b).replace('\0', " "))
            .unwrap_or_default();
        if cmd.contains(&needle) {
            out.push((pid, cmd));
        }
    }
    out
}

/// The `flowgate train` processes the campaign started, once there are `n`.
fn train_children(root: &Path, n: usize) -> Vec<(u32, String)> {
    let start = Instant::now();
    loop {
        let t: Vec<_> = processes_under(root, &[])
            .into_iter()
            .filter(|(_, c)| c.contains(" train "))
            .collect();
        if t.len() >= n {
            return t;
        }
        assert!(start.elapsed() < Duration::from_secs(600), "no train child");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn all_gone(root: &Path, within: Duration) -> Result<(), Vec<(u32, String)>> {
    let start = Instant::now();
    loop {
        let left = processes_under(root, &[]);
        if left.is_empty() {
            return Ok(());
        }
        if start.elapsed() > within {
            return Err(left);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn signal(pid: u32, sig: &str) {
    Command::new("kill")
        .args([&format!("-{sig}"), &pid.to_string()])
        .status()
        .unwrap();
}

#[test]
fn a_killed_campaign_takes_its_train_children_with_it() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path();
    write_campaign(root, 40);
    let mut c = spawn_campaign(root);
    let children = train_children(root, 2);
    signal(c.id(), "KILL");
    c.wait().unwrap();
    if let Err(left) = all_gone(root, Duration::from_secs(10)) {
        panic!("children outlived the campaign: {left:?} (were {children:?})");
    }
    // An immediate rerun is the only writer of each run: no interleaved log.
    let c = spawn_campaign(root);
    train_children(root, 2);
    signal(c.id(), "TERM");
    let o = c.wait_with_output().unwrap();
    let said = text(&o);
    // SIGTERM: the children were asked to stop at their next safe point and waited for.
    assert_eq!(o.status.code(), Some(143), "{said}");
    assert!(said.contains("campaign stopped by SIGTERM"), "{said}");
    assert!(
        processes_under(root, &[]).is_empty(),
        "a child outlived the campaign"
    );
    for run in ["F_s1", "F_s2"] {
        let r = root.join("out/runs").join(run);
        let it = logged(&r);
        assert_eq!(it, (0..it.len() as u64).collect::<Vec<_>>(), "{run}");
        let err = std::fs::read_to_string(r.join("stderr.log")).unwrap();
        assert!(
            err.contains("stopped by SIGTERM") || it.is_empty(),
            "{run}: {err}"
        );
    }
}

/// splitmix64: the test's own seeded stream of kill moments.
fn next(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn final_shas(root: &Path) -> Vec<(String, String)> {
    ["F_s1", "F_s2"]
        .iter()
        .map(|run| {
            let m: serde_json::Value = serde_json::from_slice(
                &std::fs::read(
                    root.join("out/runs")
                        .join(run)
                        .join("ckpt/iter_000004/manifest.json"),
                )
                .unwrap(),
            )
            .unwrap();
            (
                run.to_string(),
                m["files"]["model.safetensors"]["sha256"]
                    .as_str()
                    .unwrap()
                    .into(),
            )
        })
        .collect()
}

/// The report without the lines that count invocations and wall time.
fn report(root: &Path) -> String {
    std::fs::read_to_string(root.join("out/report/report.md"))
        .unwrap()
        .lines()
        .filter(|l| !l.contains("wall time"))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn kill9_at_random_moments_then_rerun_equals_an_uninterrupted_campaign() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a");
    let b = d.path().join("b");
    for r in [&a, &b] {
        std::fs::create_dir_all(r).unwrap();
        write_campaign(r, 4);
    }
    let t0 = Instant::now();
    ok(&flowgate(&a, &["campaign", "tiny.toml", "--quiet"]));
    let whole = t0.elapsed().as_millis() as u64;
    let mut seed = 0x5eed_2026u64;
    let kills = 3;
    for k in 0..kills {
        let at = 200 + next(&mut seed) % (whole * 4 / 5).max(1);
        let mut c = spawn_campaign(&b);
        std::thread::sleep(Duration::from_millis(at));
        signal(c.id(), "KILL");
        c.wait().unwrap();
        if let Err(left) = all_gone(&b, Duration::from_secs(10)) {
            panic!("kill {k} at {at} ms: processes outlived the campaign: {left:?}");
        }
    }
    let t = ok(&flowgate(&b, &["campaign", "tiny.toml", "--quiet"]));
    assert!(t.contains("campaign: 2/2 runs finished"), "{t}");
    assert_eq!(final_shas(&b), final_shas(&a));
    assert_eq!(report(&b), report(&a));
    assert!(processes_under(d.path(), &[]).is_empty());
}
