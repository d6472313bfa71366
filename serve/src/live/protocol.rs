//! The messages of the Foxglove WebSocket protocol v1 (subprotocol `foxglove.websocket.v1`) that a
//! publishing server needs: `serverInfo`, `advertise`, `status` and binary Message Data out; `subscribe` and
//! `unsubscribe` in.

use serde::{Deserialize, Serialize};

/// The subprotocol a client must offer.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// Opcode of a binary Message Data message.
pub const MESSAGE_DATA: u8 = 0x01;

/// A channel as advertised.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "camelCase")]
pub struct Channel {
    /// The server's id of the channel.
    pub id: u32,
    /// Topic name.
    pub topic: String,
    /// Message encoding (`cdr`).
    pub encoding: String,
    /// Message type (`sensor_msgs/msg/PointCloud2`).
    pub schema_name: String,
    /// The type's definition.
    pub schema: String,
    /// How the definition is written (`ros2msg`).
    pub schema_encoding: String,
}

/// What the server sends as text.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "op", rename_all = "camelCase")]
pub enum ServerMessage {
    /// First message on every connection.
    #[serde(rename_all = "camelCase")]
    ServerInfo {
        /// Free-form server name.
        name: String,
        /// Optional features (none: this server only publishes).
        capabilities: Vec<String>,
        /// Changes when the server restarts.
        session_id: String,
    },
    /// Channels that became available.
    Advertise {
        /// The channels.
        channels: Vec<Channel>,
    },
    /// Something the client should know (0 info, 1 warning, 2 error).
    Status {
        /// Level.
        level: u8,
        /// In words.
        message: String,
    },
}

/// One subscription a client asks for.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "camelCase")]
pub struct Subscription {
    /// The client's id of the subscription.
    pub id: u32,
    /// The channel.
    pub channel_id: u32,
}

/// What a client sends as text.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "op", rename_all = "camelCase")]
pub enum ClientMessage {
    /// Start receiving channels.
    Subscribe {
        /// The subscriptions.
        subscriptions: Vec<Subscription>,
    },
    /// Stop receiving.
    #[serde(rename_all = "camelCase")]
    Unsubscribe {
        /// Ids of earlier subscriptions.
        subscription_ids: Vec<u32>,
    },
}

/// A binary Message Data message: opcode, subscription id, timestamp (ns), payload; integers little-endian.
pub fn message_data(subscription: u32, time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(13 + payload.len());
    out.push(MESSAGE_DATA);
    out.extend_from_slice(&subscription.to_le_bytes());
    out.extend_from_slice(&time_ns.to_le_bytes());
    out.extend_from_slice(payload);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_have_the_spec_field_names() {
        let info =
            ServerMessage::ServerInfo { name: "h".into(), capabilities: vec![], session_id: "1".into() };
        assert_eq!(
            serde_json::to_value(&info).ok(),
            Some(serde_json::json!({"op": "serverInfo", "name": "h", "capabilities": [], "sessionId": "1"}))
        );
        let sub: ClientMessage =
            serde_json::from_str(r#"{"op":"subscribe","subscriptions":[{"id":0,"channelId":3}]}"#)
                .unwrap_or(ClientMessage::Unsubscribe { subscription_ids: vec![] });
        assert_eq!(
            sub,
            ClientMessage::Subscribe { subscriptions: vec![Subscription { id: 0, channel_id: 3 }] }
        );
        let unsub: Result<ClientMessage, _> =
            serde_json::from_str(r#"{"op":"unsubscribe","subscriptionIds":[0,1]}"#);
        assert_eq!(unsub.ok(), Some(ClientMessage::Unsubscribe { subscription_ids: vec![0, 1] }));
        let m = message_data(7, 0x0102_0304_0506_0708, b"ab");
        assert_eq!(m, [1, 7, 0, 0, 0, 8, 7, 6, 5, 4, 3, 2, 1, b'a', b'b']);
    }
}
