//! The Foxglove WebSocket protocol (`foxglove.websocket.v1`), the part the console speaks: the
//! server's JSON messages and binary message data, and the client's requests, parsed strictly
//! and bounded (a client can name at most [`MAX_NAMES`] parameters or subscriptions per
//! request).

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The subprotocol a client must ask for.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// Most names or subscriptions in one client request.
pub const MAX_NAMES: usize = 256;
/// Binary opcode of message data.
const MESSAGE_DATA: u8 = 0x01;

/// Status levels.
#[derive(Debug, Clone, Copy)]
pub enum Level {
    /// Information.
    Info = 0,
    /// A warning.
    Warning = 1,
    /// An error.
    Error = 2,
}

/// A channel the server advertises.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct Channel {
    /// Channel id.
    pub id: u32,
    /// Topic.
    pub topic: String,
    /// Message encoding (`json`).
    pub encoding: &'static str,
    /// Schema name.
    pub schema_name: String,
    /// The schema, as text.
    pub schema: String,
    /// `jsonschema`.
    pub schema_encoding: &'static str,
}

/// A parameter: a gain, `STRATEGY.GAIN`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Parameter {
    /// Name.
    pub name: String,
    /// Value (a number for every gain; anything else is refused).
    #[serde(default)]
    pub value: Value,
    /// Type (`float64`).
    #[serde(rename = "type", skip_serializing_if = "Option::is_none", default)]
    pub kind: Option<String>,
}

/// A message from the server (text).
#[derive(Debug, Serialize)]
#[serde(tag = "op", rename_all = "camelCase")]
pub enum ServerMsg<'a> {
    /// First message.
    #[serde(rename_all = "camelCase")]
    ServerInfo {
        /// Server name.
        name: &'a str,
        /// Capabilities.
        capabilities: &'a [&'a str],
        /// Encodings clients may publish (none).
        supported_encodings: &'a [&'a str],
        /// Free-form metadata.
        metadata: &'a std::collections::BTreeMap<String, String>,
        /// Session id.
        session_id: &'a str,
    },
    /// A status message.
    Status {
        /// Level (0 info, 1 warning, 2 error).
        level: u8,
        /// Text.
        message: &'a str,
    },
    /// Channels.
    Advertise {
        /// The channels.
        channels: &'a [Channel],
    },
    /// Parameter values (an answer, with the request's id, or an update).
    ParameterValues {
        /// Values.
        parameters: &'a [Parameter],
        /// The request's id.
        #[serde(skip_serializing_if = "Option::is_none")]
        id: Option<&'a str>,
    },
}

impl ServerMsg<'_> {
    /// As JSON text.
    pub fn text(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// A status message's text.
pub fn status(level: Level, message: &str) -> String {
    ServerMsg::Status {
        level: level as u8,
        message,
    }
    .text()
}

/// A subscription request: the client's id for it and the channel.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct Subscription {
    /// The client's subscription id.
    pub id: u32,
    /// The channel.
    pub channel_id: u32,
}

/// A request from a client (text).
#[derive(Debug, Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
pub enum ClientMsg {
    /// Subscribe to channels.
    Subscribe {
        /// Subscriptions.
        subscriptions: Vec<Subscription>,
    },
    /// End subscriptions.
    #[serde(rename_all = "camelCase")]
    Unsubscribe {
        /// Their ids.
        subscription_ids: Vec<u32>,
    },
    /// Read parameters (all when the list is empty).
    #[serde(rename_all = "camelCase")]
    GetParameters {
        /// Names.
        #[serde(default)]
        parameter_names: Vec<String>,
        /// Request id, echoed.
        id: Option<String>,
    },
    /// Set parameters.
    SetParameters {
        /// Names and values.
        parameters: Vec<Parameter>,
        /// Request id, echoed.
        id: Option<String>,
    },
    /// Be told when these parameters change.
    #[serde(rename_all = "camelCase")]
    SubscribeParameterUpdates {
        /// Names (all when empty).
        #[serde(default)]
        parameter_names: Vec<String>,
    },
    /// Stop being told.
    #[serde(rename_all = "camelCase")]
    UnsubscribeParameterUpdates {
        /// Names (all when empty).
        #[serde(default)]
        parameter_names: Vec<String>,
    },
}

