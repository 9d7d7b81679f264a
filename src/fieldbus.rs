//! `--drive-mode cst|csp` and `--rig-description FILE.toml`: how the console drives an EtherCAT
//! chain (`--plant ethercat://IFACE`), and how `emulate --ethercat` builds one. The file is
//! read here into the controller's checked [`RigDescription`] (docs/HARDWARE.md has its form).

use crate::args::{usage, CliError};
use controller::ethercat::description::{Device, Drive, Encoder, Object, RigDescription};
use controller::ethercat::master::Fieldbus;
use controller::live::io::DriveMode;
use controller::live::plant::PlantSpec;
use controller::rig::RigKind;
use serde::Deserialize;

/// The file's document.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DescriptionDoc {
    /// The rig the chain belongs to (`mapaman`, `rrr3`).
    rig: String,
    drive: Vec<DriveDoc>,
    sensor: DeviceDoc,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DriveDoc {
    joint: u8,
    position: u16,
    vendor: u32,
    product: u32,
    serial: Option<u32>,
    link_encoder: Option<EncoderDoc>,
    strut_encoder: Option<EncoderDoc>,
    encoder_status: Option<ObjectDoc>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DeviceDoc {
    position: u16,
    vendor: u32,
    product: u32,
    serial: Option<u32>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EncoderDoc {
    index: u16,
    #[serde(default)]
    subindex: u8,
    counts_per_rev: u32,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObjectDoc {
    index: u16,
    #[serde(default)]
    subindex: u8,
}

/// Reads and checks the description in `path` for rig `kind`.
pub fn read_description(path: &str, kind: RigKind) -> Result<RigDescription, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| usage(format!("--rig-description {path}: cannot read it: {e}")))?;
    let doc: DescriptionDoc = toml::from_str(&text).map_err(|e| {
        usage(format!(
            "--rig-description {path}: {}",
            e.to_string().trim_end()
        ))
    })?;
    if RigKind::from_name(&doc.rig) != Some(kind) {
        return Err(usage(format!(
            "--rig-description {path} describes the rig `{}`, not this console's `{}`",
            doc.rig.escape_debug(),
            kind.name()
        )));
    }
    let device = |position, vendor, product, serial| Device {
        position,
        vendor,
        product,
        serial,
    };
    let object = |o: ObjectDoc| Object {
        index: o.index,
        subindex: o.subindex,
    };
    let encoder = |e: EncoderDoc| Encoder {
        object: Object {
            index: e.index,
            subindex: e.subindex,
        },
        counts_per_rev: e.counts_per_rev,
    };
    let drives: Vec<(u8, Drive)> = doc
        .drive
        .into_iter()
        .map(|d| {
            let drive = Drive {
                device: device(d.position, d.vendor, d.product, d.serial),
                link: d.link_encoder.map(encoder),
                strut: d.strut_encoder.map(encoder),
                status: d.encoder_status.map(object),
            };
            (d.joint, drive)
        })
        .collect();
    let s = doc.sensor;
    let sensor = device(s.position, s.vendor, s.product, s.serial);
    RigDescription::new(kind, &drives, sensor)
        .map_err(|e| usage(format!("--rig-description {path}: {e}")))
}

/// The chain's set-up for `plant`: `--drive-mode` (default `cst`) and `--rig-description`
/// (default: the emulator's chain), which only an EtherCAT plant takes.
pub fn fieldbus(
    plant: &PlantSpec,
    kind: RigKind,
    mode: Option<&str>,
    description: Option<&str>,
) -> Result<Fieldbus, CliError> {
    if !matches!(plant, PlantSpec::Ethercat(_)) && (mode.is_some() || description.is_some()) {
        return Err(usage(
            "--drive-mode and --rig-description are for an EtherCAT chain (--plant \
             ethercat://IFACE); the in-process plant and the rig protocol carry voltages",
        ));
    }
    let mut fb = Fieldbus::emulated(kind);
    if let Some(m) = mode {
        fb.mode = DriveMode::parse_fieldbus(m).ok_or_else(|| {
            usage(format!(
                "--drive-mode takes cst (cyclic synchronous torque) or csp (cyclic synchronous \
                 position), not `{}`",
                m.escape_debug()
            ))
        })?;
    }
    if let Some(path) = description {
        fb.description = read_description(path, kind)?;
    }
    Ok(fb)
}
