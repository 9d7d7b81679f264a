//! The `--plant` spec: which plant the live loop drives, as the command line and the server's
//! configuration name it.

use std::net::{SocketAddr, ToSocketAddrs};
use std::str::FromStr;

/// Where the live loop's rig is: `sim`, `udp://HOST:PORT` or `ethercat://IFACE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantSpec {
    /// The in-process simulated plant ([`super::io::SimRig`]).
    Sim,
    /// A rig (or `labconsole emulate`) over UDP ([`super::udp::UdpRig`]), at the first address
    /// its host resolves to.
    Udp(SocketAddr),
    /// EtherCAT drives on a network interface (`crate::ethercat::master::EthercatRig`).
    Ethercat(Iface),
}

/// A network interface's name (at most 15 bytes, as Linux has them), `Copy` like the spec.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Iface {
    name: [u8; 15],
    len: u8,
}

impl Iface {
    /// The name.
    pub fn as_str(&self) -> &str {
        std::str::from_utf8(&self.name[..usize::from(self.len)]).unwrap_or("")
    }
}

impl std::fmt::Debug for Iface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl FromStr for Iface {
    type Err = PlantSpecError;

    /// 1 to 15 letters, digits, `-`, `_`, `.` or `@`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let ok = (1..=15).contains(&s.len())
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"-_.@".contains(&b));
        if !ok {
            return Err(PlantSpecError(format!(
                "--plant ethercat://IFACE takes a network interface's name (1 to 15 letters, \
                 digits, `-`, `_`, `.`), not `{}`",
                s.escape_debug()
            )));
        }
        let mut name = [0u8; 15];
        name[..s.len()].copy_from_slice(s.as_bytes());
        Ok(Iface {
            name,
            len: s.len() as u8,
        })
    }
}

/// Why a `--plant` spec was refused: one sentence naming the spec.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct PlantSpecError(String);

impl FromStr for PlantSpec {
    type Err = PlantSpecError;

    /// Parses `sim`, `udp://HOST:PORT` (resolving the host) or `ethercat://IFACE`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "sim" {
            return Ok(PlantSpec::Sim);
        }
        if let Some(iface) = s.strip_prefix("ethercat://") {
            return iface.parse().map(PlantSpec::Ethercat);
        }
        let Some(rest) = s.strip_prefix("udp://") else {
            return Err(PlantSpecError(format!(
                "--plant takes `sim`, `udp://HOST:PORT` or `ethercat://IFACE`, not `{s}`"
            )));
        };
        rest.to_socket_addrs()
            .map_err(|e| PlantSpecError(format!("--plant {s}: {e}")))?
            .next()
            .map(PlantSpec::Udp)
            .ok_or_else(|| PlantSpecError(format!("--plant {s}: the host has no address")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_sim_and_udp_and_refuses_the_rest_in_a_sentence() {
        assert_eq!("sim".parse(), Ok(PlantSpec::Sim));
        assert_eq!(
            "udp://127.0.0.1:9000".parse(),
            Ok(PlantSpec::Udp("127.0.0.1:9000".parse().unwrap()))
        );
        let e = "serial".parse::<PlantSpec>().unwrap_err().to_string();
        assert_eq!(
            e,
            "--plant takes `sim`, `udp://HOST:PORT` or `ethercat://IFACE`, not `serial`"
        );
        match "ethercat://veth0".parse() {
            Ok(PlantSpec::Ethercat(i)) => assert_eq!(i.as_str(), "veth0"),
            other => panic!("{other:?}"),
        }
        for bad in [
            "ethercat://",
            "ethercat://a/b",
            "ethercat://sixteen-letters01",
            "ethercat://e 0",
        ] {
            let e = bad.parse::<PlantSpec>().unwrap_err().to_string();
            assert!(e.contains("network interface"), "{e}");
        }
        for bad in ["udp://", "udp://127.0.0.1", "udp://127.0.0.1:x"] {
            let e = bad.parse::<PlantSpec>().unwrap_err().to_string();
            assert!(e.starts_with(&format!("--plant {bad}: ")), "{e}");
        }
    }
}
