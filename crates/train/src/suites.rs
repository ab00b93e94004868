//! Builds the suite a configuration names.

use envs::Suite;

use crate::config::SuiteConfig;
use crate::error::{Result, TrainError};

/// The suite named by `suite.name`.
pub fn build_suite(cfg: &SuiteConfig) -> Result<Box<dyn Suite>> {
    match cfg.name.as_str() {
        "builtin" => Ok(Box::new(envs::builtin::BuiltinSuite::new(
            cfg.builtin.clone(),
        )?)),
        "metaworld-mt10" => Ok(Box::new(envs::BridgeSuite::metaworld_mt10(
            cfg.bridge.clone(),
        )?)),
        other if envs::bridge::libero::benchmark_of(other).is_some() => Ok(Box::new(
            envs::BridgeSuite::libero(other, cfg.bridge.clone(), &cfg.libero)?,
        )),
        other if other.starts_with("gym:") => {
            let ids: Vec<String> = other["gym:".len()..]
                .split(',')
                .map(|s| s.trim().to_string())
                .collect();
            Ok(Box::new(envs::BridgeSuite::gym(&ids, cfg.bridge.clone())?))
        }
        other => Err(TrainError::config(
            "suite.name",
            format!(
                "unknown suite {other:?} (known: builtin, metaworld-mt10, libero-10, \
                 libero-spatial, libero-object, libero-goal, libero-90, gym:<EnvId>[,<EnvId>…])"
            ),
        )),
    }
}
