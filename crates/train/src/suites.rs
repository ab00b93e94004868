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
        other => Err(TrainError::config(
            "suite.name",
            format!("unknown suite {other:?} (known: builtin)"),
        )),
    }
}
