//! Datagram command codes (ETG.1000.4, table 12).

/// Auto-increment physical read.
pub const APRD: u8 = 1;
/// Auto-increment physical write.
pub const APWR: u8 = 2;
/// Auto-increment physical read-write.
pub const APRW: u8 = 3;
/// Configured-address physical read.
pub const FPRD: u8 = 4;
/// Configured-address physical write.
pub const FPWR: u8 = 5;
/// Configured-address physical read-write.
pub const FPRW: u8 = 6;
/// Broadcast read.
pub const BRD: u8 = 7;
/// Broadcast write.
pub const BWR: u8 = 8;
/// Broadcast read-write.
pub const BRW: u8 = 9;
/// Logical read.
pub const LRD: u8 = 10;
/// Logical write.
pub const LWR: u8 = 11;
/// Logical read-write.
pub const LRW: u8 = 12;
/// Auto-increment read multiple write.
pub const ARMW: u8 = 13;
/// Configured read multiple write.
pub const FRMW: u8 = 14;
