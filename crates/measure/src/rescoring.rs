//! Run-to-run rescoring SD (paper appendix "Measurement protocol", the rulers): the sample SD of several scans of the same
//! weights, changing only the noise seed, beside the Wilson half-width of one scan.
//!
//! A set is a checkpoint — (run, iteration, instrument) — with at least one complete repeat
//! scan. The canonical (or tare) scan of the same weights is included when present and
//! complete: it is one more scoring of those weights under the same protocol, and the paper's
//! constant (0.0375 over 127, 132, 118, 115 of 210) is computed that way. Because a reader who
//! stops at the repeat scans recovers a different constant (0.0432 from the three repeats), the
//! repeats-only SD is reported beside it. A canonical scan whose recorded weights digest differs
//! from the repeats' is a different set of weights and is not included (and is said so).

use std::collections::BTreeMap;

use serde::Serialize;

use crate::collapse::excluded_text;
use crate::error::{Error, Result};
use crate::input::bounds::add_counts;
use crate::input::{Dataset, Excluded, Run, Scan};
use crate::scan::ScanKind;
use crate::stats::{sample_sd, wilson_at_rate, Z95};
use crate::table::{num, Table};

/// One scan in a rescoring set.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RescoreScan {
    pub kind: ScanKind,
    pub source: String,
    pub noise_seed: Option<u64>,
    pub successes: u64,
    pub episodes: u64,
    pub rate: f64,
}

/// Repeat scans of one checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RescoreSet {
    pub run: String,
    pub arm: String,
    pub seed: u64,
    pub iteration: u64,
    pub instrument: String,
    pub scans: Vec<RescoreScan>,
    /// Whether the canonical (or tare) scan of the same weights is among `scans`.
    pub canonical_included: bool,
    /// Why a canonical scan of that iteration was left out, if one was.
    pub canonical_note: Option<String>,
    pub mean_rate: f64,
    /// Sample SD (n − 1) of the rates of all included scans; `None` with a single scan.
    pub sd: Option<f64>,
    /// Sample SD of the repeat scans alone; `None` with fewer than two.
    pub sd_repeats_only: Option<f64>,
    /// All included successes over all included episodes.
    pub pooled_rate: f64,
    /// Episodes of one scan (all included scans have the same total).
    pub episodes_per_scan: u64,
    /// Wilson 95% half-width of one scan of `episodes_per_scan` episodes at `pooled_rate`.
    pub half_width: f64,
    /// `sd / half_width`.
    pub sd_over_half_width: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RescoringReport {
    pub sets: Vec<RescoreSet>,
    pub excluded: Vec<Excluded>,
}

fn rs(s: &Scan) -> Result<RescoreScan> {
    let (k, n) = s.totals()?;
    Ok(RescoreScan {
        kind: s.kind,
        source: s.source.clone(),
        noise_seed: s.noise_seed,
        successes: k,
        episodes: n,
        rate: k as f64 / n as f64,
    })
}

/// Every rescoring set of the inputs.
pub fn rescoring(ds: &Dataset) -> Result<RescoringReport> {
    let mut sets = Vec::new();
    for run in &ds.runs {
        let mut groups: BTreeMap<(u64, &str), Vec<&Scan>> = BTreeMap::new();
        for s in run
            .scans
            .iter()
            .filter(|s| s.kind == ScanKind::Repeat && s.is_complete())
        {
            groups
                .entry((s.iteration, &s.instrument))
                .or_default()
                .push(s);
        }
        for ((iteration, instrument), repeats) in groups {
            sets.push(rescore_set(run, iteration, instrument, &repeats)?);
        }
    }
    Ok(RescoringReport {
        sets,
        excluded: ds.excluded(),
    })
}

/// One checkpoint's set: its repeats (which must have scored one set of weights), the
/// canonical scan of the same weights where it qualifies, both SDs and the one-scan ruler.
fn rescore_set(
    run: &Run,
    iteration: u64,
    instrument: &str,
    repeats: &[&Scan],
) -> Result<RescoreSet> {
    let digest = repeats_digest(run, iteration, instrument, repeats)?;
    let (canon, note) = canonical_of(run, iteration, instrument, digest);
    let mut scans: Vec<RescoreScan> = canon.iter().map(|c| rs(c)).collect::<Result<_>>()?;
    for s in repeats {
        scans.push(rs(s)?);
    }
    let episodes = one_total(run, iteration, instrument, &scans)?;
    let rates: Vec<f64> = scans.iter().map(|s| s.rate).collect();
    let rep_rates: Vec<f64> = scans[usize::from(canon.is_some())..]
        .iter()
        .map(|s| s.rate)
        .collect();
    // The second ruler, the run-to-run SD of rescoring one set of weights (paper §4 "Two
    // rulers": 0.0375 over four scans).
    let sd = (rates.len() >= 2).then(|| sample_sd(&rates)).transpose()?;
    let sd_rep = (rep_rates.len() >= 2)
        .then(|| sample_sd(&rep_rates))
        .transpose()?;
    let (k, n) = add_counts(
        scans
            .iter()
            .map(|s| (s.successes, s.episodes, "(all tasks)", s.source.as_str())),
    )?;
    let pooled_rate = k as f64 / n as f64;
    // The first ruler beside it: one scan's Wilson half-width (§4 "Two rulers").
    let hw = wilson_at_rate(pooled_rate, episodes, Z95)?.half_width;
    Ok(RescoreSet {
        run: run.name.clone(),
        arm: run.arm.clone(),
        seed: run.seed,
        iteration,
        instrument: instrument.to_string(),
        canonical_included: canon.is_some(),
        canonical_note: note,
        mean_rate: rates.iter().sum::<f64>() / rates.len() as f64,
        sd,
        sd_repeats_only: sd_rep,
        pooled_rate,
        episodes_per_scan: episodes,
        half_width: hw,
        sd_over_half_width: sd.map(|s| s / hw),
        scans,
    })
}

