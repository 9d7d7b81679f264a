//! The documents: wire types (edge units), channels, sample series, figures, tables and
//! reports. Free of the HTTP stack, so the command line uses them without a server.

pub mod channels;
pub mod figures;
pub mod frequency;
pub mod report;
pub mod report_html;
pub mod series;
pub mod wire;
