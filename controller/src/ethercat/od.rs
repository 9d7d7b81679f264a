//! The object dictionary of an emulated SubDevice: CoE objects of up to 32 bits, the PDO
//! mappings (0x1600.., 0x1A00..) and assignments (0x1C12, 0x1C13) a MainDevice writes in
//! PRE-OP, and the process images they define.

use std::collections::BTreeMap;

/// An SDO abort code (ETG.1000.6, table 41).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Abort(pub u32);

impl Abort {
    /// The object does not exist.
    pub const NO_OBJECT: Abort = Abort(0x0602_0000);
    /// The subindex does not exist.
    pub const NO_SUBINDEX: Abort = Abort(0x0609_0011);
    /// Attempt to write a read-only object.
    pub const READ_ONLY: Abort = Abort(0x0601_0002);
    /// The data type's length does not match.
    pub const LENGTH: Abort = Abort(0x0607_0010);
    /// The object cannot be mapped to a PDO.
    pub const NOT_MAPPABLE: Abort = Abort(0x0604_0041);
    /// The mapped objects exceed the PDO's length.
    pub const PDO_LENGTH: Abort = Abort(0x0604_0042);
    /// Not in this state (a mapping written outside PRE-OP).
    pub const STATE: Abort = Abort(0x0800_0022);
    /// A value outside the object's range.
    pub const RANGE: Abort = Abort(0x0609_0030);
}

/// How an object may be reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read only (inputs: mappable to a TxPDO).
    Ro,
    /// Read and write (outputs: mappable to an RxPDO).
    Rw,
}

/// One object entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Entry {
    /// Its length, bits (8, 16 or 32).
    pub bits: u8,
    /// Its raw value, little-endian in the low `bits`.
    pub value: u32,
    /// Read only or read-write.
    pub access: Access,
    /// May it be mapped to a PDO?
    pub mappable: bool,
}

/// The largest number of entries of one PDO mapping.
pub const MAX_MAPPED: u8 = 16;
/// The largest process image of one direction, bytes.
pub const MAX_IMAGE: usize = 64;

/// The objects of one SubDevice.
#[derive(Debug, Clone, Default)]
pub struct Dictionary {
    entries: BTreeMap<(u16, u8), Entry>,
}

fn mask(bits: u8) -> u32 {
    if bits >= 32 {
        u32::MAX
    } else {
        (1u32 << bits) - 1
    }
}

impl Dictionary {
    /// Adds (or replaces) an entry.
    pub fn add(&mut self, index: u16, sub: u8, bits: u8, access: Access, mappable: bool) {
        let e = Entry {
            bits,
            value: 0,
            access,
            mappable,
        };
        self.entries.insert((index, sub), e);
    }

    /// Adds a PDO mapping object (`index` 0x16xx or 0x1Axx) with `entries`, and its assignment.
    pub fn add_mapping(&mut self, index: u16, entries: &[(u16, u8, u8)]) {
        self.add(index, 0, 8, Access::Rw, false);
        for k in 1..=MAX_MAPPED {
            self.add(index, k, 32, Access::Rw, false);
        }
        for (k, &(i, s, b)) in entries.iter().enumerate() {
            self.set(
                index,
                k as u8 + 1,
                u32::from(i) << 16 | u32::from(s) << 8 | u32::from(b),
            );
        }
        self.set(index, 0, entries.len() as u32);
        let assign = if index >= 0x1A00 { 0x1C13 } else { 0x1C12 };
        self.add(assign, 0, 8, Access::Rw, false);
        self.add(assign, 1, 16, Access::Rw, false);
        self.set(assign, 1, u32::from(index));
        self.set(assign, 0, 1);
    }

    /// An entry.
    pub fn entry(&self, index: u16, sub: u8) -> Option<Entry> {
        self.entries.get(&(index, sub)).copied()
    }

    /// A value (0 for an entry that does not exist).
    pub fn get(&self, index: u16, sub: u8) -> u32 {
        self.entry(index, sub).map_or(0, |e| e.value)
    }

