//! Named groups of tensors, by tensor-name prefix (first match wins; the rest fall in `other`),
//! and declared name aliases (one tensor stored under two names).

use serde::{Deserialize, Serialize};

use crate::error::{CkptError, Result};

/// The tensor-name prefixes of flowgate's own policy checkpoints (docs/checkpoints.md).
/// `frozen` is the instruction encoder, which never trains: the null control of every diff;
/// `norm` (the observation normaliser fixed from the demonstrations) never trains either.
pub const DEFAULT_GROUPS: [(&str, &str); 8] = [
    ("frozen", "instr."),
    ("norm", "norm."),
    ("obs_encoder", "obs."),
    ("trunk", "trunk."),
    ("head", "head."),
    ("value", "value."),
    ("noise", "noise."),
    ("controller", "controller."),
];

/// The group that catches every tensor no prefix matched.
pub const OTHER: &str = "other";
/// The name of the all-groups row.
pub const TOTAL: &str = "total";

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Group {
    pub name: String,
    pub prefix: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Groups {
    groups: Vec<Group>,
}

impl Groups {
    pub fn new(groups: Vec<Group>) -> Result<Groups> {
        for (i, g) in groups.iter().enumerate() {
            let spec = format!("{}={}", g.name, g.prefix);
            let reason = if g.name.is_empty() {
                Some("empty group name".to_string())
            } else if g.name == OTHER || g.name == TOTAL {
                Some(format!("{:?} is reserved", g.name))
            } else if groups[..i].iter().any(|h| h.name == g.name) {
                Some(format!("group {:?} given twice", g.name))
            } else {
                None
            };
            if let Some(reason) = reason {
                return Err(CkptError::BadGroup { spec, reason });
            }
        }
        Ok(Groups { groups })
    }

    /// flowgate's own policy groups ([`DEFAULT_GROUPS`]).
    pub fn flowgate_default() -> Groups {
        Groups {
            groups: DEFAULT_GROUPS
                .iter()
                .map(|(n, p)| Group {
                    name: n.to_string(),
                    prefix: p.to_string(),
                })
                .collect(),
        }
    }

    /// Parses `NAME=PREFIX` specs (the prefix may be empty: it then matches everything left).
    pub fn parse(specs: &[String]) -> Result<Groups> {
        let groups = specs
            .iter()
            .map(|s| {
                let (name, prefix) = s.split_once('=').ok_or_else(|| CkptError::BadGroup {
                    spec: s.clone(),
                    reason: "no '='".into(),
                })?;
                Ok(Group {
                    name: name.trim().to_string(),
                    prefix: prefix.to_string(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Groups::new(groups)
    }

    pub fn groups(&self) -> &[Group] {
        &self.groups
    }

    /// Index of the group a tensor belongs to; `self.groups().len()` means `other`.
    pub fn assign(&self, tensor: &str) -> usize {
        self.groups
            .iter()
            .position(|g| tensor.starts_with(&g.prefix))
            .unwrap_or(self.groups.len())
    }

    /// Group name by index, `other` included.
    pub fn name(&self, index: usize) -> &str {
        self.groups
            .get(index)
            .map(|g| g.name.as_str())
            .unwrap_or(OTHER)
    }
}

/// A declared second name: tensors named `dup_prefix + rest` are copies of
/// `canonical_prefix + rest` (PyTorch state dicts that hold one module under two attribute names).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Alias {
    pub dup_prefix: String,
    pub canonical_prefix: String,
}

impl Alias {
    /// Parses `DUP_PREFIX=CANONICAL_PREFIX`.
    pub fn parse(spec: &str) -> Result<Alias> {
        let bad = |reason: &str| CkptError::BadAlias {
            spec: spec.to_string(),
            reason: reason.to_string(),
        };
        let (d, c) = spec.split_once('=').ok_or_else(|| bad("no '='"))?;
        if d.is_empty() {
            return Err(bad("empty duplicate prefix"));
        }
        if d == c {
            return Err(bad("the two prefixes are the same"));
        }
        Ok(Alias {
            dup_prefix: d.to_string(),
            canonical_prefix: c.to_string(),
        })
    }

    /// The canonical name `tensor` is a second name for, if it carries the duplicate prefix.
    pub fn canonical_of(&self, tensor: &str) -> Option<String> {
        tensor
            .strip_prefix(&self.dup_prefix)
            .map(|rest| format!("{}{rest}", self.canonical_prefix))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_matching_prefix_wins_and_the_rest_is_other() {
        let g = Groups::parse(&["expert=model.expert.".into(), "model=model.".into()]).unwrap();
        assert_eq!(g.name(g.assign("model.expert.l0.w")), "expert");
        assert_eq!(g.name(g.assign("model.vlm.l0.w")), "model");
        assert_eq!(g.name(g.assign("value.w")), OTHER);
        // Order matters: a broad prefix first swallows the narrow one.
        let g = Groups::parse(&["model=model.".into(), "expert=model.expert.".into()]).unwrap();
        assert_eq!(g.name(g.assign("model.expert.l0.w")), "model");
    }

    #[test]
    fn default_groups_follow_the_documented_prefixes() {
        let g = Groups::flowgate_default();
        for (name, tensor) in [
            ("frozen", "instr.embed.weight"),
            ("norm", "norm.obs_mean"),
            ("obs_encoder", "obs.l0.weight"),
            ("trunk", "trunk.l3.bias"),
            ("head", "head.out.weight"),
            ("value", "value.l1.weight"),
            ("noise", "noise.log_sigma.weight"),
            ("controller", "controller.novelty.l0.weight"),
            (OTHER, "trunkless.w"),
        ] {
            assert_eq!(g.name(g.assign(tensor)), name, "{tensor}");
        }
    }

    #[test]
    fn bad_specs_are_refused_with_the_spec() {
        for (spec, want) in [
            ("trunk", "no '='"),
            ("=x.", "empty"),
            ("other=x.", "reserved"),
        ] {
            let err = Groups::parse(&[spec.into()]).unwrap_err().to_string();
            assert!(err.contains(spec) && err.contains(want), "{err}");
        }
        let err = Groups::parse(&["a=x.".into(), "a=y.".into()]).unwrap_err();
        assert!(err.to_string().contains("twice"));
        assert!(Alias::parse("a.=a.").is_err());
        assert_eq!(
            Alias::parse("flow_model.=policy.model.")
                .unwrap()
                .canonical_of("flow_model.l0.w")
                .as_deref(),
            Some("policy.model.l0.w")
        );
    }
}
