//! Which SubDevice of a chain is which part of the rig (`--rig-description FILE.toml`): the
//! drive of each joint and the rig's sensor by their place in the chain and their identity,
//! and the drive objects that carry each joint's link-side (rocker) and strut encoders. The
//! console checks the chain it finds against it, maps each drive's PDOs from it and decodes
//! each cycle by it; the emulator builds its chain from it. [`RigDescription::emulated`] is
//! the emulator's own chain, the default of both.

use crate::rig::RigKind;

/// SubDevices of a rig's chain: three drives and a sensor.
pub const SUBDEVICES: usize = 4;

/// The emulated chain's vendor id (not a registered one: an emulator's).
pub const VENDOR: u32 = 0x4C43_0001;
/// Product code of an emulated drive.
pub const DRIVE_PRODUCT: u32 = 0x0000_0402;
/// Product code of the emulated IMU.
pub const IMU_PRODUCT: u32 = 0x0000_1400;
/// Product code of the emulated tablet.
pub const TABLET_PRODUCT: u32 = 0x0000_1500;

/// The drives' vendor objects: the link-side (rocker) encoder, the strut encoder (i32, counts
/// of [`LINK_COUNTS`] per revolution) and the encoders' status (u16: bit 0 motor, 1 link,
/// 2 strut unreadable).
pub mod vendor {
    /// Link-side encoder position.
    pub const LINK_POSITION: u16 = 0x2110;
    /// Strut encoder position.
    pub const STRUT_POSITION: u16 = 0x2111;
    /// Encoder status.
    pub const ENCODER_STATUS: u16 = 0x2112;
    /// The sensor device's readings: :01..:03 values (i32, µrad or µm), :04 sample counter
    /// (u32), :05 the sample's age (u32, µs).
    pub const SENSOR: u16 = 0x6000;
}

/// Link-side encoder counts per revolution.
pub const LINK_COUNTS: u32 = 1 << 20;

/// A SubDevice: its place in the chain (1 is next to the MainDevice) and its identity (the
/// serial number is checked only when given).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Device {
    /// Place in the chain, from 1.
    pub position: u16,
    /// Vendor id (SII, 0x1018:01).
    pub vendor: u32,
    /// Product code (0x1018:02).
    pub product: u32,
    /// Serial number (0x1018:04), when the chain must have this very device.
    pub serial: Option<u32>,
}

/// A drive object (index, subindex).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Object {
    /// Index.
    pub index: u16,
    /// Subindex.
    pub subindex: u8,
}

/// An encoder a drive reads besides its motor's: the object that carries its position (i32)
/// and its counts a revolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Encoder {
    /// The object.
    pub object: Object,
    /// Counts a revolution of the joint.
    pub counts_per_rev: u32,
}

/// The drive of one joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Drive {
    /// The SubDevice.
    pub device: Device,
    /// The link-side (rocker) encoder (MaPaMan-I).
    pub link: Option<Encoder>,
    /// The strut encoder (MaPaMan-I).
    pub strut: Option<Encoder>,
    /// A u16 whose bits 0, 1, 2 say the motor, link or strut encoder cannot be read.
    pub status: Option<Object>,
}

/// Which SubDevice is which part of the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RigDescription {
    kind: RigKind,
    drives: [Drive; 3],
    sensor: Device,
}

/// Why a description is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DescriptionError {
    /// A joint without a drive or with two.
    #[error("the rig description must give one drive for each of joints 1, 2 and 3 ({0})")]
    Joints(String),
    /// Places outside the chain or taken twice.
    #[error(
        "the rig description's positions must be 1 to {SUBDEVICES}, each once: the chain holds \
         the three drives and the sensor ({0})"
    )]
    Positions(String),
    /// An encoder missing or out of place for this rig.
    #[error("{0}")]
    Encoders(String),
    /// An object the console cannot map there.
    #[error("joint {joint}'s {what} object {index:#06x}:{subindex} {why}")]
    Object {
        /// Joint, from 1.
        joint: u8,
        /// Which (`link_encoder`, `strut_encoder`, `encoder_status`).
        what: &'static str,
        /// Its index.
        index: u16,
        /// Its subindex.
        subindex: u8,
        /// Why not.
        why: &'static str,
    },
}

/// The objects every drive's PDOs already carry (docs/HARDWARE.md).
const MAPPED: [u16; 10] = [
    0x6040, 0x6041, 0x6064, 0x606C, 0x6077, 0x603F, 0x6060, 0x6061, 0x6071, 0x607A,
];

