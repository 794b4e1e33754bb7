//! What an adversary can do (attack models, eqs. 12-16, and scripts) and what the robots do
//! against it (guards, W-MSR, authenticated samples).

pub mod attack;
pub mod auth;
pub mod defence;
pub mod sample;
