//! Plays the scripted expert on one built-in episode and prints the scene every N steps.
//! `cargo run -p envs --example render -- [TASK-NAME] [EPISODE-INDEX] [EVERY]`

use envs::builtin::{BuiltinSuite, ACT_DIM, TASKS};
use envs::{EpisodeId, StepOut, VecEnv};

fn main() {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "drawer-blue".into());
    let Some(task) = TASKS.iter().position(|t| t.name() == name) else {
        let names: Vec<&str> = TASKS.iter().map(|t| t.name()).collect();
        eprintln!(
            "error: no task named {name:?}; the tasks are {}",
            names.join(", ")
        );
        std::process::exit(2);
    };
    let parse = |a: Option<String>, what: &str, default: u64| {
        a.map(|s| {
            s.parse().unwrap_or_else(|_| {
                eprintln!("error: {what} must be a whole number, got {s:?}");
                std::process::exit(2)
            })
        })
        .unwrap_or(default)
    };
    let index = parse(args.next(), "EPISODE-INDEX", 0);
    let every = parse(args.next(), "EVERY", 40).max(1) as usize;
    let suite = BuiltinSuite::default();
    let mut env = suite.make_env(&[task]).expect("a listed task");
    env.reset(
        0,
        EpisodeId {
            task,
            index,
            seed: 0,
        },
    )
    .expect("reset");
    println!("{}", env.render(0).expect("reset slot"));
    let (mut a, mut out) = ([0.0f32; ACT_DIM], [StepOut::default()]);
    loop {
        env.expert(&[0], &mut a).expect("expert");
        env.step(&[0], &a, &mut out).expect("step");
        let p = env.progress(0).expect("reset slot");
        if out[0].done() || p.steps % every == 0 {
            println!("{}", env.render(0).expect("reset slot"));
        }
        if out[0].done() {
            break;
        }
    }
}