    /// Sets a value from the device's side (read-only entries too).
    pub fn set(&mut self, index: u16, sub: u8, value: u32) {
        if let Some(e) = self.entries.get_mut(&(index, sub)) {
            e.value = value & mask(e.bits);
        }
    }

    /// An SDO upload: the entry's bytes.
    pub fn upload(&self, index: u16, sub: u8) -> Result<(u32, u8), Abort> {
        match self.entry(index, sub) {
            Some(e) => Ok((e.value, e.bits / 8)),
            None if self.entries.keys().any(|k| k.0 == index) => Err(Abort::NO_SUBINDEX),
            None => Err(Abort::NO_OBJECT),
        }
    }

    /// An SDO download from the MainDevice; `pre_op` says whether mappings may change.
    pub fn download(
        &mut self,
        index: u16,
        sub: u8,
        data: &[u8],
        pre_op: bool,
    ) -> Result<(), Abort> {
        let e = match self.entry(index, sub) {
            Some(e) => e,
            None if self.entries.keys().any(|k| k.0 == index) => return Err(Abort::NO_SUBINDEX),
            None => return Err(Abort::NO_OBJECT),
        };
        if e.access == Access::Ro {
            return Err(Abort::READ_ONLY);
        }
        if data.len() != usize::from(e.bits / 8) {
            return Err(Abort::LENGTH);
        }
        let mut raw = [0u8; 4];
        raw[..data.len()].copy_from_slice(data);
        let value = u32::from_le_bytes(raw);
        let is_pdo = matches!(index, 0x1600..=0x17FF | 0x1A00..=0x1BFF | 0x1C12 | 0x1C13);
        if is_pdo {
            if !pre_op {
                return Err(Abort::STATE);
            }
            self.check_pdo(index, sub, value)?;
        }
        self.set(index, sub, value);
        Ok(())
    }

    /// A mapping or assignment written in PRE-OP must name what exists and fit.
    fn check_pdo(&self, index: u16, sub: u8, value: u32) -> Result<(), Abort> {
        let outputs = index < 0x1A00 || index == 0x1C12;
        if index == 0x1C12 || index == 0x1C13 {
            let ok_pdo = |v: u32| {
                let v = v as u16;
                self.entry(v, 0).is_some() && (v < 0x1A00) == outputs
            };
            return match sub {
                0 if value <= 1 => Ok(()),
                0 => Err(Abort::RANGE),
                _ if ok_pdo(value) => Ok(()),
                _ => Err(Abort::RANGE),
            };
        }
        if sub == 0 {
            if value > u32::from(MAX_MAPPED) {
                return Err(Abort::RANGE);
            }
            let bits: u32 = (1..=value as u8).map(|k| self.get(index, k) & 0xFF).sum();
            return if bits as usize > 8 * MAX_IMAGE {
                Err(Abort::PDO_LENGTH)
            } else {
                Ok(())
            };
        }
        let (i, s, b) = ((value >> 16) as u16, (value >> 8) as u8, value as u8);
        match self.entry(i, s) {
            Some(e) if e.mappable && e.bits == b && (e.access == Access::Rw) == outputs => Ok(()),
            Some(_) => Err(Abort::NOT_MAPPABLE),
            None => Err(Abort::NO_OBJECT),
        }
    }

    /// The entries the assigned PDOs of one direction map, in order: (index, sub, bits).
    pub fn mapped(&self, outputs: bool) -> Vec<(u16, u8, u8)> {
        let assign = if outputs { 0x1C12 } else { 0x1C13 };
        let mut out = Vec::new();
        for a in 1..=self.get(assign, 0) as u8 {
            let pdo = self.get(assign, a) as u16;
            for k in 1..=self.get(pdo, 0) as u8 {
                let v = self.get(pdo, k);
                out.push(((v >> 16) as u16, (v >> 8) as u8, v as u8));
            }
        }
        out
    }

    /// The process image of one direction, bytes.
    pub fn image_len(&self, outputs: bool) -> usize {
        let bits: usize = self.mapped(outputs).iter().map(|m| usize::from(m.2)).sum();
        bits.div_ceil(8)
    }