/// The weights digest the repeats recorded (the first in sorted order; `None` when none
/// recorded one); repeats that scored different weights are an error.
fn repeats_digest<'a>(
    run: &Run,
    iteration: u64,
    instrument: &str,
    repeats: &[&'a Scan],
) -> Result<Option<&'a str>> {
    let mut digests: Vec<&str> = repeats
        .iter()
        .filter_map(|s| s.weights_sha256.as_deref())
        .collect();
    digests.sort();
    digests.dedup();
    if digests.len() > 1 {
        let each: Vec<String> = repeats
            .iter()
            .filter_map(|s| Some(format!("{} in {}", s.weights_sha256.as_deref()?, s.source)))
            .collect();
        return Err(Error::Inconsistent {
            run: run.name.clone(),
            reason: format!(
                "repeat scans at iteration {iteration} on {instrument:?} scored different \
                 weights (sha256 {})",
                each.join("; ")
            ),
        });
    }
    Ok(digests.first().copied())
}

/// The canonical (or tare) scan of the repeats' weights, or why a scan of that iteration was
/// left out (incomplete, or another weights digest).
fn canonical_of<'a>(
    run: &'a Run,
    iteration: u64,
    instrument: &str,
    digest: Option<&str>,
) -> (Option<&'a Scan>, Option<String>) {
    let canon = run.scans.iter().find(|s| {
        s.kind != ScanKind::Repeat && s.iteration == iteration && s.instrument == instrument
    });
    match canon {
        Some(c) if !c.is_complete() => (None, Some(format!("{} is incomplete", c.source))),
        Some(c) => match (c.weights_sha256.as_deref(), digest) {
            (Some(a), Some(b)) if a != b => (
                None,
                Some(format!(
                    "{} scored other weights (sha256 {a}, repeats {b})",
                    c.source
                )),
            ),
            _ => (Some(c), None),
        },
        None => (None, None),
    }
}

/// The episodes of one scan, which every scan of a set must share (else their rates are not
/// one ruler).
fn one_total(run: &Run, iteration: u64, instrument: &str, scans: &[RescoreScan]) -> Result<u64> {
    let totals: Vec<u64> = scans.iter().map(|s| s.episodes).collect();
    if totals.iter().any(|&t| t != totals[0]) {
        let each: Vec<String> = scans
            .iter()
            .map(|s| format!("{} episodes in {}", s.episodes, s.source))
            .collect();
        return Err(Error::Inconsistent {
            run: run.name.clone(),
            reason: format!(
                "scans of iteration {iteration} on {instrument:?} have different episode \
                 totals ({}); their rates are not one ruler",
                each.join("; ")
            ),
        });
    }
    Ok(totals[0])
}

impl RescoringReport {
    pub fn to_text(&self) -> String {
        let mut out = String::from(
            "Rescoring: scans of the same weights (canonical scan included where present)\n",
        );
        let mut t = Table::new(&[
            "run",
            "iteration",
            "instrument",
            "scans",
            "rates",
            "sd",
            "sd_repeats",
            "pooled",
            "half_width",
            "sd/half_width",
        ]);
        for s in &self.sets {
            let rates: Vec<String> = s
                .scans
                .iter()
                .map(|x| {
                    let tag = if x.kind == ScanKind::Repeat { "" } else { "*" };
                    format!("{}/{}{tag}", x.successes, x.episodes)
                })
                .collect();
            t.row(vec![
                s.run.clone(),
                s.iteration.to_string(),
                s.instrument.clone(),
                s.scans.len().to_string(),
                rates.join(" "),
                num(s.sd, 4),
                num(s.sd_repeats_only, 4),
                format!("{:.4}", s.pooled_rate),
                format!("{:.4}", s.half_width),
                num(s.sd_over_half_width, 3),
            ]);
        }
        if t.is_empty() {
            out.push_str("no checkpoint has a complete repeat scan\n");
        } else {
            out.push_str(&t.render());
            out.push_str("* = the canonical (or tare) scan of the same weights\n");
        }
        for s in &self.sets {
            if let Some(n) = &s.canonical_note {
                out.push_str(&format!(
                    "note: {} iteration {}: canonical scan not included: {n}\n",
                    s.run, s.iteration
                ));
            }
        }
        out.push_str(&excluded_text(&self.excluded));
        out
    }
}
