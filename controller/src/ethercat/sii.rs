//! The SII EEPROM image of an emulated SubDevice (ETG.1000.6 / ETG.2010): identity, the
//! mailbox's place and protocols, and the categories a MainDevice parses (strings, general,
//! FMMU, sync managers), in 16-bit words.

/// The identity a MainDevice checks against its rig description.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// Vendor id (0x1018:01).
    pub vendor: u32,
    /// Product code (0x1018:02).
    pub product: u32,
    /// Revision (0x1018:03).
    pub revision: u32,
    /// Serial number (0x1018:04).
    pub serial: u32,
}

/// Where the sync managers' buffers live in the ESC's process memory.
pub mod layout {
    /// SM0, the mailbox the MainDevice writes.
    pub const MBX_OUT: u16 = 0x1000;
    /// SM1, the mailbox the MainDevice reads.
    pub const MBX_IN: u16 = 0x1080;
    /// Each mailbox's length, bytes.
    pub const MBX_LEN: u16 = 128;
    /// SM2, the outputs (RxPDO).
    pub const OUTPUTS: u16 = 0x1100;
    /// SM3, the inputs (TxPDO).
    pub const INPUTS: u16 = 0x1180;
}

/// The image's words.
pub fn image(id: &Identity, name: &str) -> Vec<u16> {
    use layout::*;
    let mut w = vec![0u16; 0x40];
    // Words 0..7: the ESC's configuration area; word 7 its CRC.
    w[0] = 0x0C80; // PDI control: none (an emulated application)
    let put32 = |w: &mut Vec<u16>, at: usize, v: u32| {
        w[at] = v as u16;
        w[at + 1] = (v >> 16) as u16;
    };
    put32(&mut w, 0x08, id.vendor);
    put32(&mut w, 0x0A, id.product);
    put32(&mut w, 0x0C, id.revision);
    put32(&mut w, 0x0E, id.serial);
    w[0x18] = MBX_OUT;
    w[0x19] = MBX_LEN;
    w[0x1A] = MBX_IN;
    w[0x1B] = MBX_LEN;
    w[0x1C] = 0x0004; // CoE
    w[0x3E] = 0x000F; // 2 KiB (16 Kibit), in KiBit - 1
    w[0x3F] = 0x0001; // version
    let crc = crc8(&w[..7]);
    w[7] = u16::from(crc);
    // Strings (10): 1: the name.
    let mut strings = vec![1u8, name.len().min(64) as u8];
    strings.extend(name.bytes().take(64));
    category(&mut w, 10, &strings);
    // General (30): order string 1, name string 1; CoE: SDO, PDO assign, PDO config.
    let mut general = [0u8; 32];
    general[2] = 1;
    general[3] = 1;
    general[5] = 0x01 | 0x04 | 0x08;
    category(&mut w, 30, &general);
    // FMMU (40): FMMU0 outputs, FMMU1 inputs.
    category(&mut w, 40, &[0x01, 0x02]);
    // Sync managers (41): the two mailboxes, then outputs and inputs (their lengths come from
    // the PDO mapping).
    let sm = |start: u16, len: u16, ctrl: u8, kind: u8| {
        let mut b = [0u8; 8];
        b[..2].copy_from_slice(&start.to_le_bytes());
        b[2..4].copy_from_slice(&len.to_le_bytes());
        b[4] = ctrl;
        b[6] = 0x01;
        b[7] = kind;
        b
    };
    let mut sms = Vec::new();
    sms.extend(sm(MBX_OUT, MBX_LEN, 0x26, 1));
    sms.extend(sm(MBX_IN, MBX_LEN, 0x22, 2));
    sms.extend(sm(OUTPUTS, 0, 0x64, 3));
    sms.extend(sm(INPUTS, 0, 0x20, 4));
    category(&mut w, 41, &sms);
    w.push(0xFFFF);
    w.push(0x0000);
    w
}

/// Appends a category: type, length in words, data (padded to a whole word).
fn category(w: &mut Vec<u16>, kind: u16, data: &[u8]) {
    let words = data.len().div_ceil(2);
    w.push(kind);
    w.push(words as u16);
    for k in 0..words {
        let lo = data[2 * k];
        let hi = data.get(2 * k + 1).copied().unwrap_or(0);
        w.push(u16::from_le_bytes([lo, hi]));
    }
}

/// The SII's CRC-8 over its first 14 bytes (polynomial 0x07, initial 0xFF).
fn crc8(words: &[u16]) -> u8 {
    let mut crc = 0xFFu8;
    for b in words.iter().flat_map(|w| w.to_le_bytes()) {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                crc << 1 ^ 0x07
            } else {
                crc << 1
            };
        }
    }
    crc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_image_carries_identity_mailbox_and_categories() {
        let id = Identity {
            vendor: 0x0000_06AB,
            product: 0x0001_0001,
            revision: 3,
            serial: 42,
        };
        let w = image(&id, "drive j1");
        assert_eq!((w[0x08], w[0x09], w[0x0A], w[0x0B]), (0x06AB, 0, 1, 1));
        assert_eq!((w[0x19], w[0x1B], w[0x1C]), (128, 128, 4));
        // Categories from word 0x40, each (type, words, data), ending in 0xFFFF.
        let mut at = 0x40;
        let mut kinds = Vec::new();
        while w[at] != 0xFFFF {
            kinds.push(w[at]);
            at += 2 + usize::from(w[at + 1]);
        }
        assert_eq!(kinds, vec![10, 30, 40, 41]);
        // ETG.2010's example header CRC: 0x0C80 ... gives a known byte over these words; the
        // check here is that a changed word changes it.
        let mut other = w.clone();
        other[0] ^= 1;
        assert_ne!(crc8(&w[..7]), crc8(&other[..7]));
    }
}
