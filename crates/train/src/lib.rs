//! Behaviour cloning, rollout, PPO, scans, runs and campaigns.
