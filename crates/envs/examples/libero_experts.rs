//! Success of the scripted LIBERO-10 experts through the bridge, state only: episodes 0..N of
//! every task that has an expert, one slot per task, each on its own worker, the suite's rule
//! (horizon 480, success held 10 steps). Needs `.venv-libero` (`scripts/setup-libero.sh`).
//! `cargo run -p envs --release --example libero_experts -- [EPISODES] [TASK-INDEX...]`

use envs::bridge::libero::{LiberoConfig, LIBERO_10};
use envs::bridge::{BridgeConfig, BridgeSuite};
use envs::{EpisodeId, StepOut, Suite, SuiteSpec, VecEnv};

/// Successes, their lengths and every episode's steps, per task.
struct Tally {
    wins: Vec<usize>,
    lengths: Vec<Vec<usize>>,
    all_steps: Vec<usize>,
}

fn main() {
    let (episodes, tasks) = parse_args();
    let python = std::env::var("FLOWGATE_LIBERO_PYTHON").unwrap_or_else(|_| {
        format!(
            "{}/../../.venv-libero/bin/python",
            env!("CARGO_MANIFEST_DIR")
        )
    });
    let suite = BridgeSuite::libero(
        "libero-10",
        BridgeConfig {
            python,
            workers: tasks.len(),
            ..BridgeConfig::default()
        },
        &LiberoConfig {
            tasks: tasks.clone(),
            cameras: Vec::new(),
            ..LiberoConfig::default()
        },
    )
    .expect("suite");
    let spec = suite.spec().clone();
    let n = tasks.len();
    let mut env = suite.make(&(0..n).collect::<Vec<_>>()).expect("workers");
    let start = std::time::Instant::now();
    let mut tally = Tally {
        wins: vec![0; n],
        lengths: vec![Vec::new(); n],
        all_steps: vec![0; n],
    };
    for e in 0..episodes {
        run_round(env.as_mut(), spec.act_dim, e, &mut tally);
        eprintln!(
            "episode {e}: {:?} successes so far ({:.0} s)",
            tally.wins,
            start.elapsed().as_secs_f64()
        );
    }
    print_table(&spec, &tasks, episodes, &tally);
}

/// `[EPISODES] [TASK-INDEX...]`; no task index means every task that has an expert.
fn parse_args() -> (u64, Vec<usize>) {
    let mut args = std::env::args().skip(1);
    let episodes: u64 = args
        .next()
        .map(|a| a.parse().expect("EPISODES must be a whole number"))
        .unwrap_or(10);
    let mut tasks: Vec<usize> = args
        .map(|a| a.parse().expect("TASK-INDEX must be a whole number"))
        .collect();
    if tasks.is_empty() {
        tasks = (0..LIBERO_10.len()).filter(|&t| LIBERO_10[t].3).collect();
    }
    (episodes, tasks)
}

/// Episode `e` of every slot at once, the expert acting, until each slot's episode ends.
fn run_round(env: &mut dyn VecEnv, ad: usize, e: u64, tally: &mut Tally) {
    let n = tally.wins.len();
    for k in 0..n {
        let id = EpisodeId {
            task: k,
            index: e,
            seed: 0,
        };
        env.reset(k, id).expect("reset");
    }
    let mut live: Vec<usize> = (0..n).collect();
    let mut steps = vec![0usize; n];
    let (mut acts, mut out) = (vec![0f32; n * ad], vec![StepOut::default(); n]);
    while !live.is_empty() {
        let m = live.len();
        env.expert(&live, &mut acts[..m * ad]).expect("expert");
        env.step(&live, &acts[..m * ad], &mut out[..m])
            .expect("step");
        let mut still = Vec::new();
        for (j, &k) in live.iter().enumerate() {
            steps[k] += 1;
            if out[j].done() {
                tally.all_steps[k] += steps[k];
                if out[j].terminated && !out[j].failed {
                    tally.wins[k] += 1;
                    tally.lengths[k].push(steps[k]);
                }
            } else {
                still.push(k);
            }
        }
        live = still;
    }
}

fn print_table(spec: &SuiteSpec, tasks: &[usize], episodes: u64, tally: &Tally) {
    println!(
        "LIBERO-10 scripted experts, episodes 0..{episodes} (fixed initial states), state only"
    );
    for (k, &t) in tasks.iter().enumerate() {
        let lengths = &tally.lengths[k];
        let mean = if lengths.is_empty() {
            0.0
        } else {
            lengths.iter().sum::<usize>() as f64 / lengths.len() as f64
        };
        let mean_all = tally.all_steps[k] as f64 / episodes.max(1) as f64;
        println!(
            "  {t}  {:<22} {}/{episodes}  (mean length of successes {mean:.0} steps, of all episodes {mean_all:.0})",
            spec.tasks[k].name, tally.wins[k]
        );
    }
}
