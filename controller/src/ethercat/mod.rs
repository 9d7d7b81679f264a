//! EtherCAT: an emulated chain of CiA 402 drives, down to the registers a MainDevice uses
//! (`esc`: memory, AL states, SII, sync managers, FMMUs, watchdog; `sii`: the EEPROM image;
//! `od` and `coe`: the object dictionary and its SDO server; `cia402`: the drive's state
//! machine; `cmd`: the datagram commands; `frame`: datagrams through the chain; `rig`: the
//! chain of a rig, its drives' firmware in front of the simulated plant; `description`: which
//! SubDevice is which part of the rig; `timing`: the fieldbus cycle's period; `socket` and `serve`:
//! the chain on a raw socket, `labconsole emulate --ethercat`), and `loopback`, an in-process frame pair
//! for ethercrab, the MainDevice the console uses.

mod bus;
pub mod cia402;
pub mod cmd;
pub mod coe;
pub mod description;
pub mod esc;
pub mod frame;
pub mod loopback;
pub mod master;
pub mod od;
mod pdo;
pub mod rig;
pub mod serve;
pub mod sii;
pub mod socket;
pub mod timing;

#[cfg(test)]
mod rig_tests;
#[cfg(test)]
mod tests;