impl RigDescription {
    /// The emulator's chain: the drives of joints 1–3 at places 1–3 (serials 1–3), the
    /// vendor objects of `rig::vendor` for the encoders, the sensor at place 4.
    pub fn emulated(kind: RigKind) -> RigDescription {
        let obj = |index| Object { index, subindex: 0 };
        let enc = |index| Encoder {
            object: obj(index),
            counts_per_rev: LINK_COUNTS,
        };
        let drives = [1u16, 2, 3].map(|j| Drive {
            device: Device {
                position: j,
                vendor: VENDOR,
                product: DRIVE_PRODUCT,
                serial: Some(u32::from(j)),
            },
            link: (kind == RigKind::Mapaman).then(|| enc(vendor::LINK_POSITION)),
            strut: (kind == RigKind::Mapaman).then(|| enc(vendor::STRUT_POSITION)),
            status: Some(obj(vendor::ENCODER_STATUS)),
        });
        let product = match kind {
            RigKind::Mapaman => IMU_PRODUCT,
            RigKind::Rrr3 => TABLET_PRODUCT,
        };
        RigDescription {
            kind,
            drives,
            sensor: Device {
                position: 4,
                vendor: VENDOR,
                product,
                serial: Some(1),
            },
        }
    }

    /// A description of `kind`'s chain from `(joint, drive)` pairs and the sensor, checked.
    pub fn new(
        kind: RigKind,
        drives: &[(u8, Drive)],
        sensor: Device,
    ) -> Result<RigDescription, DescriptionError> {
        let mut by_joint: [Option<Drive>; 3] = [None; 3];
        for &(j, d) in drives {
            let slot = (1..=3)
                .contains(&j)
                .then(|| &mut by_joint[usize::from(j) - 1])
                .ok_or_else(|| DescriptionError::Joints(format!("joint {j} is not one")))?;
            if slot.replace(d).is_some() {
                return Err(DescriptionError::Joints(format!("joint {j} has two")));
            }
        }
        let mut out = [Drive {
            device: sensor,
            link: None,
            strut: None,
            status: None,
        }; 3];
        for (k, d) in by_joint.into_iter().enumerate() {
            out[k] =
                d.ok_or_else(|| DescriptionError::Joints(format!("joint {} has none", k + 1)))?;
            check_drive(kind, k as u8 + 1, &out[k])?;
        }
        let mut seen = [false; SUBDEVICES];
        for (what, p) in out
            .iter()
            .enumerate()
            .map(|(k, d)| (format!("joint {}'s drive", k + 1), d.device.position))
            .chain([("the sensor".to_string(), sensor.position)])
        {
            let at = usize::from(p).wrapping_sub(1);
            match seen.get_mut(at) {
                Some(s) if !*s => *s = true,
                Some(_) => return Err(DescriptionError::Positions(format!("{p} is taken twice"))),
                None => return Err(DescriptionError::Positions(format!("{what} is at {p}"))),
            }
        }
        Ok(RigDescription {
            kind,
            drives: out,
            sensor,
        })
    }

    /// The rig.
    pub fn kind(&self) -> RigKind {
        self.kind
    }

    /// The drive of joint `k` (from 0).
    pub fn drive(&self, k: usize) -> &Drive {
        &self.drives[k]
    }

    /// The sensor's SubDevice.
    pub fn sensor(&self) -> &Device {
        &self.sensor
    }

    /// The joint (from 0) whose drive is at chain index `i` (from 0), if a drive is there.
    pub fn joint_at(&self, i: usize) -> Option<usize> {
        self.drives
            .iter()
            .position(|d| usize::from(d.device.position) == i + 1)
    }
}

