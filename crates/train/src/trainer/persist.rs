//! What the trainer writes for a set of weights: the tare, canonical scans and checkpoints, in
//! the order that lets a run killed at any moment resume bit-exactly.

use std::time::Instant;

use measure::log::IterationLog;
use measure::scan::{ScanKind, ScanRecord};

use super::open::Pretrained;
use super::{record, scan_due, Trainer};
use crate::error::Result;
use crate::pretrain::protocol;
use crate::rundir;
use crate::scan::{self, ScanRequest};

impl Trainer {
    /// Step 6 of an iteration, for the new weights of iteration `self.state.iteration`: their
    /// checkpoint (when due) is serialized, their scan (when due) taken and written, then the
    /// iteration's record `rec` is appended to the log, and only then is the checkpoint written,
    /// its manifest last. Killed at any moment, the run leaves checkpoints that each come with
    /// their scan and every log line before them, and a resume goes back to the newest such one.
    pub(super) fn persist(&mut self, rec: &mut IterationLog) -> Result<Option<ScanRecord>> {
        let cfg = &self.cfg;
        let it = self.state.iteration;
        let scan_due = scan_due(cfg, it);
        let ckpt_due = scan_due
            || (cfg.run.checkpoint_every > 0 && it.is_multiple_of(cfg.run.checkpoint_every))
            || cfg.run.extra_checkpoints.contains(&it);
        let files = if ckpt_due {
            let t = Instant::now();
            let f = self.state.serialize()?;
            rec.seconds.checkpoint = t.elapsed().as_secs_f64();
            Some(f)
        } else {
            None
        };
        let mut scan = None;
        if scan_due {
            let t = Instant::now();
            let (model, _) = files.as_ref().expect("a scan iteration has a checkpoint");
            let sha = ckpt::checkpoint::sha256_hex(model);
            let s = self.scan_weights(model, it, ScanKind::Canonical, &sha)?;
            rundir::write_scan(&rundir::scan_path(&self.run, it), &s)?;
            rec.seconds.scan = t.elapsed().as_secs_f64();
            scan = Some(s);
        }
        record::append(&self.run, rec)?;
        if let Some((model, state)) = files {
            self.state.write(&self.run, &model, &state)?;
        }
        Ok(scan)
    }

    /// A checkpoint of the current iteration for a run stopped by a signal, unless it has one:
    /// the resume then continues from exactly here. Like `run.extra_checkpoints` it has no scan,
    /// and an iteration without a scan is never a window end of the movement instruments.
    pub(super) fn checkpoint_for_stop(&self) -> Result<()> {
        let dir = ckpt::checkpoint_dir(&self.run, self.state.iteration);
        if ckpt::verify(&dir).is_ok() {
            return Ok(());
        }
        self.state.save(&self.run)
    }

    /// Iteration 0's scan: the pretrained directory's tare if it was taken on this protocol and
    /// instrument, else a fresh scan of the starting weights.
    pub(super) fn write_tare(&self, pre: &Pretrained) -> Result<()> {
        let path = rundir::scan_path(&self.run, 0);
        let spec = self.suite.spec().clone();
        let want = protocol(&self.cfg, &spec, self.cfg.scan.noise_seed);
        let inst = scan::instrument(
            &self.cfg.scan.instrument,
            self.cfg.precision,
            self.state.model.block_rows(),
            self.cfg.scan.threads,
        );
        if let Some(dir) = &pre.run_dir {
            let p = rundir::scan_path(dir, 0);
            if p.exists() {
                let mut s = rundir::read_scan(&p)?;
                if s.protocol == want
                    && s.instrument.id == inst.id
                    && s.weights_sha256 == pre.sha256
                {
                    s.run = self.run_name();
                    s.arm = self.cfg.arm.kind.as_str().into();
                    s.seed = self.cfg.seed;
                    s.kind = ScanKind::Tare;
                    return rundir::write_scan(&path, &s);
                }
            }
        }
        let bytes = self.state.model.to_bytes(&[])?;
        let rec = self.scan_weights(&bytes, 0, ScanKind::Tare, &pre.sha256)?;
        rundir::write_scan(&path, &rec)
    }

    fn run_name(&self) -> String {
        self.run
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    }

    /// A canonical scan (or the tare) of the model file `bytes`, the weights of `iteration`.
    fn scan_weights(
        &self,
        bytes: &[u8],
        iteration: u64,
        kind: ScanKind,
        sha: &str,
    ) -> Result<ScanRecord> {
        let spec = self.suite.spec().clone();
        let label = format!("{} (iteration {iteration})", self.run.display());
        let r = scan::scan(
            self.suite.as_ref(),
            &ScanRequest {
                model_bytes: bytes,
                model_label: &label,
                precision: self.cfg.precision,
                protocol: protocol(&self.cfg, &spec, self.cfg.scan.noise_seed),
                envs: self.cfg.scan.envs,
                threads: self.cfg.scan.threads,
                instrument: self.cfg.scan.instrument.clone(),
                kind,
                run: self.run_name(),
                arm: self.cfg.arm.kind.as_str().into(),
                seed: self.cfg.seed,
                iteration,
                weights_sha256: sha.to_string(),
                progress: false,
            },
        );
        // The scan ran its workers at one intra-op thread each; training continues at its own.
        tch::set_num_threads(self.cfg.threads as i32);
        r
    }
}
