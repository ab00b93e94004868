//! Exploration-noise arms.