/// Why a client's request is refused (sent back as an error status).
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// A request whose operation is known by name but whose fields are wrong.
    #[error("the request `{op}` was refused: {why}")]
    Refused {
        /// The operation, at most 40 characters.
        op: String,
        /// Why.
        why: serde_json::Error,
    },
    /// Not JSON with an `op`.
    #[error("not a Foxglove request (JSON with an `op`): {0}")]
    NotFoxglove(serde_json::Error),
    /// Too many names in one request.
    #[error("a request names at most {MAX_NAMES} parameters or subscriptions, not {0}")]
    TooMany(usize),
}

impl ClientMsg {
    /// Parses a client's text message, with a sentence on failure (for a status message).
    pub fn parse(text: &str) -> Result<ClientMsg, RequestError> {
        let m: ClientMsg = serde_json::from_str(text).map_err(|why| {
            /// Only the operation's name, to say which request was refused.
            #[derive(Deserialize)]
            struct Op {
                op: String,
            }
            match serde_json::from_str::<Op>(text) {
                Ok(Op { op }) => RequestError::Refused {
                    op: op.chars().take(40).collect(),
                    why,
                },
                Err(_) => RequestError::NotFoxglove(why),
            }
        })?;
        let n = match &m {
            ClientMsg::Subscribe { subscriptions } => subscriptions.len(),
            ClientMsg::Unsubscribe { subscription_ids } => subscription_ids.len(),
            ClientMsg::GetParameters {
                parameter_names, ..
            }
            | ClientMsg::SubscribeParameterUpdates { parameter_names }
            | ClientMsg::UnsubscribeParameterUpdates { parameter_names } => parameter_names.len(),
            ClientMsg::SetParameters { parameters, .. } => parameters.len(),
        };
        if n > MAX_NAMES {
            return Err(RequestError::TooMany(n));
        }
        Ok(m)
    }
}

/// A binary message-data frame: opcode, subscription id, log time (ns), payload.
pub fn message_data(subscription: u32, log_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(13 + payload.len());
    b.push(MESSAGE_DATA);
    b.extend_from_slice(&subscription.to_le_bytes());
    b.extend_from_slice(&log_ns.to_le_bytes());
    b.extend_from_slice(payload);
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_and_hostile_ones_are_refused_with_a_sentence() {
        let m = ClientMsg::parse(r#"{"op":"subscribe","subscriptions":[{"id":3,"channelId":1}]}"#);
        assert!(
            matches!(m, Ok(ClientMsg::Subscribe { subscriptions }) if subscriptions[0].id == 3)
        );
        let m = ClientMsg::parse(r#"{"op":"getParameters","parameterNames":[],"id":"a"}"#);
        assert!(matches!(
            m,
            Ok(ClientMsg::GetParameters { id: Some(_), .. })
        ));
        for bad in [
            "",
            "[]",
            "null",
            r#"{"op":"advertise","channels":[]}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":1}]}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":1}]}"#,
            r#"{"op":"setParameters"}"#,
        ] {
            let e = ClientMsg::parse(bad).unwrap_err();
            assert!(!e.to_string().is_empty(), "{bad}");
        }
        let many: Vec<String> = (0..=MAX_NAMES).map(|i| format!("\"p{i}\"")).collect();
        let text = format!(
            r#"{{"op":"getParameters","parameterNames":[{}]}}"#,
            many.join(",")
        );
        assert!(matches!(
            ClientMsg::parse(&text),
            Err(RequestError::TooMany(n)) if n == MAX_NAMES + 1
        ));
    }

    #[test]
    fn message_data_is_opcode_id_time_payload_little_endian() {
        let b = message_data(0x0102_0304, 5, b"{}");
        assert_eq!(b[0], 1);
        assert_eq!(&b[1..5], &[4, 3, 2, 1]);
        assert_eq!(u64::from_le_bytes(b[5..13].try_into().unwrap()), 5);
        assert_eq!(&b[13..], b"{}");
    }
}
