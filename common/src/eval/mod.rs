//! What a trace shows: metrics (the paper's Table 2), the certificate's coverage of the running
//! loop, attack detection and damage, and ensemble statistics. Reads records; knows nothing of
//! how they were made.

pub mod assess;
pub mod certificate;
pub mod compare;
pub mod metrics;
pub mod stats;
