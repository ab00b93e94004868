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
        "robomimic-can" => Ok(Box::new(envs::BridgeSuite::robomimic_can_with(
            cfg.bridge.clone(),
            &cfg.robomimic,
        )?)),
        other if other.starts_with("kitchen-") => {
            match envs::BridgeSuite::kitchen(other, cfg.bridge.clone()) {
                Some(s) => Ok(Box::new(s?)),
                None => Err(TrainError::config(
                    "suite.name",
                    format!(
                        "unknown kitchen suite {other:?} (known: kitchen-complete, \
                         kitchen-partial, kitchen-mixed)"
                    ),
                )),
            }
        }
        other if other.starts_with(envs::mujoco::PREFIX) => {
            match envs::mujoco::MujocoSuite::by_name(other, &cfg.mujoco) {
                Some(s) => Ok(Box::new(s?)),
                None => Err(TrainError::config(
                    "suite.name",
                    format!("unknown MuJoCo suite {other:?} (known: {})", mujoco_names()),
                )),
            }
        }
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
                "unknown suite {other:?} (known: builtin, metaworld-mt10, kitchen-complete, \
                 kitchen-partial, kitchen-mixed, robomimic-can, libero-10, libero-spatial, \
                 libero-object, libero-goal, libero-90, {}, gym:<EnvId>[,<EnvId>…])",
                mujoco_names()
            ),
        )),
    }
}

/// The MuJoCo locomotion suites' names, comma-separated.
fn mujoco_names() -> String {
    envs::mujoco::Locomotion::ALL
        .iter()
        .map(|t| format!("{}{}", envs::mujoco::PREFIX, t.id()))
        .collect::<Vec<_>>()
        .join(", ")
}
