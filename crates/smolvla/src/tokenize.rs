//! The instruction, tokenized as LeRobot's SmolVLA pre-processor does
//! (`NewLineTaskProcessorStep` + `TokenizerProcessorStep`): "\n" appended when missing, the
//! tokenizer's own special-token rule, truncated to `tokenizer_max_length`, right-padded with the
//! tokenizer's pad token to the longest row (`pad_language_to = "longest"`, LeRobot's default)
//! or to `tokenizer_max_length` (`"max_length"`).

use std::path::Path;

use tch::{Kind, Tensor};
use tokenizers::{PaddingDirection, PaddingParams, PaddingStrategy, Tokenizer, TruncationParams};

use crate::error::{Result, SmolVlaError};

/// A `tokenizer.json` with the pad token of its `tokenizer_config.json`.
pub struct LangTokenizer {
    tok: Tokenizer,
    pad_id: u32,
    pad_token: String,
}

fn err(file: &Path, reason: impl Into<String>) -> SmolVlaError {
    SmolVlaError::Checkpoint {
        file: file.display().to_string(),
        reason: reason.into(),
    }
}

impl LangTokenizer {
    /// Reads `dir/tokenizer.json` and the pad token named by `dir/tokenizer_config.json`
    /// (`pad_token`, a string or `{"content": …}`), falling back to tokenizer.json's padding.
    pub fn from_dir(dir: &Path) -> Result<LangTokenizer> {
        let file = dir.join("tokenizer.json");
        let tok = Tokenizer::from_file(&file).map_err(|e| err(&file, e.to_string()))?;
        let cfg_file = dir.join("tokenizer_config.json");
        let pad_token = match std::fs::read_to_string(&cfg_file) {
            Ok(text) => {
                let v: serde_json::Value =
                    serde_json::from_str(&text).map_err(|e| err(&cfg_file, e.to_string()))?;
                match &v["pad_token"] {
                    serde_json::Value::String(s) => Some(s.clone()),
                    serde_json::Value::Object(o) => {
                        o.get("content").and_then(|c| c.as_str()).map(String::from)
                    }
                    _ => None,
                }
            }
            Err(_) => None,
        }
        .or_else(|| tok.get_padding().map(|p| p.pad_token.clone()))
        .ok_or_else(|| {
            err(
                &cfg_file,
                "no pad_token (tokenizer_config.json or tokenizer.json padding)",
            )
        })?;
        let pad_id = tok.token_to_id(&pad_token).ok_or_else(|| {
            err(
                &file,
                format!("pad token {pad_token:?} is not in the vocabulary"),
            )
        })?;
        Ok(LangTokenizer {
            tok,
            pad_id,
            pad_token,
        })
    }

    /// Token ids `[B, L]` (int64) and attention mask `[B, L]` (bool).
    pub fn encode(
        &self,
        tasks: &[String],
        max_len: usize,
        pad_to_max: bool,
    ) -> Result<(Tensor, Tensor)> {
        let texts: Vec<String> = tasks
            .iter()
            .map(|t| {
                if t.ends_with('\n') {
                    t.clone()
                } else {
                    format!("{t}\n")
                }
            })
            .collect();
        let mut tok = self.tok.clone();
        let tok = tok
            .with_truncation(Some(TruncationParams {
                max_length: max_len,
                ..Default::default()
            }))
            .map_err(|e| SmolVlaError::Invalid {
                op: "tokenize",
                reason: e.to_string(),
            })?
            .with_padding(Some(PaddingParams {
                strategy: if pad_to_max {
                    PaddingStrategy::Fixed(max_len)
                } else {
                    PaddingStrategy::BatchLongest
                },
                direction: PaddingDirection::Right,
                pad_id: self.pad_id,
                pad_token: self.pad_token.clone(),
                ..Default::default()
            }));
        let enc = tok
            .encode_batch(texts, true)
            .map_err(|e| SmolVlaError::Invalid {
                op: "tokenize",
                reason: e.to_string(),
            })?;
        let b = enc.len() as i64;
        let l = enc.first().map_or(0, |e| e.get_ids().len()) as i64;
        let ids: Vec<i64> = enc
            .iter()
            .flat_map(|e| e.get_ids().iter().map(|&i| i as i64))
            .collect();
        let mask: Vec<i64> = enc
            .iter()
            .flat_map(|e| e.get_attention_mask().iter().map(|&m| m as i64))
            .collect();
        Ok((
            Tensor::from_slice(&ids).view([b, l]),
            Tensor::from_slice(&mask).view([b, l]).to_kind(Kind::Bool),
        ))
    }
}