fn check_drive(kind: RigKind, joint: u8, d: &Drive) -> Result<(), DescriptionError> {
    match (kind, d.link.is_some(), d.strut.is_some()) {
        (RigKind::Mapaman, true, true) | (RigKind::Rrr3, false, false) => {}
        (RigKind::Mapaman, _, _) => {
            return Err(DescriptionError::Encoders(format!(
                "joint {joint}'s drive needs a link_encoder and a strut_encoder: the MaPaMan-I \
                 reads each joint's rocker and strut angles"
            )))
        }
        (RigKind::Rrr3, _, _) => {
            return Err(DescriptionError::Encoders(format!(
                "joint {joint}'s drive has a link or strut encoder, which the 3-RRR has not: \
                 its link-side sensor is the tablet"
            )))
        }
    }
    let objects = [
        ("link_encoder", d.link.map(|e| e.object)),
        ("strut_encoder", d.strut.map(|e| e.object)),
        ("encoder_status", d.status),
    ];
    for (n, (what, o)) in objects.iter().enumerate() {
        let Some(o) = *o else { continue };
        let bad = |why| DescriptionError::Object {
            joint,
            what,
            index: o.index,
            subindex: o.subindex,
            why,
        };
        if o.index < 0x2000 {
            return Err(bad("is not an application object (0x2000 and above)"));
        }
        if MAPPED.contains(&o.index) {
            return Err(bad("is one the drive's PDOs carry already"));
        }
        if objects[..n].iter().any(|(_, p)| *p == Some(o)) {
            return Err(bad("is given twice"));
        }
    }
    for (what, e) in [("link_encoder", d.link), ("strut_encoder", d.strut)] {
        if let Some(e) = e.filter(|e| e.counts_per_rev < 2) {
            return Err(DescriptionError::Object {
                joint,
                what,
                index: e.object.index,
                subindex: e.object.subindex,
                why: "needs counts_per_rev of 2 or more",
            });
        }
    }
    Ok(())
}

/// Where a drive's inputs are, bytes into its process image, as [`RigDescription::tx_mapping`]
/// maps them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// The link-side encoder's position and counts a revolution.
    pub link: Option<(usize, u32)>,
    /// The strut encoder's.
    pub strut: Option<(usize, u32)>,
    /// The encoders' status.
    pub status: Option<usize>,
}

/// Bytes of the inputs every drive has: statusword 2, position 4, velocity 4, torque 2, error
/// code 2, mode display 1.
const FIXED_INPUTS: usize = 15;

impl RigDescription {
    /// Joint `k`'s inputs as mapped: statusword, position, velocity, torque, error code, mode
    /// display, then its link and strut encoders and their status where it has them.
    pub fn tx_mapping(&self, k: usize) -> Vec<u32> {
        let d = &self.drives[k];
        let entry =
            |o: Object, bits: u32| u32::from(o.index) << 16 | u32::from(o.subindex) << 8 | bits;
        let mut m = vec![
            0x6041_0010,
            0x6064_0020,
            0x606C_0020,
            0x6077_0010,
            0x603F_0010,
            0x6061_0008,
        ];
        m.extend(d.link.map(|e| entry(e.object, 32)));
        m.extend(d.strut.map(|e| entry(e.object, 32)));
        m.extend(d.status.map(|o| entry(o, 16)));
        m
    }

    /// Where joint `k`'s extra inputs are.
    pub fn layout(&self, k: usize) -> Layout {
        let d = &self.drives[k];
        let mut at = FIXED_INPUTS;
        let mut next = |n: usize| {
            let here = at;
            at += n;
            here
        };
        Layout {
            link: d.link.map(|e| (next(4), e.counts_per_rev)),
            strut: d.strut.map(|e| (next(4), e.counts_per_rev)),
            status: d.status.map(|_| next(2)),
        }
    }