    /// Reads the outputs image into the mapped objects.
    pub fn take_outputs(&mut self, image: &[u8]) {
        let mut at = 0usize;
        for (i, s, b) in self.mapped(true) {
            let n = usize::from(b / 8);
            if at + n > image.len() {
                return;
            }
            let mut raw = [0u8; 4];
            raw[..n].copy_from_slice(&image[at..at + n]);
            self.set(i, s, u32::from_le_bytes(raw));
            at += n;
        }
    }

    /// Writes the mapped objects into the inputs image.
    pub fn put_inputs(&self, image: &mut [u8]) {
        let mut at = 0usize;
        for (i, s, b) in self.mapped(false) {
            let n = usize::from(b / 8);
            if at + n > image.len() {
                return;
            }
            image[at..at + n].copy_from_slice(&self.get(i, s).to_le_bytes()[..n]);
            at += n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive() -> Dictionary {
        let mut d = Dictionary::default();
        d.add(0x6040, 0, 16, Access::Rw, true);
        d.add(0x6071, 0, 16, Access::Rw, true);
        d.add(0x6041, 0, 16, Access::Ro, true);
        d.add(0x6064, 0, 32, Access::Ro, true);
        d.add(0x1018, 1, 32, Access::Ro, false);
        d.add_mapping(0x1600, &[(0x6040, 0, 16), (0x6071, 0, 16)]);
        d.add_mapping(0x1A00, &[(0x6041, 0, 16), (0x6064, 0, 32)]);
        d
    }

    #[test]
    fn images_follow_the_mapping_both_ways() {
        let mut d = drive();
        assert_eq!((d.image_len(true), d.image_len(false)), (4, 6));
        d.take_outputs(&[0x0F, 0x00, 0x2C, 0x01]);
        assert_eq!((d.get(0x6040, 0), d.get(0x6071, 0)), (0x0F, 300));
        d.set(0x6041, 0, 0x0237);
        d.set(0x6064, 0, (-5i32) as u32);
        let mut img = [0u8; 6];
        d.put_inputs(&mut img);
        assert_eq!(img, [0x37, 0x02, 0xFB, 0xFF, 0xFF, 0xFF]);
    }

    #[test]
    fn a_mapping_is_checked_as_a_drive_checks_it() {
        let mut d = drive();
        // Remapped in PRE-OP: clear, write one entry, set the count.
        d.download(0x1600, 0, &[0], true).unwrap();
        d.download(0x1600, 1, &0x6071_0010u32.to_le_bytes(), true)
            .unwrap();
        d.download(0x1600, 0, &[1], true).unwrap();
        assert_eq!(d.mapped(true), vec![(0x6071, 0, 16)]);
        // An input in an RxPDO, a wrong length, an unknown object, outside PRE-OP.
        let e = |v: u32| v.to_le_bytes();
        assert_eq!(
            d.download(0x1600, 2, &e(0x6041_0010), true),
            Err(Abort::NOT_MAPPABLE)
        );
        assert_eq!(
            d.download(0x1600, 2, &e(0x6040_0020), true),
            Err(Abort::NOT_MAPPABLE)
        );
        assert_eq!(
            d.download(0x1600, 2, &e(0x7000_0010), true),
            Err(Abort::NO_OBJECT)
        );
        assert_eq!(d.download(0x1600, 0, &[1], false), Err(Abort::STATE));
        assert_eq!(
            d.download(0x1C12, 1, &0x1A00u16.to_le_bytes(), true),
            Err(Abort::RANGE)
        );
        assert_eq!(d.download(0x6041, 0, &[0, 0], true), Err(Abort::READ_ONLY));
        assert_eq!(d.download(0x6040, 0, &[0], true), Err(Abort::LENGTH));
        assert_eq!(d.upload(0x1018, 2), Err(Abort::NO_SUBINDEX));
        assert_eq!(d.upload(0x5000, 0), Err(Abort::NO_OBJECT));
    }
}
