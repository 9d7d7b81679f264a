//! EtherCAT frames as they travel a chain of emulated ESCs: the Ethernet header, the EtherCAT
//! header and its datagrams (ETG.1000.4), each handed to every ESC in order, as the frame
//! passes through the chain and comes back.

use super::cmd;
use super::esc::Esc;

/// The EtherType of EtherCAT.
pub const ETHERTYPE: u16 = 0x88A4;

/// Why a frame is not passed on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Shorter than its headers say.
    #[error("a frame cut short")]
    Short,
    /// Another EtherType.
    #[error("not an EtherCAT frame")]
    NotEthercat,
    /// An EtherCAT header of another type than datagrams.
    #[error("an EtherCAT frame of type {0}, not datagrams")]
    Type(u8),
}

/// The chain: its ESCs in the order a frame passes them.
pub struct Chain {
    /// The SubDevices.
    pub escs: Vec<Esc>,
}

impl Chain {
    /// The local time of the first SYNC0 event after `after_ns` and its cycle, ns, on the first
    /// SubDevice whose cyclic unit runs SYNC0 (the MainDevice starts them all on one system
    /// time), if any does.
    pub fn next_sync0(&self, after_ns: u64) -> Option<(u64, u64)> {
        self.escs.iter().find_map(|e| e.next_sync0(after_ns))
    }

    /// A chain of `escs` (the last one ends it).
    pub fn new(mut escs: Vec<Esc>) -> Chain {
        let n = escs.len();
        for (k, e) in escs.iter_mut().enumerate() {
            e.last = k + 1 == n;
        }
        Chain { escs }
    }

    /// Passes an Ethernet frame through the chain in place; the answer carries the source
    /// address with its locally-administered bit set, as a real chain's last port returns it.
    pub fn process(&mut self, frame: &mut [u8]) -> Result<(), FrameError> {
        if frame.len() < 16 {
            return Err(FrameError::Short);
        }
        if u16::from_be_bytes([frame[12], frame[13]]) != ETHERTYPE {
            return Err(FrameError::NotEthercat);
        }
        let h = u16::from_le_bytes([frame[14], frame[15]]);
        let kind = (h >> 12) as u8;
        if kind != 1 {
            return Err(FrameError::Type(kind));
        }
        let total = usize::from(h & 0x07FF);
        if 16 + total > frame.len() {
            return Err(FrameError::Short);
        }
        let now = crate::live::os::now_ns();
        for e in &mut self.escs {
            e.now_ns = now;
        }
        self.datagrams(&mut frame[16..16 + total])?;
        frame[6] |= 0x02;
        Ok(())
    }

    fn datagrams(&mut self, mut body: &mut [u8]) -> Result<(), FrameError> {
        loop {
            if body.len() < 12 {
                return Err(FrameError::Short);
            }
            let c = body[0];
            let mut adp = u16::from_le_bytes([body[2], body[3]]);
            let ado = u16::from_le_bytes([body[4], body[5]]);
            let logical = u32::from_le_bytes([body[2], body[3], body[4], body[5]]);
            let flags = u16::from_le_bytes([body[6], body[7]]);
            let len = usize::from(flags & 0x07FF);
            let more = flags & 0x8000 != 0;
            if body.len() < 12 + len {
                return Err(FrameError::Short);
            }
            let (head, rest) = body.split_at_mut(10 + len);
            let mut wkc = u16::from_le_bytes([rest[0], rest[1]]);
            for e in &mut self.escs {
                e.datagram(c, &mut adp, ado, logical, &mut head[10..], &mut wkc);
            }
            if !matches!(c, cmd::LRD | cmd::LWR | cmd::LRW) {
                head[2..4].copy_from_slice(&adp.to_le_bytes());
            }
            rest[..2].copy_from_slice(&wkc.to_le_bytes());
            body = &mut rest[2..];
            if !more {
                return Ok(());
            }
        }
    }
}
