//! Plain statistics the instruments are built from: Wilson intervals, moments, Fisher's exact
//! test, Spearman's rank correlation and the Kaplan–Meier estimator. Each is checked against
//! published values and against an independent implementation (tests/oracle).

pub mod fisher;
pub mod km;
pub mod moments;
pub mod rank;
pub mod wilson;

pub use fisher::{fisher_min_attainable, fisher_two_sided, FisherResult};
pub use km::{KaplanMeier, KmStep, Observation};
pub use moments::{mean, moments, population_sd, sample_sd, Moments};
pub use rank::{average_ranks, pearson, spearman};
pub use wilson::{wilson, wilson_at_rate, Wilson, Z95};
