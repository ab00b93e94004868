//! Kaplan–Meier product-limit estimator with right censoring.
//!
//! Ties follow the usual convention (and lifelines'): a unit censored at time t is still at risk
//! at t, so events at t are divided by a risk set that includes it.

use serde::Serialize;

use crate::error::{Error, Result};

/// One unit: the time of its event, or of its censoring when `event` is false.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Observation {
    pub time: f64,
    pub event: bool,
}

/// The estimate at one distinct observed time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct KmStep {
    pub time: f64,
    /// Units still under observation just before `time`.
    pub at_risk: usize,
    pub events: usize,
    pub censored: usize,
    /// S(time): probability of no event up to and including `time`.
    pub survival: f64,
}

/// A fitted Kaplan–Meier curve: S = 1 before the first step, constant between steps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KaplanMeier {
    pub units: usize,
    pub steps: Vec<KmStep>,
}

impl KaplanMeier {
    /// The product-limit estimate S(t) = ∏_{t_i ≤ t} (1 − d_i / n_i) with right censoring: time
    /// to first collapse (paper §4 "Collapse metrics"; §5.3, the survival figure).
    pub fn fit(obs: &[Observation]) -> Result<Self> {
        if obs.is_empty() {
            return Err(Error::domain("kaplan-meier", "no observations"));
        }
        if let Some(o) = obs.iter().find(|o| !o.time.is_finite() || o.time < 0.0) {
            return Err(Error::domain(
                "kaplan-meier",
                format!("time {} is not a finite non-negative number", o.time),
            ));
        }
        let mut sorted = obs.to_vec();
        sorted.sort_by(|a, b| a.time.total_cmp(&b.time));
        let mut steps = Vec::new();
        let mut at_risk = sorted.len();
        let mut s = 1.0f64;
        let mut i = 0;
        while i < sorted.len() {
            let t = sorted[i].time;
            let (mut events, mut censored) = (0, 0);
            while i < sorted.len() && sorted[i].time == t {
                if sorted[i].event {
                    events += 1;
                } else {
                    censored += 1;
                }
                i += 1;
            }
            if events > 0 {
                s *= 1.0 - events as f64 / at_risk as f64;
            }
            steps.push(KmStep {
                time: t,
                at_risk,
                events,
                censored,
                survival: s,
            });
            at_risk -= events + censored;
        }
        Ok(KaplanMeier {
            units: sorted.len(),
            steps,
        })
    }

    /// S(t), right-continuous.
    pub fn survival_at(&self, t: f64) -> f64 {
        self.steps
            .iter()
            .take_while(|st| st.time <= t)
            .last()
            .map_or(1.0, |st| st.survival)
    }

    /// Total events.
    pub fn events(&self) -> usize {
        self.steps.iter().map(|s| s.events).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ob(time: f64, event: bool) -> Observation {
        Observation { time, event }
    }

    #[test]
    fn hand_derived_curve() {
        // Times 1,2+,3,3,4+,5 (+ = censored): S(1)=5/6, S(3)=5/6·(1−2/4)=5/12, S(5)=0.
        let km = KaplanMeier::fit(&[
            ob(3.0, true),
            ob(1.0, true),
            ob(2.0, false),
            ob(3.0, true),
            ob(4.0, false),
            ob(5.0, true),
        ])
        .unwrap();
        let s: Vec<f64> = km.steps.iter().map(|s| s.survival).collect();
        let want = [5.0 / 6.0, 5.0 / 6.0, 5.0 / 12.0, 5.0 / 12.0, 0.0];
        for (a, b) in s.iter().zip(want) {
            assert!((a - b).abs() < 1e-15, "{s:?}");
        }
        assert_eq!(km.steps[2].at_risk, 4);
        assert_eq!(km.survival_at(0.5), 1.0);
        assert!((km.survival_at(3.5) - 5.0 / 12.0).abs() < 1e-15);
        assert_eq!(km.events(), 4);
    }

    #[test]
    fn censored_at_event_time_stays_at_risk() {
        // After the event at t=1, three remain; at t=2 one event among those three (the unit
        // censored at 2 still counts): S(2) = 3/4 · 2/3.
        let km = KaplanMeier::fit(&[ob(1.0, true), ob(2.0, true), ob(2.0, false), ob(9.0, false)])
            .unwrap();
        assert!((km.survival_at(2.0) - 0.75 * (2.0 / 3.0)).abs() < 1e-15);
    }

    #[test]
    fn rejects_bad_input() {
        assert!(KaplanMeier::fit(&[]).is_err());
        assert!(KaplanMeier::fit(&[ob(f64::NAN, true)]).is_err());
    }
}
