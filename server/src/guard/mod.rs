//! The guards every request passes: Host, Origin and token rules, rate limits and the
//! build pool's and connections' limits.

pub mod limits;
pub mod policy;
pub mod security;