    /// Each SubDevice found (name, vendor, product, serial, in chain order) must be the one
    /// the description has at its place.
    pub fn check(&self, found: &[(String, u32, u32, u32)]) -> Result<(), String> {
        let sensor = match self.kind {
            RigKind::Mapaman => "the IMU",
            RigKind::Rrr3 => "the tablet",
        };
        if found.len() != SUBDEVICES {
            return Err(format!(
                "it has {} SubDevices, the rig has {SUBDEVICES} (three drives and {sensor})",
                found.len()
            ));
        }
        for (i, (name, vendor, product, serial)) in found.iter().enumerate() {
            let (want, what) = match self.joint_at(i) {
                Some(k) => (
                    self.drives[k].device,
                    format!("the drive of joint {}", k + 1),
                ),
                None => (self.sensor, sensor.to_string()),
            };
            let serial_ok = want.serial.is_none_or(|s| s == *serial);
            if (*vendor, *product) != (want.vendor, want.product) || !serial_ok {
                let serial_want = want
                    .serial
                    .map_or(String::new(), |s| format!(", serial {s}"));
                return Err(format!(
                    "SubDevice {} is `{name}` (vendor {vendor:#010x}, product {product:#010x}, \
                     serial {serial}), not {what} (vendor {:#010x}, product {:#010x}{serial_want})",
                    i + 1,
                    want.vendor,
                    want.product,
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drives(d: &RigDescription) -> Vec<(u8, Drive)> {
        (0..3).map(|k| (k as u8 + 1, *d.drive(k))).collect()
    }

    #[test]
    fn the_emulated_chain_is_a_valid_description_of_each_rig() {
        for kind in RigKind::ALL {
            let e = RigDescription::emulated(kind);
            assert_eq!(RigDescription::new(kind, &drives(&e), *e.sensor()), Ok(e));
            assert_eq!(e.joint_at(0), Some(0));
            assert_eq!(e.joint_at(3), None);
        }
        let m = RigDescription::emulated(RigKind::Mapaman);
        assert_eq!(m.tx_mapping(0)[6], 0x2110_0020);
        assert_eq!(m.layout(0).strut, Some((19, LINK_COUNTS)));
        assert_eq!(m.layout(0).status, Some(23));
        assert_eq!(
            RigDescription::emulated(RigKind::Rrr3).layout(2).status,
            Some(15)
        );
    }

    #[test]
    fn bad_descriptions_are_refused_with_a_sentence() {
        let e = RigDescription::emulated(RigKind::Mapaman);
        let s = *e.sensor();
        let mut d = drives(&e);
        let refuse = |d: &[(u8, Drive)], s: Device, says: &str| {
            let why = RigDescription::new(RigKind::Mapaman, d, s)
                .unwrap_err()
                .to_string();
            assert!(why.contains(says), "{why}");
        };
        refuse(&d[..2], s, "joint 3 has none");
        d[2].0 = 2;
        refuse(&d, s, "joint 2 has two");
        d[2].0 = 7;
        refuse(&d, s, "joint 7 is not one");
        d[2].0 = 3;
        refuse(&d, Device { position: 2, ..s }, "2 is taken twice");
        refuse(&d, Device { position: 5, ..s }, "the sensor is at 5");
        refuse(&d, Device { position: 0, ..s }, "the sensor is at 0");
        let mut bad = d.clone();
        bad[1].1.strut = None;
        refuse(
            &bad,
            s,
            "joint 2's drive needs a link_encoder and a strut_encoder",
        );
        let mut bad = d.clone();
        bad[0].1.link = bad[0].1.strut;
        refuse(&bad, s, "is given twice");
        let mut bad = d.clone();
        bad[0].1.status = Some(Object {
            index: 0x6064,
            subindex: 0,
        });
        refuse(&bad, s, "carry already");
        let mut bad = d.clone();
        bad[0].1.status = Some(Object {
            index: 0x1A00,
            subindex: 1,
        });
        refuse(&bad, s, "not an application object");
        let mut bad = d;
        bad[0].1.link.as_mut().unwrap().counts_per_rev = 1;
        refuse(&bad, s, "counts_per_rev");
        let r = RigDescription::emulated(RigKind::Rrr3);
        let mut d = drives(&r);
        d[0].1.link = e.drive(0).link;
        let why = RigDescription::new(RigKind::Rrr3, &d, *r.sensor()).unwrap_err();
        assert!(why.to_string().contains("the tablet"), "{why}");
    }

    #[test]
    fn the_chain_found_is_checked_place_by_place() {
        let e = RigDescription::emulated(RigKind::Rrr3);
        let found = |serial_2: u32| -> Vec<(String, u32, u32, u32)> {
            (1..=4)
                .map(|i| {
                    let product = if i < 4 { DRIVE_PRODUCT } else { TABLET_PRODUCT };
                    let serial = if i == 2 {
                        serial_2
                    } else if i < 4 {
                        i
                    } else {
                        1
                    };
                    (format!("sd{i}"), VENDOR, product, serial)
                })
                .collect()
        };
        assert_eq!(e.check(&found(2)), Ok(()));
        let why = e.check(&found(9)).unwrap_err();
        assert!(
            why.starts_with("SubDevice 2 is `sd2`") && why.contains("joint 2"),
            "{why}"
        );
        assert!(e
            .check(&found(2)[..3])
            .unwrap_err()
            .contains("it has 3 SubDevices"));
        // Without a serial in the description, any device of that identity will do.
        let mut d = drives(&e);
        d[1].1.device.serial = None;
        let any = RigDescription::new(RigKind::Rrr3, &d, *e.sensor()).unwrap();
        assert_eq!(any.check(&found(9)), Ok(()));
    }
}
