//! Shared by the trainer's integration tests: a run configuration small enough for CI.

use train::Config;

/// BC, scans, rollouts and the network cut down to seconds; `extra` overrides come after.
pub fn tiny(extra: &[&str]) -> Config {
    let sets: Vec<String> = [
        "bc.demos_per_task=2",
        "bc.epochs=2",
        "bc.batch_size=128",
        "scan.episodes_per_task=2",
        "scan.envs=8",
        "rollout.slots_per_task=1",
        "rollout.steps=6",
        "rollout.accumulation=2",
        "ppo.micro_batch=20",
        "policy.hidden=64",
        "policy.depth=2",
        "policy.prefix_dim=32",
        "policy.value_hidden=[64, 32]",
        "arm.controller.ensemble_size=2",
    ]
    .iter()
    .chain(extra)
    .map(|s| s.to_string())
    .collect();
    Config::resolve(None, &sets).unwrap()
}
