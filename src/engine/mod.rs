//! The numerical core every solver shares: soft and hard Bellman backups over the compiled
//! sparse rows, policy-evaluation systems, the exact γ = 1 partition function, action
//! elimination and the per-thread replicated sweeps.

pub(crate) mod bellman;
pub(crate) mod elimination;
pub mod evaluation;
pub(crate) mod partition;
pub(crate) mod replicated;
