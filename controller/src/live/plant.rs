//! The `--plant` spec: which plant the live loop drives, as the command line and the server's
//! configuration name it.

use std::net::{SocketAddr, ToSocketAddrs};
use std::str::FromStr;

/// Where the live loop's rig is: `sim` or `udp://HOST:PORT`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantSpec {
    /// The in-process simulated plant ([`super::io::SimRig`]).
    Sim,
    /// A rig (or `labconsole emulate`) over UDP ([`super::udp::UdpRig`]), at the first address
    /// its host resolves to.
    Udp(SocketAddr),
}

/// Why a `--plant` spec was refused: one sentence naming the spec.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct PlantSpecError(String);

impl FromStr for PlantSpec {
    type Err = PlantSpecError;

    /// Parses `sim` or `udp://HOST:PORT`, resolving the host.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "sim" {
            return Ok(PlantSpec::Sim);
        }
        let Some(rest) = s.strip_prefix("udp://") else {
            return Err(PlantSpecError(format!(
                "--plant takes `sim` or `udp://HOST:PORT`, not `{s}`"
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
        assert_eq!(e, "--plant takes `sim` or `udp://HOST:PORT`, not `serial`");
        for bad in ["udp://", "udp://127.0.0.1", "udp://127.0.0.1:x"] {
            let e = bad.parse::<PlantSpec>().unwrap_err().to_string();
            assert!(e.starts_with(&format!("--plant {bad}: ")), "{e}");
        }
    }
}
